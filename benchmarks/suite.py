"""The benchmark cases and the run over trial lengths.

Every case is measured at each N of the configuration against its reference, in the same run:

- ``trial``: one ``env.step`` (rational and polynomial basis, measurement noise on) against
  ``control.forced_response`` of the same closed loop on the same samples (r and the trial's f given);
  the two errors e are compared first (``check``: relative difference).
- ``regressors``: [Psi_A r, Psi_B r] of the rational basis by differencing against products with the
  lifted differentiator matrix (built inside).
- ``IV update`` (polynomial, rational) and ``ILC update`` (rational, plant model with 5 % errors): one
  update of a learner on its second trial, against the same update with lifted matrices
  (``benchmarks.lifted``) and the same number of inner iterations; ``check`` is the largest relative
  difference of the two thetas. The lifted form runs only where one N x N matrix fits the memory limit;
  elsewhere the note gives the memory and time it would need, scaled by N^2 from the largest N it ran at.
- ``vector env``: trials per second of ``gym.make_vec(..., vectorization_mode="vector_entry_point")`` at
  each batch size against a loop of sequential ``env.step`` calls.

Times are the best of up to ``repeats`` calls (stopping once a measurement has used ``budget_s``);
peak memory is measured in one more call under ``tracemalloc``, which is also the timing when it alone
takes ``budget_s`` or more for a lifted reference (and always in the quick variant: ``single_pass``).
Every trial uses a fresh theta, as in RL or Monte Carlo, so no cache of an earlier trial is hit.
"""

from __future__ import annotations

import gc
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

from ratff_gym import ENV_ID

from .lifted import lifted_ilc, lifted_iv, matrix_gb, regressors_lifted
from .measure import measure
from .problems import NOISE_STD, Problem, basis_of, forced_response_error, make_env

#: Columns of the results table (CSV), in order.
COLUMNS = ["case", "basis", "N", "batch", "ours_s", "ours_median_s", "ours_repeats", "ours_mb", "reference",
           "ref_s", "ref_median_s", "ref_repeats", "ref_mb", "speedup", "trials_per_s", "ref_trials_per_s",
           "iterations", "check", "ref_est_gb", "ref_est_s", "note"]

#: Case names, in the order they run at each N.
CASES = ("trial", "regressors", "iv", "ilc", "vector")


@dataclass(frozen=True)
class Config:
    """What to run. ``lifted_max_gb``: the lifted form runs only where one N x N float64 matrix is at
    most this large (GB); ``lifted_max_n`` caps its N as well (time)."""

    sizes: tuple[int, ...] = (1_000, 4_000, 10_000, 100_000)
    batches: tuple[int, ...] = (1, 16, 256)
    sequential: int = 256
    repeats: int = 25
    budget_s: float = 5.0
    lifted_max_gb: float = 4.0
    lifted_max_n: int = 10_000
    cases: tuple[str, ...] = CASES
    seed: int = 0
    single_pass: bool = False
    quick: bool = False

    def lifted_runs(self, N: int) -> bool:
        """Whether the lifted reference runs at N: one N x N matrix within ``lifted_max_gb`` and N within
        ``lifted_max_n``.

        Parameters
        ----------
        N : int
            Trial length (samples).

        Returns
        -------
        bool
        """
        return matrix_gb(N) <= self.lifted_max_gb and N <= self.lifted_max_n


FULL = Config()
QUICK = Config(sizes=(500, 1_000), batches=(1, 8), sequential=8, repeats=1, budget_s=1.0, lifted_max_n=500,
               single_pass=True, quick=True)


def rel_err(a: np.ndarray, b: np.ndarray) -> float:
    """max|a - b| / max|b|.

    Parameters
    ----------
    a, b : numpy.ndarray
        Signals of one shape; ``b`` is the reference.

    Returns
    -------
    float
    """
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.max(np.abs(a - b)) / max(float(np.max(np.abs(b))), 1e-300))


def theta_diff(a: np.ndarray, b: np.ndarray) -> float:
    """Largest relative difference of two parameter vectors, entry by entry.

    Parameters
    ----------
    a, b : numpy.ndarray
        Parameter vectors, shape (n_params,); ``b`` is the reference.

    Returns
    -------
    float
    """
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-300)))


def _row(**values) -> dict:
    row = dict.fromkeys(COLUMNS)
    unknown = set(values) - set(COLUMNS)
    if unknown:
        raise KeyError(f"unknown columns {sorted(unknown)}")
    row.update(values)
    return row


