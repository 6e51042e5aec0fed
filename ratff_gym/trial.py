"""One trial (or a batch of trials) of feedforward on a closed loop: f = C_ff(theta) r through the loop.

Shared by the single and the vector environment; it knows the true plant (through the loop) and is
therefore private to the environment.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .basis import FreeSignal, Rational
from .disturbances import CableSlab
from .loop import ClosedLoop

#: A trial whose error exceeds this (m), or is not finite, has diverged: its samples are clipped to it
#: and its reward is -DIVERGED_VALUE (float32-safe: SB3 stores rewards in float32 buffers).
DIVERGED_VALUE = 1e30


def weighted_cost(e: np.ndarray, weight: float | np.ndarray) -> np.ndarray:
    """||e||_W^2 = sum_t w_t e_t^2 along the last axis (W diagonal: a scalar or a per-sample vector)."""
    with np.errstate(over="ignore", invalid="ignore"):
        return np.sum(np.asarray(weight) * np.square(e), axis=-1)


def motion_window(r: np.ndarray) -> tuple[int, int]:
    """(first, last) sample index where the reference moves (first index where r leaves r[0], last
    index before r settles at r[-1]); (0, N-1) for a reference that never rests."""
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
    carry optional leading batch axes."""

    r: np.ndarray
    Sr: np.ndarray
    feedback_cost: np.ndarray
    Psi_r: np.ndarray | None = None
    SP_Psi_r: np.ndarray | None = None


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
        """Filter a reference (shape (..., N)) once for all trials on it."""
        r = np.asarray(r, dtype=float)
        Sr = self.loop.S.apply(r)
        cost = weighted_cost(Sr, self.weight)
        if np.any(~(cost > 0)):
            raise ValueError("the reference gives zero feedback-only error (does it move?)")
        if isinstance(self.basis, FreeSignal):
            return Task(r, Sr, cost)
        if self.basis.is_rational:  # A(theta) r = (Psi_A r) theta_A, then B^-1 and the loop per trial
            return Task(r, Sr, cost, self.basis.numerator_regressors(r))
        Psi_r = self.basis.regressors(r)
        SP_Psi_r = np.moveaxis(self.loop.SP.apply(np.moveaxis(Psi_r, -1, -2)), -2, -1)
        return Task(r, Sr, cost, Psi_r, SP_Psi_r)

    def feedforward(self, theta: np.ndarray, task: Task) -> tuple[np.ndarray, dict]:
        """f = C_ff(theta) r (N) for a single task and what it took (pre-/post-actuation)."""
        r = task.r
        roots = self.basis.denominator_info(theta)
        with np.errstate(over="ignore", invalid="ignore"):
            if task.Psi_r is None:
                f = self.basis.apply(theta, r, stable_inversion=self.stable_inversion)
            elif self.basis.is_rational:
                f = self.basis.inverse_denominator_apply(theta, task.Psi_r @ self.basis.split(theta)[0],
                                                         self.stable_inversion)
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
        return f, info

    def loop_response(self, theta: np.ndarray, f: np.ndarray, task: Task) -> np.ndarray:
        """SP f: from the cached SP Psi r for a linear basis, else by filtering f."""
        if task.SP_Psi_r is not None:
            return task.SP_Psi_r @ theta
        return self.loop.SP.apply(f)

    def disturbance_error(self, r: np.ndarray, rngs) -> np.ndarray | None:
        """Error contribution -SP d - S v of this trial's disturbance and noise (None when both are off).
        ``rngs`` is one generator, or a list of one per leading row of r."""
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

    def run(self, theta: np.ndarray, task: Task, rng: np.random.Generator
            ) -> tuple[np.ndarray, np.ndarray, float, float, dict]:
        """One trial: returns (e, y, cost, reward, info)."""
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
