"""One trial (or a batch of trials) of feedforward on a closed loop: f = C_ff(theta) r through the loop.

Shared by the single and the vector environment; it knows the true plant (through the loop) and is
therefore private to the environment.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .basis import Rational
from .disturbances import CableSlab
from .loop import ClosedLoop

#: Magnitude that replaces non-finite samples of a diverged trial in observations, and the largest
#: reward magnitude (float32-safe: SB3 stores rewards in float32 buffers).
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


@dataclass
class TrialRunner:
    """Runs trials on ``loop`` with a bound ``basis``; disturbances and noise are drawn from the rng
    given to ``run``."""

    loop: ClosedLoop
    basis: Rational
    weight: float | np.ndarray = 1.0
    noise_std: float = 0.0
    disturbance: CableSlab | None = None
    stable_inversion: bool = True

    def feedback_response(self, r: np.ndarray) -> np.ndarray:
        """S r: the noise-free feedback-only error of a task (m)."""
        return self.loop.S.apply(r)

    def feedforward(self, theta: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, dict]:
        """f = C_ff(theta) r (N) and what it took (pre-/post-actuation)."""
        roots = self.basis.denominator_info(theta)
        with np.errstate(over="ignore", invalid="ignore"):
            f = self.basis.apply(theta, r, stable_inversion=self.stable_inversion)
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

    def run(self, theta: np.ndarray, r: np.ndarray, Sr: np.ndarray, feedback_cost: float,
            rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, float, float, dict]:
        """One trial: returns (e, y, cost, reward, info). ``Sr`` is the cached feedback response of r."""
        f, info = self.feedforward(theta, r)
        e = self._error(f, r, Sr, rng)
        return self._finish(e, r, f, theta, feedback_cost, info)

    def _error(self, f: np.ndarray, r: np.ndarray, Sr: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        force = f
        if self.disturbance is not None:
            force = f + self.disturbance.sample(rng, r, self.loop.Ts)
        with np.errstate(over="ignore", invalid="ignore"):
            e = Sr - self.loop.SP.apply(force)
            if self.noise_std > 0:
                e = e - self.loop.S.apply(self.noise_std * rng.standard_normal(r.shape))
        return e

    def _finish(self, e, r, f, theta, feedback_cost, info):
        cost = float(weighted_cost(e, self.weight))
        diverged = not (np.isfinite(cost) and np.all(np.isfinite(f)))
        if diverged:
            e = np.nan_to_num(e, nan=DIVERGED_VALUE, posinf=DIVERGED_VALUE, neginf=-DIVERGED_VALUE)
            f = np.nan_to_num(f, nan=DIVERGED_VALUE, posinf=DIVERGED_VALUE, neginf=-DIVERGED_VALUE)
            cost = float("inf")
            reward = -DIVERGED_VALUE
        else:
            reward = float(max(-cost / feedback_cost, -DIVERGED_VALUE))
        y = r - e
        info.update(cost=cost, normalized_cost=cost / feedback_cost, feedback_cost=feedback_cost,
                    f=f, theta=np.array(theta, dtype=float), diverged=diverged)
        return e, y, cost, reward, info
