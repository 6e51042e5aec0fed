"""Trial-varying disturbances: a low-frequency force such as a cable slab (Blanken et al. VII-B)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal


@dataclass(frozen=True)
class CableSlab:
    """Force disturbance (N) acting on the plant input: a position-dependent spring force of the cable
    slab, -stiffness * (r - r[0]), plus random low-frequency force (white noise through a first-order
    low-pass at ``bandwidth_hz``, scaled to standard deviation ``force_std``), new in every trial.

    stiffness: N/m; force_std: N; bandwidth_hz: Hz.
    """

    stiffness: float = 200.0
    force_std: float = 0.5
    bandwidth_hz: float = 5.0

    def __post_init__(self) -> None:
        for name in ("stiffness", "force_std", "bandwidth_hz"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"CableSlab.{name} must be finite and non-negative, got {value}")
        if self.bandwidth_hz == 0:
            raise ValueError("CableSlab.bandwidth_hz must be positive")

    def sample(self, rng: np.random.Generator, r: np.ndarray, Ts: float) -> np.ndarray:
        """One trial's force (N), same shape as r (time on the last axis), drawn from ``rng``.

        Parameters
        ----------
        rng : numpy.random.Generator
            Source of the random force.
        r : numpy.ndarray
            Reference (m), samples along the last axis.
        Ts : float
            Sample time (s).

        Returns
        -------
        numpy.ndarray
            Force (N), shape of ``r``.
        """
        r = np.asarray(r, dtype=float)
        force = -self.stiffness * (r - r[..., :1])
        if self.force_std > 0:
            a = np.exp(-2 * np.pi * self.bandwidth_hz * Ts)
            white = rng.standard_normal(r.shape)
            # unit-variance first-order low-pass: y[n] = a y[n-1] + sqrt(1 - a^2) w[n]
            force = force + self.force_std * signal.lfilter([np.sqrt(1 - a * a)], [1.0, -a], white, axis=-1)
        return force


def as_disturbance(value) -> CableSlab | None:
    """Normalise the env's ``disturbance`` argument: None/False (off), True (default CableSlab), a dict
    of CableSlab fields, or a CableSlab.

    Parameters
    ----------
    value : None, bool, dict or CableSlab
        The env's ``disturbance`` argument.

    Returns
    -------
    CableSlab or None
        The disturbance, or None when off.

    Raises
    ------
    ValueError
        For any other value (and as CableSlab for invalid fields).
    """
    if value is None or value is False:
        return None
    if value is True:
        return CableSlab()
    if isinstance(value, CableSlab):
        return value
    if isinstance(value, dict):
        return CableSlab(**value)
    raise ValueError(f"disturbance must be None, True, a dict of CableSlab fields or a CableSlab, got {value!r}")