@dataclass
class Runner:
    """Runs the cases of ``config``; ``rows`` collects the results, ``lifted_seen`` the largest N each
    lifted case ran at (for the estimates where it cannot run)."""

    config: Config
    rows: list[dict] = field(default_factory=list)
    lifted_seen: dict[str, tuple[int, float, float]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.rng = np.random.default_rng(self.config.seed)

    # ------------------------------------------------------------------ helpers
    def _measure(self, fn: Callable, prepare: Callable | None = None, lifted: bool = False):
        """Timing and peak MB; for a lifted reference the memory of its set-up counts and a call that
        takes the whole budget is timed once (under tracemalloc, which costs nothing for its products)."""
        cfg = self.config
        return measure(fn, prepare, cfg.repeats, cfg.budget_s, cfg.single_pass, prepare_in_memory=lifted,
                       traced_timing=lifted)

    def _next_theta(self, p: Problem, kind: str) -> Callable[[], tuple]:
        return lambda: (p.thetas(kind, 1, self.rng)[0],)

    def tasks(self) -> list[tuple[int, str]]:
        return [(N, case) for N in self.config.sizes for case in self.config.cases]

    def run_case(self, p: Problem, case: str) -> None:
        """Run one case on a problem, appending its rows.

        Parameters
        ----------
        p : Problem
            The test problem at one trial length N.
        case : str
            A name of ``CASES``.
        """
        cases = {"trial": self.trial, "regressors": self.regressors, "iv": self.iv_updates, "ilc": self.ilc_update,
                 "vector": self.vector_env}
        if case not in cases:
            raise ValueError(f"case must be one of {sorted(cases)}, got {case!r}")
        cases[case](p)

    # ------------------------------------------------------------------ cases
    def trial(self, p: Problem) -> None:
        """One ``env.step`` per basis against ``control.forced_response`` of the same loop.

        Parameters
        ----------
        p : Problem
            The test problem at one trial length N.
        """
        sys = p.closed_loop
        checks, f_ref = {}, None
        for kind in ("rational", "polynomial"):
            quiet = make_env(p.r, kind, noise_std=0.0)
            quiet.reset(seed=self.config.seed)
            obs, _, _, _, info = quiet.step(p.theta(kind))
            checks[kind] = rel_err(forced_response_error(sys, p.r, info["f"], p.Ts), obs["e"])
            f_ref = info["f"] if f_ref is None else f_ref
        ref, ref_mb = self._measure(lambda: forced_response_error(sys, p.r, f_ref, p.Ts))
        for kind in ("rational", "polynomial"):
            env = p.env(kind)
            env.reset(seed=self.config.seed)
            ours, ours_mb = self._measure(env.step, self._next_theta(p, kind))
            self.rows.append(_row(
                case="trial", basis=kind, N=p.N, ours_s=ours.best, ours_median_s=ours.median,
                ours_repeats=ours.repeats, ours_mb=ours_mb, reference="control.forced_response", ref_s=ref.best,
                ref_median_s=ref.median, ref_repeats=ref.repeats, ref_mb=ref_mb, speedup=ref.best / ours.best,
                check=checks[kind],
                note=f"check: rel. diff. of e (noise-free env) vs forced_response; env.step includes f = C_ff r "
                     f"and noise {NOISE_STD:g} m"))

    def regressors(self, p: Problem) -> None:
        """[Psi_A r, Psi_B r] of the rational basis against the lifted differentiator.

        Parameters
        ----------
        p : Problem
            The test problem at one trial length N.
        """
        basis = p.env("rational").unwrapped.basis
        ours, ours_mb = self._measure(lambda: basis.regressors(p.r))
        filtered = ours.result
        row = dict(case="regressors", basis="rational", N=p.N, ours_s=ours.best, ours_median_s=ours.median,
                   ours_repeats=ours.repeats, ours_mb=ours_mb, reference="lifted Xi products")
        if self.config.lifted_runs(p.N):
            ref, ref_mb = self._measure(lambda: regressors_lifted(basis, p.r), lifted=True)
            lifted = ref.result
            self.lifted_seen["regressors"] = (p.N, ref.best, ref_mb)
            check = float(np.max(np.abs(lifted - filtered) / np.max(np.abs(filtered), axis=0)))
            row.update(ref_s=ref.best, ref_median_s=ref.median, ref_repeats=ref.repeats, ref_mb=ref_mb,
                       speedup=ref.best / ours.best, check=check,
                       note="lifted: build Xi (N x N) + products; check: rel. diff. per column")
        else:
            row.update(self._not_run("regressors", p.N))
        self.rows.append(_row(**row))
        del filtered
        gc.collect()

    def iv_updates(self, p: Problem) -> None:
        """One IV update (polynomial and rational basis) against the lifted form.

        Parameters
        ----------
        p : Problem
            The test problem at one trial length N.
        """
        for kind in ("polynomial", "rational"):
            snap = p.iv[kind]
            self._update_row(p, "IV update", kind, snap,
                             lambda learner, n, s=snap: lifted_iv(s.learner, p.N, n))

    def ilc_update(self, p: Problem) -> None:
        """One rational ILC update against the lifted form.

        Parameters
        ----------
        p : Problem
            The test problem at one trial length N.
        """
        snap = p.ilc
        self._update_row(p, "ILC update", "rational", snap,
                         lambda learner, n: lifted_ilc(snap.learner, snap.obs["r"], n))

    def _update_row(self, p: Problem, case: str, kind: str, snap, make_lifted) -> None:
        def update(learner):
            learner.observe(*snap.trial)
            return learner

        ours, ours_mb = self._measure(update, lambda: (snap.fresh(),))
        learner = ours.result
        if "iterations" not in learner.last_update:
            raise RuntimeError(f"{case} ({kind}) at N = {p.N}: the learner did not update on its second trial "
                               f"({learner.last_update}); the benchmark needs a trial it learns from")
        iterations = int(learner.last_update["iterations"])
        row = dict(case=case, basis=kind, N=p.N, ours_s=ours.best, ours_median_s=ours.median,
                   ours_repeats=ours.repeats, ours_mb=ours_mb, reference="lifted N x N matrices",
                   iterations=iterations)
        key = f"{case} {kind}"
        if self.config.lifted_runs(p.N):
            ref, ref_mb = self._measure(update, lambda: (make_lifted(snap.learner, iterations),), lifted=True)
            lifted = ref.result
            self.lifted_seen[key] = (p.N, ref.best, ref_mb)
            row.update(ref_s=ref.best, ref_median_s=ref.median, ref_repeats=ref.repeats, ref_mb=ref_mb,
                       speedup=ref.best / ours.best, check=theta_diff(lifted.theta, learner.theta),
                       note="same inner iterations; lifted time excludes its per-task matrices, memory includes "
                            "them; check: max rel. diff. of theta")
            del lifted
        else:
            row.update(self._not_run(key, p.N))
        self.rows.append(_row(**row))
        gc.collect()

    def _not_run(self, key: str, N: int) -> dict:
        """Columns of a lifted reference too large to run: the memory of one matrix and, scaled by N^2
        from the largest N it ran at, the memory and time it would need."""
        out = {"note": f"lifted not run: one N x N matrix is {matrix_gb(N):.3g} GB"}
        if key in self.lifted_seen:
            n0, t0, mb0 = self.lifted_seen[key]
            scale = (N / n0) ** 2
            out.update(ref_est_gb=mb0 * scale / 1e3, ref_est_s=t0 * scale)
            out["note"] += f"; estimates scale the N={n0} run by N^2"
        return out

    def vector_env(self, p: Problem) -> None:
        """Trials/s of a batched step at each batch size against sequential ``env.step`` calls.

        Parameters
        ----------
        p : Problem
            The test problem at one trial length N.
        """
        cfg = self.config
        for kind in ("polynomial", "rational"):
            env = gym.make(ENV_ID, reference=p.r, basis=basis_of(kind), noise_std=NOISE_STD)
            env.reset(seed=cfg.seed)

            def sequential(thetas, env=env):
                for theta in thetas:
                    env.step(theta)

            def thetas(count, kind=kind):
                return (p.thetas(kind, count, self.rng),)

            seq, seq_mb = self._measure(sequential, lambda: thetas(cfg.sequential))
            seq_tps = cfg.sequential / seq.best
            env.close()
            for batch in cfg.batches:
                venv = gym.make_vec(ENV_ID, num_envs=batch, vectorization_mode="vector_entry_point",
                                    reference=p.r, basis=basis_of(kind), noise_std=NOISE_STD)
                venv.reset(seed=cfg.seed)
                ours, ours_mb = self._measure(venv.step, lambda b=batch: thetas(b))
                tps = batch / ours.best
                self.rows.append(_row(
                    case="vector env", basis=kind, N=p.N, batch=batch, ours_s=ours.best, ours_median_s=ours.median,
                    ours_repeats=ours.repeats, ours_mb=ours_mb, reference=f"{cfg.sequential} sequential env.step",
                    ref_s=seq.best, ref_median_s=seq.median, ref_repeats=seq.repeats, ref_mb=seq_mb,
                    speedup=tps / seq_tps, trials_per_s=tps, ref_trials_per_s=seq_tps,
                    note="ours_s: one batched step; speedup: trials/s over sequential trials/s"))
                venv.close()
                del venv
                gc.collect()


def run(config: Config = FULL, progress: bool = True, on_row: Callable[[list[dict]], None] | None = None
        ) -> list[dict]:
    """Run every case of ``config`` at every N; ``on_row`` is called with all rows so far after each
    case (to save partial results).

    Parameters
    ----------
    config : Config
        What to run.
    progress : bool
        Show a progress bar (tqdm).
    on_row : callable or None
        Called with the list of rows after each case.

    Returns
    -------
    list of dict
        One row per measurement, with the keys of ``COLUMNS`` (times in s, memory in MB).
    """
    runner = Runner(config)
    tasks = runner.tasks()
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(tasks), desc="benchmarks", unit="case")
    problems: dict[int, Problem] = {}
    for N, case in tasks:
        if bar is not None:
            bar.set_postfix_str(f"{case} N={N}")
        if N not in problems:
            problems.clear()
            gc.collect()
            problems[N] = Problem(N, config.seed)
        runner.run_case(problems[N], case)
        if on_row is not None:
            on_row(runner.rows)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    return runner.rows


def select(rows: Iterable[dict], **match) -> list[dict]:
    """Rows whose columns equal the given values.

    Parameters
    ----------
    rows : iterable of dict
        The rows.
    **match
        Column names and the values they must have.

    Returns
    -------
    list of dict
    """
    return [r for r in rows if all(r.get(k) == v for k, v in match.items())]
