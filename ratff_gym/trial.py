"""One trial (or a batch of trials) of feedforward on a closed loop: f = C_ff(theta) r through the loop.

Shared by the single and the vector environment (both call :meth:`TrialRunner.run_batch`, so a row of
the vector env is the single env's trial and carries the same info); it knows the true plant (through
the loop) and is therefore private to the environment. Trials run in the compiled kernel of
:mod:`ratff_gym.kernels`; :meth:`TrialRunner.run_reference` is the pure scipy path the kernel is tested
against.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import kernels
from .basis import FreeSignal, Rational
from .disturbances import CableSlab
from .loop import ClosedLoop

#: A trial whose error exceeds this (m), or is not finite, has diverged: its samples are clipped to it
#: and its reward is -DIVERGED_VALUE (float32-safe: SB3 stores rewards in float32 buffers).
DIVERGED_VALUE = 1e30


def weighted_cost(e: np.ndarray, weight: float | np.ndarray) -> np.ndarray:
    """||e||_W^2 = sum_t w_t e_t^2 along the last axis (W diagonal: a scalar or a per-sample vector).

    Parameters
    ----------
    e : numpy.ndarray
        Error (m), samples along the last axis.
    weight : float or numpy.ndarray
        Diagonal of W: a scalar or one weight per sample, shape (N,).

    Returns
    -------
    numpy.ndarray
        The cost (m^2 times the weight's unit), shape e.shape[:-1].
    """
    with np.errstate(over="ignore", invalid="ignore"):
        return np.sum(np.asarray(weight) * np.square(e), axis=-1)


def motion_window(r: np.ndarray) -> tuple[int, int]:
    """(first, last) sample index where the reference moves (first index where r leaves r[0], last
    index before r settles at r[-1]); (0, N-1) for a reference that never rests.

    Parameters
    ----------
    r : numpy.ndarray
        Reference (m), shape (N,).

    Returns
    -------
    tuple of int
        The last sample at r[0] before the motion (0 if r moves at once) and the first sample at r[-1]
        after it; (0, N-1) for a constant reference.
    """
    moving_start = np.flatnonzero(r != r[0])
    moving_end = np.flatnonzero(r != r[-1])
    if moving_start.size == 0:
        return 0, r.size - 1
    return int(moving_start[0]) - 1 if moving_start[0] > 0 else 0, int(moving_end[-1]) + 1


@dataclass(frozen=True)
class Task:
    """A reference prepared for trials: r (m) with its feedback-only error S r, that error's cost, the
    regressors Psi r (of the numerator for a rational basis) and, for linear (polynomial) bases, their
    loop responses SP Psi r, so that a polynomial trial costs O(N n) instead of a filter pass. Arrays
    carry optional leading batch axes. ``window``: (first, last) sample of the motion per row
    (:func:`motion_window`), as an array of shape r.shape[:-1] + (2,)."""

    r: np.ndarray
    Sr: np.ndarray
    feedback_cost: np.ndarray
    Psi_r: np.ndarray | None = None
    SP_Psi_r: np.ndarray | None = None
    window: np.ndarray | None = None

    def row(self, i: int) -> Task:
        """Row i of a batched task as a single task.

        Parameters
        ----------
        i : int
            Row index along the leading batch axis.

        Returns
        -------
        Task
            The task of row i (arrays without the batch axis).
        """
        def pick(a):
            return None if a is None else a[i]
        return Task(self.r[i], self.Sr[i], self.feedback_cost[i], pick(self.Psi_r), pick(self.SP_Psi_r),
                    pick(self.window))


#: Keys of a trial's info dict (after ``step``), in order.
INFO_KEYS = ("needs_stable_inversion", "stable_inversion_used", "n_pre_needed", "n_post_needed", "n_pre_available",
             "n_post_available", "preactuation_truncated", "inversion_tail", "cost", "normalized_cost",
             "feedback_cost", "f", "theta", "diverged")


@dataclass
class BatchResult:
    """Trials of a batch of rows: e, y (m) and f (N) of shape (rows, N), ``info`` of arrays with one
    entry per row (the keys ``INFO_KEYS``), and ``reward`` (rows,)."""

    e: np.ndarray
    y: np.ndarray
    reward: np.ndarray
    info: dict

    def single(self) -> tuple[np.ndarray, np.ndarray, float, float, dict]:
        """Row 0 as the single env's (e, y, cost, reward, info), with Python scalars in info."""
        info = {}
        for key in INFO_KEYS:
            value = self.info[key][0]
            if isinstance(value, np.ndarray):
                info[key] = value
            elif isinstance(value, np.bool_ | bool):
                info[key] = bool(value)
            elif isinstance(value, np.integer):
                info[key] = int(value)
            else:
                info[key] = float(value)
        return self.e[0], self.y[0], info["cost"], float(self.reward[0]), info


@dataclass
class TrialRunner:
    """Runs trials on ``loop`` with a bound ``basis``; disturbances and noise are drawn from the rng
    given to ``run``."""

    loop: ClosedLoop
    basis: Rational | FreeSignal
    weight: float | np.ndarray = 1.0
    noise_std: float = 0.0
    disturbance: CableSlab | None = None
    stable_inversion: bool = True

    def prepare(self, r: np.ndarray) -> Task:
        """Filter a reference (shape (..., N)) once for all trials on it.

        Parameters
        ----------
        r : numpy.ndarray
            Reference (m), shape (..., N).

        Returns
        -------
        Task
            The reference with S r, its cost, the regressors the basis needs and the motion windows.

        Raises
        ------
        ValueError
            If a row of ``r`` gives zero (or non-finite) feedback-only cost, i.e. does not move.
        """
        r = np.asarray(r, dtype=float)
        # once per task, so scipy's sosfilt (the same numbers as the compiled one): a first trial then
        # compiles only the trial kernel
        Sr = self.loop.S.apply(r, compiled=False)
        cost = weighted_cost(Sr, self.weight)
        if np.any(~(cost > 0)):
            raise ValueError("the reference gives zero feedback-only error (does it move?)")
        rows = r.reshape(-1, r.shape[-1])
        window = np.array([motion_window(x) for x in rows], dtype=np.int64).reshape(r.shape[:-1] + (2,))
        if isinstance(self.basis, FreeSignal):
            return Task(r, Sr, cost, window=window)
        if self.basis.is_rational:  # A(theta) r = (Psi_A r) theta_A, then B^-1 and the loop per trial
            return Task(r, Sr, cost, np.ascontiguousarray(self.basis.numerator_regressors(r)), window=window)
        # C-contiguous once here, so that the kernel does not copy the (N, n) columns on every trial
        Psi_r = np.ascontiguousarray(self.basis.regressors(r))
        SP_Psi_r = np.ascontiguousarray(np.moveaxis(self.loop.SP.apply(np.moveaxis(Psi_r, -1, -2), compiled=False),
                                                   -2, -1))
        return Task(r, Sr, cost, Psi_r, SP_Psi_r, window)

    # ------------------------------------------------------------------ the compiled path
    def run(self, theta: np.ndarray, task: Task, rng: np.random.Generator
            ) -> tuple[np.ndarray, np.ndarray, float, float, dict]:
        """One trial: returns (e, y, cost, reward, info).

        Parameters
        ----------
        theta : numpy.ndarray
            Feedforward parameters, shape (n_params,), in the basis' units.
        task : Task
            Prepared reference (:meth:`prepare`), a single row.
        rng : numpy.random.Generator
            Source of the trial's disturbance and noise.

        Returns
        -------
        tuple
            e and y (m) as numpy.ndarray of shape (N,), cost (m^2, float), reward (-cost / feedback cost,
            float) and the info dict (keys ``INFO_KEYS``).
        """
        if not kernels.enabled():
            return self.run_reference(theta, task, rng)
        plan = self._row_trial(task)
        if plan is None:
            thetas = np.asarray(theta, dtype=float)[None, :]
            E, Y, F, cost, peak, f_finite, binv = self._kernel_trials(thetas, task, [rng], None)
            if binv is None:
                stable = (False, 0, 0, 0.0)
            else:
                stable = (bool(binv.needs_stable_inversion[0]), int(binv.n_pre[0]), int(binv.n_post[0]),
                          float(binv.tail[0]))
            return self._finish_single(E[0], Y[0], F[0], float(cost[0]), float(peak[0]), bool(f_finite[0]), stable,
                                       thetas[0].copy(), task)
        theta = np.array(theta, dtype=float)
        stable = (False, 0, 0, 0.0)
        if plan.mode == kernels.MODE_RATIONAL:
            _, _, gain, n_pre, n_post, n_ext, tail, unstable, causal, anti = kernels.row_inverse_denominator(
                self.basis, theta, self.stable_inversion, plan.N)
            plan.set_inverse_denominator(causal, anti, gain, n_ext)
            stable = (unstable, n_pre, n_post, tail)
            kernel_theta = theta[None, : self.basis.n_a]
        else:
            kernel_theta = theta[None, :]
        if self.noise_std > 0:
            kernels.standard_normal_rows((rng,), plan.noise, compiled=True)
        N = plan.N
        E, Y, F = np.empty((1, N)), np.empty((1, N)), np.empty((1, N))
        cost, peak, f_finite = plan.run(kernel_theta, E, Y, F)
        return self._finish_single(E[0], Y[0], F[0], cost, peak, f_finite, stable, theta, task)

    def _row_trial(self, task: Task) -> kernels.RowTrial | None:
        """The packed single-row kernel call of ``task`` (made on its first trial), or None where the
        general path runs (a disturbance, a batched task, a loop or B^-1 beyond the register kernels)."""
        plan = self.__dict__.get("_row_plan")
        if plan is not None and plan.source is task:
            return plan
        S, SP = self._loop_sections()
        if self.disturbance is not None or task.r.ndim != 1 or not kernels.RowTrial.fits(S, SP):
            return None
        if isinstance(self.basis, FreeSignal):
            mode, psi, sp_psi = kernels.MODE_FREE, None, None
        elif self.basis.is_rational:
            if max(self.basis.denominator) > 2 * kernels.kernel_module().FAST_BINV_SECTIONS:
                return None  # more than 2 sections per part of B^-1
            mode, psi, sp_psi = kernels.MODE_RATIONAL, task.Psi_r, None
        else:
            mode, psi, sp_psi = kernels.MODE_LINEAR, task.Psi_r, task.SP_Psi_r
        if self.__dict__.get("_weight_row") is None:
            self.__dict__["_weight_row"] = np.ascontiguousarray(np.atleast_1d(np.asarray(self.weight, float)))
        plan = kernels.RowTrial(mode, task.r, task.Sr, psi, sp_psi, S, SP, self._weight_row, self.noise_std)
        plan.source = task  # the plan holds views of this task's arrays
        self.__dict__["_row_plan"] = plan
        return plan

    def _loop_sections(self) -> tuple[kernels.LoopSections, kernels.LoopSections]:
        cached = self.__dict__.get("_sections")
        if cached is None:
            cached = (kernels.LoopSections.of(self.loop.S), kernels.LoopSections.of(self.loop.SP))
            self.__dict__["_sections"] = cached
        return cached

    def run_batch(self, thetas: np.ndarray, task: Task, rngs, out: tuple | None = None) -> BatchResult:
        """Trials of every row of ``thetas`` (rows, n_params) on ``task`` (one task shared by all rows, or
        one per row), row i with noise and disturbance drawn from ``rngs[i]`` in the order of the single
        env (disturbance, then noise). Rows are filtered in the compiled kernel in blocks. ``out``: three
        (rows, N) float64 arrays to write e, y and f into (else they are allocated).

        Parameters
        ----------
        thetas : numpy.ndarray
            Feedforward parameters, shape (rows, n_params).
        task : Task
            Prepared reference, shared by all rows or with one row per row of ``thetas``.
        rngs : iterable of numpy.random.Generator
            One generator per row.
        out : tuple of numpy.ndarray or None, optional
            Buffers for e, y, f; used only when each is C-contiguous float64 of shape (rows, N).

        Returns
        -------
        BatchResult
            e, y (m), rewards and per-row info (f in N).

        Raises
        ------
        ValueError
            If the number of generators differs from the number of rows.
        """
        thetas = np.asarray(thetas, dtype=float)
        rows = thetas.shape[0]
        rngs = list(rngs)
        if len(rngs) != rows:
            raise ValueError(f"need one generator per row: {rows} rows, {len(rngs)} generators")
        if not kernels.enabled():
            return self._reference_batch(thetas, task, rngs)
        E, Y, F, cost, peak, f_finite, binv = self._kernel_trials(thetas, task, rngs, out)
        return self._finish_batch(E, Y, F, thetas, cost, peak, f_finite, task, binv, rows)

    def _kernel_trials(self, thetas: np.ndarray, task: Task, rngs: list, out: tuple | None):
        """The compiled trials of every row: (E, Y, F, cost, max|e|, all(isfinite(f)), B^-1 set-up)."""
        rows, N = thetas.shape[0], task.r.shape[-1]
        if out is not None and all(a.shape == (rows, N) and a.dtype == np.float64 and a.flags.c_contiguous
                                   for a in out):
            E, Y, F = out
        else:
            E, Y, F = np.empty((rows, N)), np.empty((rows, N)), np.empty((rows, N))
        binv = None
        if isinstance(self.basis, FreeSignal):
            mode, psi, sp_psi = kernels.MODE_FREE, None, None
        elif self.basis.is_rational:
            mode, psi, sp_psi = kernels.MODE_RATIONAL, task.Psi_r, None
            binv = kernels.inverse_denominators(self.basis, thetas, self.stable_inversion, N)
            kernel_thetas = thetas[:, : self.basis.n_a]
        else:
            mode, psi, sp_psi = kernels.MODE_LINEAR, task.Psi_r, task.SP_Psi_r
        if mode != kernels.MODE_RATIONAL:
            kernel_thetas = thetas
        S, SP = self._loop_sections()
        per_row_task = task.r.ndim > 1 and task.r.shape[0] == rows and rows > 1
        R = task.r.reshape(-1, N)

        def draw(start, stop):
            count = stop - start
            noise = self._scratch("noise", count, N if self.noise_std > 0 else 0)
            dist = self._scratch("dist", count, N if self.disturbance is not None else 0)
            block = rngs[start:stop]
            if self.disturbance is not None and self.noise_std > 0 and len(set(map(id, block))) < count:
                # a generator in several rows: its draws must keep the single env's order row by row
                for j, g in enumerate(block):
                    dist[j] = self.disturbance.sample(g, R[start + j] if per_row_task else R[0], self.loop.Ts)
                    kernels.standard_normal_rows((g,), noise[j : j + 1], compiled=True)
                return noise, dist
            if self.disturbance is not None:  # each row's disturbance before its noise, as in the single env
                for j, g in enumerate(block):
                    dist[j] = self.disturbance.sample(g, R[start + j] if per_row_task else R[0], self.loop.Ts)
            if self.noise_std > 0:  # every row of the block in one compiled call
                kernels.standard_normal_rows(block, noise, compiled=True)
            return noise, dist

        weight = self.__dict__.get("_weight_row")
        if weight is None:
            weight = self.__dict__["_weight_row"] = np.ascontiguousarray(np.atleast_1d(np.asarray(self.weight, float)))
        cost, peak, f_finite = kernels.run_trials(mode, kernel_thetas, task.r, task.Sr, psi, sp_psi, binv, S, SP,
                                                  weight, draw, self.noise_std, E, Y, F)
        return E, Y, F, cost, peak, f_finite, binv

    def _scratch(self, name: str, rows: int, N: int) -> np.ndarray:
        """A (rows, N) float64 buffer kept between trials (the block buffers of the noise and the
        disturbance: never handed to the caller, so reusing them spares an allocation per trial)."""
        buffers = self.__dict__.setdefault("_buffers", {})
        buf = buffers.get(name)
        if buf is None or buf.shape[1] != N or buf.shape[0] < rows:
            buf = buffers[name] = np.empty((rows, N))
        return buf[:rows]

    def __getstate__(self):
        state = self.__dict__.copy()
        state.pop("_buffers", None)  # scratch, rebuilt on the next trial
        state.pop("_row_plan", None)  # holds a compiled kernel: rebuilt on the next trial
        return state

    def _finish_single(self, e, y, f, c, peak, f_finite, stable, theta, task):
        """One trial as the single env's (e, y, cost, reward, info), with Python scalars (the same values
        as ``run_batch(...).single()``, without the batch's array bookkeeping). ``stable``: (needs stable
        inversion, n_pre, n_post, inversion tail) of B^-1."""
        feedback_cost = float(task.feedback_cost)
        diverged = not (math.isfinite(c) and f_finite and peak <= DIVERGED_VALUE)
        if diverged:
            e[:] = np.clip(np.nan_to_num(e, nan=DIVERGED_VALUE), -DIVERGED_VALUE, DIVERGED_VALUE)
            f[:] = np.clip(np.nan_to_num(f, nan=DIVERGED_VALUE), -DIVERGED_VALUE, DIVERGED_VALUE)
            np.subtract(task.r, e, out=y)
            c, reward = math.inf, -DIVERGED_VALUE
        else:
            reward = max(-c / feedback_cost, -DIVERGED_VALUE)
        start, end = task.window.tolist()
        si = bool(self.stable_inversion)
        needs, n_pre, n_post, tail = stable
        if not si:
            n_pre, tail = 0, 0.0
        info = {
            "needs_stable_inversion": needs, "stable_inversion_used": needs and si, "n_pre_needed": n_pre,
            "n_post_needed": n_post, "n_pre_available": start, "n_post_available": e.size - 1 - end,
            "preactuation_truncated": n_pre > start, "inversion_tail": tail, "cost": c,
            "normalized_cost": c / feedback_cost, "feedback_cost": feedback_cost, "f": f, "theta": theta,
            "diverged": diverged,
        }
        return e, y, c, float(reward), info

    def _finish_batch(self, E, Y, F, thetas, cost, peak, f_finite, task, binv, rows) -> BatchResult:
        """Divergence (non-finite cost or f, or max|e| > DIVERGED_VALUE: clipped rows), rewards and info."""
        feedback_cost = np.broadcast_to(np.asarray(task.feedback_cost, dtype=float).reshape(-1), (rows,)).copy()
        diverged = ~(np.isfinite(cost) & f_finite & (peak <= DIVERGED_VALUE))
        R = task.r.reshape(-1, task.r.shape[-1])
        for i in np.flatnonzero(diverged):
            E[i] = np.clip(np.nan_to_num(E[i], nan=DIVERGED_VALUE), -DIVERGED_VALUE, DIVERGED_VALUE)
            F[i] = np.clip(np.nan_to_num(F[i], nan=DIVERGED_VALUE), -DIVERGED_VALUE, DIVERGED_VALUE)
            np.subtract(R[i if R.shape[0] > 1 else 0], E[i], out=Y[i])
        cost = np.where(diverged, np.inf, cost)
        with np.errstate(over="ignore", invalid="ignore"):
            normalized = cost / feedback_cost
            reward = np.where(diverged, -DIVERGED_VALUE, np.maximum(-normalized, -DIVERGED_VALUE))
        window = np.broadcast_to(np.asarray(task.window).reshape(-1, 2), (rows, 2))
        start, end = window[:, 0], window[:, 1]
        N = E.shape[1]
        zeros_i, false = np.zeros(rows, dtype=np.int64), np.zeros(rows, dtype=bool)
        if binv is None:
            needs, n_pre, n_post, tail = false, zeros_i, zeros_i.copy(), np.zeros(rows)
        else:
            needs, n_post = binv.needs_stable_inversion, binv.n_post
            n_pre = binv.n_pre if self.stable_inversion else zeros_i
            tail = binv.tail if self.stable_inversion else np.zeros(rows)
        used = needs & bool(self.stable_inversion)
        info = {
            "needs_stable_inversion": needs, "stable_inversion_used": used, "n_pre_needed": n_pre,
            "n_post_needed": n_post, "n_pre_available": start.copy(), "n_post_available": N - 1 - end,
            "preactuation_truncated": n_pre > start, "inversion_tail": tail, "cost": cost,
            "normalized_cost": normalized, "feedback_cost": feedback_cost, "f": F, "theta": thetas.copy(),
            "diverged": diverged,
        }
        return BatchResult(E, Y, reward, info)

    # ------------------------------------------------------------------ the scipy reference path
    def _reference_batch(self, thetas, task, rngs) -> BatchResult:
        rows = thetas.shape[0]
        single = task.r.ndim == 1 or task.r.shape[0] != rows or rows == 1 and task.r.ndim == 1
        out = [self.run_reference(th, task if single else task.row(i), g)
               for i, (th, g) in enumerate(zip(thetas, rngs, strict=True))]
        info = {key: np.array([o[4][key] for o in out]) for key in INFO_KEYS}
        return BatchResult(np.stack([o[0] for o in out]), np.stack([o[1] for o in out]),
                           np.array([o[3] for o in out]), info)

    def feedforward(self, theta: np.ndarray, task: Task) -> tuple[np.ndarray, dict]:
        """f = C_ff(theta) r (N) for a single task and what it took (pre-/post-actuation), on the scipy
        reference path.

        Parameters
        ----------
        theta : numpy.ndarray
            Feedforward parameters, shape (n_params,).
        task : Task
            Prepared reference, a single row.

        Returns
        -------
        numpy.ndarray
            f (N), shape (N,).
        dict
            Stable-inversion entries of the trial's info (needs/used, pre-/post-actuation samples needed and
            available, truncation, inversion tail).
        """
        r = task.r
        roots = self.basis.denominator_info(theta)
        tail = 0.0
        with np.errstate(over="ignore", invalid="ignore"):
            if task.Psi_r is None:
                f = self.basis.apply(theta, r, stable_inversion=self.stable_inversion)
            elif self.basis.is_rational:
                f = self.basis.inverse_denominator_apply(theta, task.Psi_r @ self.basis.split(theta)[0],
                                                         self.stable_inversion)
                if self.stable_inversion:
                    tail = self.basis.inverse_denominator(theta).extension(r.size)[1]
            else:
                f = task.Psi_r @ theta
        start, end = motion_window(r)
        info = {
            "needs_stable_inversion": roots.needs_stable_inversion,
            "stable_inversion_used": roots.needs_stable_inversion and self.stable_inversion,
            "n_pre_needed": roots.n_pre if self.stable_inversion else 0,
            "n_post_needed": roots.n_post,
            "n_pre_available": start,
            "n_post_available": r.size - 1 - end,
        }
        info["preactuation_truncated"] = info["n_pre_needed"] > start
        info["inversion_tail"] = tail
        return f, info
    def loop_response(self, theta: np.ndarray, f: np.ndarray, task: Task) -> np.ndarray:
        """SP f: from the cached SP Psi r for a linear basis, else by filtering f.

        Parameters
        ----------
        theta : numpy.ndarray
            Feedforward parameters, shape (n_params,).
        f : numpy.ndarray
            Feedforward force (N), shape (..., N).
        task : Task
            Prepared reference (its SP Psi r is used when present).

        Returns
        -------
        numpy.ndarray
            SP f (m), shape of ``f``.
        """
        if task.SP_Psi_r is not None:
            return task.SP_Psi_r @ theta
        return self.loop.SP.apply(f)

    def disturbance_error(self, r: np.ndarray, rngs) -> np.ndarray | None:
        """Error contribution -SP d - S v of this trial's disturbance and noise (None when both are off).
        ``rngs`` is one generator, or a list of one per leading row of r.

        Parameters
        ----------
        r : numpy.ndarray
            Reference (m), shape (N,) or (rows, N); the disturbance may depend on it.
        rngs : numpy.random.Generator or list of numpy.random.Generator
            Source of the disturbance (drawn first) and the noise, one per row.

        Returns
        -------
        numpy.ndarray or None
            The error contribution (m), shape of ``r``, or None without disturbance and noise.
        """
        if self.disturbance is None and self.noise_std == 0:
            return None
        rows = [rngs] if isinstance(rngs, np.random.Generator) else list(rngs)
        R = r.reshape(len(rows), -1) if r.ndim > 1 or len(rows) > 1 else r[None, :]
        total = np.zeros_like(R)
        d = [self.disturbance.sample(g, x, self.loop.Ts) for g, x in zip(rows, R, strict=True)] \
            if self.disturbance is not None else None
        v = [self.noise_std * g.standard_normal(R.shape[-1]) for g in rows] if self.noise_std > 0 else None
        if d is not None:
            total -= self.loop.SP.apply(np.stack(d))
        if v is not None:
            total -= self.loop.S.apply(np.stack(v))
        return total.reshape(r.shape)

    def run_reference(self, theta: np.ndarray, task: Task, rng: np.random.Generator
                      ) -> tuple[np.ndarray, np.ndarray, float, float, dict]:
        """One trial on the scipy reference path: returns (e, y, cost, reward, info). Its regressor
        product is a BLAS call, limited to one thread here.

        Parameters
        ----------
        theta : numpy.ndarray
            Feedforward parameters, shape (n_params,).
        task : Task
            Prepared reference, a single row.
        rng : numpy.random.Generator
            Source of the trial's disturbance and noise.

        Returns
        -------
        tuple
            e and y (m) as numpy.ndarray of shape (N,), cost (m^2, float), reward (float) and the info dict.
        """
        with kernels.single_threaded_blas():
            f, info = self.feedforward(theta, task)
        with np.errstate(over="ignore", invalid="ignore"):
            e = task.Sr - self.loop_response(theta, f, task)
            extra = self.disturbance_error(task.r, rng)
            if extra is not None:
                e = e + extra
        return self._finish(e, task.r, f, theta, float(task.feedback_cost), info)

    def _finish(self, e, r, f, theta, feedback_cost, info):
        cost = float(weighted_cost(e, self.weight))
        diverged = not (np.isfinite(cost) and np.all(np.isfinite(f)) and np.max(np.abs(e)) <= DIVERGED_VALUE)
        if diverged:
            e = np.clip(np.nan_to_num(e, nan=DIVERGED_VALUE), -DIVERGED_VALUE, DIVERGED_VALUE)
            f = np.clip(np.nan_to_num(f, nan=DIVERGED_VALUE), -DIVERGED_VALUE, DIVERGED_VALUE)
            cost = float("inf")
            reward = -DIVERGED_VALUE
        else:
            reward = float(max(-cost / feedback_cost, -DIVERGED_VALUE))
        y = r - e
        info.update(cost=cost, normalized_cost=cost / feedback_cost, feedback_cost=feedback_cost,
                    f=f, theta=np.array(theta, dtype=float), diverged=diverged)
        return e, y, cost, reward, info
