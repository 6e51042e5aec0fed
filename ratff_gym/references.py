"""Fourth-order (snap-limited) point-to-point reference trajectories.

Implements the "make4" construction of Lambrechts, Boerlage and Steinbuch (2005): a motion profile built
from 15 intervals of piecewise-constant snap (the fourth derivative of position) whose durations are

    t1, t2, t1, t3, t1, t2, t1, t4, t1, t2, t1, t3, t1, t2, t1      (s)

with snap values

    +d, 0, -d, 0, -d, 0, +d, 0, -d, 0, +d, 0, +d, 0, -d             (m/s^4).

Here t1 is the constant-snap time, t2 the constant-jerk time, t3 the constant-acceleration time and t4 the
constant-velocity time; the total duration is T = 8 t1 + 4 t2 + 2 t3 + t4. The peaks are

    jerk  = d t1
    acc   = d t1 (t1 + t2)
    vel   = d t1 (t1 + t2) (2 t1 + t2 + t3)
    dist  = d t1 (t1 + t2) (2 t1 + t2 + t3) (4 t1 + 2 t2 + t3 + t4).

The profile starts and ends at rest (velocity, acceleration and jerk zero) and is antisymmetric about T/2:
x(T - t) = p - x(t). All units are SI (m, s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

__all__ = [
    "Move",
    "second_move",
    "default_move",
    "fourth_order_reference",
    "make4",
    "make4_rounded_together",
    "padding_for",
    "profile",
    "random_move",
    "validate_reference",
]

#: Largest |r| (m) a reference may reach: far above any motion stage, far below where a trial's errors
#: (diverged beyond 1e30 m) and squared costs stop being representable.
MAX_REFERENCE = 1e9

# Relative slack (in samples) used when rounding durations to whole samples and when locating sample
# times on interval edges, so that floating-point noise such as 0.073 / 0.001 = 73.00000000000001 does
# not add a spurious sample.
_SAMPLE_SLACK = 1e-9

# Multiplier of d applied in each of the 15 intervals (the sign pattern of the snap).
_SNAP_SIGNS = np.array([1, 0, -1, 0, -1, 0, 1, 0, -1, 0, 1, 0, 1, 0, -1], dtype=np.float64)

# Which of (t1, t2, t3, t4) gives the duration of each of the 15 intervals.
_DURATION_INDEX = np.array([0, 1, 0, 2, 0, 1, 0, 3, 0, 1, 0, 2, 0, 1, 0])


# --------------------------------------------------------------------------------------------------------
# Input checks
# --------------------------------------------------------------------------------------------------------


def _check_positive(name: str, value: float) -> float:
    """Return `value` as float, raising ValueError naming `name` unless it is finite and > 0."""
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a real number, got {value!r}") from exc
    if not math.isfinite(x) or x <= 0.0:
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")
    return x


def _check_nonzero(name: str, value: float) -> float:
    """Return `value` as float, raising ValueError naming `name` unless it is finite and nonzero."""
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a real number, got {value!r}") from exc
    if not math.isfinite(x) or x == 0.0:
        raise ValueError(f"{name} must be finite and nonzero, got {value!r}")
    return x


def _check_count(name: str, value: int) -> int:
    """Return `value` as int, raising ValueError naming `name` unless it is a non-negative integer."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ValueError(f"{name} must be a non-negative integer, got {value!r}")
    if value < 0:
        raise ValueError(f"{name} must be a non-negative integer, got {value!r}")
    return int(value)


def _check_durations(t: np.ndarray) -> np.ndarray:
    """Return durations `t` (s) as a float64 array of shape (4,), checking t1 > 0 and t2..t4 >= 0."""
    arr = np.asarray(t, dtype=np.float64)
    if arr.shape != (4,):
        raise ValueError(f"t must have shape (4,) = [t1, t2, t3, t4], got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"t must be finite, got {arr.tolist()}")
    if arr[0] <= 0.0 or np.any(arr[1:] < 0.0):
        raise ValueError(f"t must have t1 > 0 and t2, t3, t4 >= 0, got {arr.tolist()}")
    return arr.copy()


def validate_reference(r: np.ndarray) -> np.ndarray:
    """Convert a user reference `r` (m) to a 1-D float64 copy.

    Raises ValueError if `r` is not numeric, not 1-D (shape), has fewer than 2 samples (length) or contains
    NaN/inf (the message gives the first non-finite index).

    Parameters
    ----------
    r : array_like
        Position reference (m), 1-D, at least 2 samples, real and finite.

    Returns
    -------
    numpy.ndarray
        A float64 copy of ``r`` (m), shape (N,).

    Raises
    ------
    ValueError
        For complex or non-numeric values, a wrong shape, fewer than 2 samples, a non-finite value, or
        |r| above ``MAX_REFERENCE`` (m).
    """
    if np.iscomplexobj(r) or (isinstance(r, list | tuple) and any(isinstance(x, complex) for x in r)):
        raise ValueError("reference r must be real (m); got complex values (their imaginary part would be "
                         "dropped)")
    try:
        arr = np.array(r, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"reference r must be a numeric array: {exc}") from exc
    if arr.ndim != 1:
        raise ValueError(f"reference r must be 1-D, got shape {arr.shape}")
    if arr.size < 2:
        raise ValueError(f"reference r must have length >= 2, got length {arr.size}")
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        raise ValueError(f"reference r contains a non-finite value at index {int(bad[0])} ({arr[bad[0]]})")
    peak = float(np.max(np.abs(arr)))
    if peak > MAX_REFERENCE:
        raise ValueError(f"reference r reaches {peak:.3g} m; references must stay within +-{MAX_REFERENCE:g} m "
                         "(beyond that the trial's errors and costs cannot be told from a diverged trial or "
                         "overflow); express r in metres")
    return arr


# --------------------------------------------------------------------------------------------------------
# Closed forms
# --------------------------------------------------------------------------------------------------------


def _peaks(t: np.ndarray, d: float) -> tuple[float, float, float, float]:
    """Peak jerk (m/s^3), acceleration (m/s^2), velocity (m/s) and the distance (m) for durations `t`."""
    t1, t2, t3, t4 = (float(x) for x in t)
    jerk = d * t1
    acc = jerk * (t1 + t2)
    vel = acc * (2.0 * t1 + t2 + t3)
    dist = vel * (4.0 * t1 + 2.0 * t2 + t3 + t4)
    return jerk, acc, vel, dist


def _distance_factor(t: np.ndarray) -> float:
    """Distance per unit snap, t1 (t1 + t2)(2 t1 + t2 + t3)(4 t1 + 2 t2 + t3 + t4) (m per m/s^4)."""
    return _peaks(t, 1.0)[3]


def _clean(duration: float, scale: float) -> float:
    """Clip a computed duration (s) to >= 0 and set round-off residues below 1e-12 `scale` (s) to zero."""
    return 0.0 if duration <= 1e-12 * scale else duration


def _t1(p: float, v: float, a: float, j: float, d: float) -> float:
    """Constant-snap time t1 (s): the largest value allowed by each bound with t2 = t3 = t4 = 0."""
    return min((p / (8.0 * d)) ** 0.25, (v / (2.0 * d)) ** (1.0 / 3.0), math.sqrt(a / d), j / d)


def _t2_by_velocity(t1: float, v: float, d: float) -> float:
    """t2 (s) at which the peak velocity d t1 (t1 + t2)(2 t1 + t2) reaches v (t3 = 0); may be negative."""
    return 0.5 * (-3.0 * t1 + math.sqrt(t1 * t1 + 4.0 * v / (d * t1)))


def _t2_by_distance(t1: float, p: float, d: float) -> float:
    """t2 (s) at which the distance 2 d t1 (t1 + t2)(2 t1 + t2)^2 reaches p (t3 = t4 = 0), >= 0."""

    def excess(u: float) -> float:
        """Distance (m) of the profile with t2 = u, t3 = t4 = 0, minus p."""
        return 2.0 * d * t1 * (t1 + u) * (2.0 * t1 + u) ** 2 - p

    if excess(0.0) >= 0.0:
        return 0.0
    upper = (p / (2.0 * d * t1)) ** (1.0 / 3.0)  # excess(upper) >= 0 since 2 d t1 u^3 <= distance
    return brentq(excess, 0.0, upper, xtol=1e-300, rtol=4.0 * np.finfo(float).eps, maxiter=500)


def _t2(t1: float, p: float, v: float, a: float, d: float) -> float:
    """Constant-jerk time t2 (s) given t1: largest value allowed by a, v and p with t3 = t4 = 0."""
    by_acc = a / (d * t1) - t1  # d t1 (t1 + t2) = a
    return _clean(min(by_acc, _t2_by_velocity(t1, v, d), _t2_by_distance(t1, p, d)), t1)


def _t3(t1: float, t2: float, p: float, v: float, d: float) -> float:
    """Constant-acceleration time t3 (s) given t1, t2: largest value allowed by v and p with t4 = 0."""
    acc = d * t1 * (t1 + t2)
    s = 2.0 * t1 + t2
    by_vel = v / acc - s  # acc (s + t3) = v
    by_dist = 0.5 * (-3.0 * s + math.sqrt(s * s + 4.0 * p / acc))  # acc (s + t3)(2 s + t3) = p
    return _clean(min(by_vel, by_dist), s)


def _t4(t1: float, t2: float, t3: float, p: float, d: float) -> float:
    """Constant-velocity time t4 (s): remaining distance divided by the peak velocity."""
    vel = d * t1 * (t1 + t2) * (2.0 * t1 + t2 + t3)
    rest = 4.0 * t1 + 2.0 * t2 + t3
    return _clean(p / vel - rest, rest)


def _round_up(t: np.ndarray, Ts: float) -> np.ndarray:
    """Round durations `t` (s) up to whole multiples of the sample time `Ts` (s)."""
    counts = np.ceil(t / Ts - _SAMPLE_SLACK)
    return np.maximum(counts, 0.0) * Ts


def _check_bounds(p, v, a, j, d, Ts) -> tuple[float, float, float, float, float, float | None]:
    p_abs = abs(_check_nonzero("p", p))
    v = _check_positive("v", v)
    a = _check_positive("a", a)
    j = _check_positive("j", j)
    d = _check_positive("d", d)
    if Ts is not None:
        Ts = _check_positive("Ts", Ts)
    return p_abs, v, a, j, d, Ts


def _continuous_durations(p_abs: float, v: float, a: float, j: float, d: float) -> np.ndarray:
    t1 = _t1(p_abs, v, a, j, d)
    t2 = _t2(t1, p_abs, v, a, d)
    t3 = _t3(t1, t2, p_abs, v, d)
    t4 = _t4(t1, t2, t3, p_abs, d)
    return np.array([t1, t2, t3, t4], dtype=np.float64)


def _ceil_samples(t: float, Ts: float) -> float:
    """t (s) rounded up to whole samples, ignoring a residue below 1e-9 sample (make4.m's round-off bug:
    ceil of a 4e-19 s residue became a whole sample)."""
    return max(math.ceil(t / Ts - _SAMPLE_SLACK), 0) * Ts


def make4(
    p: float, v: float, a: float, j: float, d: float, Ts: float | None = None
) -> tuple[np.ndarray, float]:
    """Durations t = [t1, t2, t3, t4] (s) and d_used (m/s^4) of the time-optimal snap-limited move, by the
    rule of Lambrechts' ``make4.m``.

    Bounds: distance p (m; only |p| is used, the sign is applied by the caller), velocity v (m/s),
    acceleration a (m/s^2), jerk j (m/s^3) and snap d (m/s^4).

    Ts=None: continuous time, d_used = d. Otherwise the durations are fixed one after the other, as in
    ``make4.m``: each from the distance bound first (with the snap d its phase starts with), rounded up to
    whole samples, and the snap lowered to dd so that the distance holds with equality; then each further
    bound of that duration (velocity, acceleration, jerk for t1; velocity, acceleration for t2; velocity
    for t3) is checked with dd and, when violated, gives the duration anew from d, rounded up, with dd
    from that bound; dd is the next phase's d. t4 is the rest of the distance at the peak velocity. The
    final d meets |p| exactly. Every bound holds. Unlike ``make4.m``, a duration within 1e-9 sample of a
    whole number is not rounded up by one more sample (its round-off bug). For the default wafer move at
    Ts = 0.4 ms this gives t/Ts = [5, 8, 57, 357] (543 intervals); :func:`make4_rounded_together`, the
    rule of the built-in stages' tasks, gives 546.

    Parameters
    ----------
    p : float
        Distance (m), nonzero.
    v : float
        Velocity bound (m/s), > 0.
    a : float
        Acceleration bound (m/s^2), > 0.
    j : float
        Jerk bound (m/s^3), > 0.
    d : float
        Snap bound (m/s^4), > 0.
    Ts : float or None, optional
        Sample time (s); None for continuous time.

    Returns
    -------
    numpy.ndarray
        Durations [t1, t2, t3, t4] (s), shape (4,).
    float
        d_used, the snap of the move (m/s^4), <= d.

    Raises
    ------
    ValueError
        For a zero or non-finite p, or a bound or Ts that is not positive and finite.
    """
    p_abs, v, a, j, d, Ts = _check_bounds(p, v, a, j, d, Ts)
    if Ts is None:
        return _continuous_durations(p_abs, v, a, j, d), d
    # Each duration in make4.m's order of bounds: from the first bound with the snap d of its phase, rounded
    # up, and the snap lowered (dd) so that this bound holds with equality (never above d: round-off); each
    # later bound is checked with dd and, where violated, gives the duration anew (from d, rounded up, dd
    # from that bound).
    t1 = _ceil_samples((p_abs / (8.0 * d)) ** 0.25, Ts)  # distance, t2 = t3 = t4 = 0
    dd = min(d, p_abs / (8.0 * t1**4))
    if v < 2.0 * dd * t1**3:
        t1 = _ceil_samples((v / (2.0 * d)) ** (1.0 / 3.0), Ts)
        dd = min(d, v / (2.0 * t1**3))
    if a < dd * t1**2:
        t1 = _ceil_samples(math.sqrt(a / d), Ts)
        dd = min(d, a / t1**2)
    if j < dd * t1:
        t1 = _ceil_samples(j / d, Ts)
        dd = min(d, j / t1)
    d = dd
    t2 = _ceil_samples(_t2_by_distance(t1, p_abs, d), Ts)  # distance, t3 = t4 = 0
    dd = min(d, p_abs / (2.0 * t1 * (t1 + t2) * (2.0 * t1 + t2) ** 2))
    if v < dd * t1 * (t1 + t2) * (2.0 * t1 + t2):
        t2 = _ceil_samples(_t2_by_velocity(t1, v, d), Ts)
        dd = min(d, v / (t1 * (t1 + t2) * (2.0 * t1 + t2)))
    if a < dd * t1 * (t1 + t2):
        t2 = _ceil_samples(a / (d * t1) - t1, Ts)
        dd = min(d, a / (t1 * (t1 + t2)))
    d = dd
    acc, s = t1 * (t1 + t2), 2.0 * t1 + t2  # acceleration per unit snap, and the velocity's time factor
    t3 = _ceil_samples(0.5 * (-3.0 * s + math.sqrt(s * s + 4.0 * p_abs / (d * acc))), Ts)  # distance, t4 = 0
    dd = min(d, p_abs / (acc * (s + t3) * (2.0 * s + t3)))
    if v < dd * acc * (s + t3):
        t3 = _ceil_samples(v / (d * acc) - s, Ts)
        dd = min(d, v / (acc * (s + t3)))
    d = dd
    t4 = _ceil_samples(p_abs / (d * acc * (s + t3)) - (2.0 * s + t3), Ts)  # the rest at the peak velocity
    t = np.array([t1, t2, t3, t4], dtype=np.float64)
    return t, min(d, p_abs / _distance_factor(t))


def make4_rounded_together(
    p: float, v: float, a: float, j: float, d: float, Ts: float | None = None
) -> tuple[np.ndarray, float]:
    """Durations and d_used of the snap-limited move by the rule of the built-in stages' tasks: the four
    continuous-time durations (computed with the original d) are each rounded up to whole samples, and d
    is lowered once so that |p| is met exactly. Because each rounded duration is >= the continuous one,
    every bound holds; the move is a few samples longer than :func:`make4`'s (546 vs 543 intervals for
    the default wafer move). Arguments and returns as :func:`make4`; Ts=None gives the same as make4.

    Parameters
    ----------
    p : float
        Distance (m), nonzero.
    v : float
        Velocity bound (m/s), > 0.
    a : float
        Acceleration bound (m/s^2), > 0.
    j : float
        Jerk bound (m/s^3), > 0.
    d : float
        Snap bound (m/s^4), > 0.
    Ts : float or None, optional
        Sample time (s); None for continuous time.

    Returns
    -------
    numpy.ndarray
        Durations [t1, t2, t3, t4] (s), shape (4,).
    float
        d_used, the snap of the move (m/s^4), <= d.

    Raises
    ------
    ValueError
        For a zero or non-finite p, or a bound or Ts that is not positive and finite.
    """
    p_abs, v, a, j, d, Ts = _check_bounds(p, v, a, j, d, Ts)
    t = _continuous_durations(p_abs, v, a, j, d)
    if Ts is None:
        return t, d
    t = _round_up(t, Ts)
    d_used = min(d, p_abs / _distance_factor(t))
    return t, d_used


#: Discrete duration rules by name (``fourth_order_reference(..., rule=...)``).
DURATION_RULES = {"make4": make4, "rounded_together": make4_rounded_together}


# --------------------------------------------------------------------------------------------------------
# Sampling
# --------------------------------------------------------------------------------------------------------


def _interval_table(t: np.ndarray, d: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Start times (s), snaps (m/s^4) and start states [x, v, a, j] of the 15 constant-snap intervals.

    The state at each interval start is propagated exactly with the Taylor polynomial of the previous
    interval. Returns (edges of shape (16,), snaps of shape (15,), states of shape (15, 4)).
    """
    durations = t[_DURATION_INDEX]
    snaps = d * _SNAP_SIGNS
    edges = np.concatenate(([0.0], np.cumsum(durations)))
    states = np.zeros((15, 4))
    for i in range(14):
        states[i + 1] = _advance(states[i], snaps[i], durations[i])
    return edges, snaps, states


def _advance(state: np.ndarray, snap: float, tau: float) -> np.ndarray:
    """State [x, v, a, j] after `tau` seconds of constant `snap`, starting from `state` (exact)."""
    x, v, a, j = state
    return np.array(
        [
            x + tau * (v + tau * (a / 2.0 + tau * (j / 6.0 + tau * snap / 24.0))),
            v + tau * (a + tau * (j / 2.0 + tau * snap / 6.0)),
            a + tau * (j + tau * snap / 2.0),
            j + tau * snap,
        ]
    )


def profile(t: np.ndarray, d: float, Ts: float, n_samples: int | None = None) -> dict[str, np.ndarray]:
    """Sample the snap-limited profile with durations `t` (s) and snap `d` (m/s^4) at k*Ts, k = 0..n-1.

    n = round(T/Ts) + 1 by default (T = 8 t1 + 4 t2 + 2 t3 + t4). Beyond T the position holds the final
    distance p = d t1 (t1+t2)(2t1+t2+t3)(4t1+2t2+t3+t4) and all derivatives are zero; a negative `d` gives the
    mirrored (backward) profile. A sample time that falls on an interval edge (to within 1e-9 Ts) uses the
    interval starting there, so with durations that are multiples of Ts the snap at sample k is the snap on
    [k Ts, (k+1) Ts). Evaluation is exact and vectorised: each sample's interval is found by np.searchsorted
    and the local quartic is evaluated with Horner's scheme.

    Returns a dict with keys 'x' (m), 'v' (m/s), 'a' (m/s^2), 'j' (m/s^3) and 's' (m/s^4), each of shape (n,).

    Parameters
    ----------
    t : numpy.ndarray
        Durations [t1, t2, t3, t4] (s), t1 > 0, the others >= 0.
    d : float
        Snap (m/s^4), nonzero; negative for a backward move.
    Ts : float
        Sample time (s), > 0.
    n_samples : int or None, optional
        Number of samples; None for round(T/Ts) + 1.

    Returns
    -------
    dict of str to numpy.ndarray
        'x' (m), 'v' (m/s), 'a' (m/s^2), 'j' (m/s^3), 's' (m/s^4), each of shape (n,).

    Raises
    ------
    ValueError
        For invalid durations, a zero snap, a non-positive Ts or a bad sample count.
    """
    t = _check_durations(t)
    d = _check_nonzero("d", d)
    Ts = _check_positive("Ts", Ts)
    total = float(8.0 * t[0] + 4.0 * t[1] + 2.0 * t[2] + t[3])
    n = int(round(total / Ts)) + 1 if n_samples is None else _check_count("n_samples", n_samples)

    edges, snaps, states = _interval_table(t, d)
    times = np.arange(n, dtype=np.float64) * Ts
    slack = _SAMPLE_SLACK * Ts
    idx = np.clip(np.searchsorted(edges, times + slack, side="right") - 1, 0, 14)
    tau = times - edges[idx]
    s = snaps[idx]
    x0, v0, a0, j0 = states[idx].T

    out = {
        "x": x0 + tau * (v0 + tau * (a0 / 2.0 + tau * (j0 / 6.0 + tau * s / 24.0))),
        "v": v0 + tau * (a0 + tau * (j0 / 2.0 + tau * s / 6.0)),
        "a": a0 + tau * (j0 + tau * s / 2.0),
        "j": j0 + tau * s,
        "s": s.copy(),
    }
    done = times >= total - slack
    out["x"][done] = d * _distance_factor(t)
    for key in ("v", "a", "j", "s"):
        out[key][done] = 0.0
    return out


# --------------------------------------------------------------------------------------------------------
# Moves and references
# --------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Move:
    """Bounds of one point-to-point move.

    p: distance (m), nonzero; negative means moving backwards (the sign applies to the whole profile).
    v, a, j, d: positive bounds on velocity (m/s), acceleration (m/s^2), jerk (m/s^3) and snap (m/s^4).
    """

    p: float
    v: float
    a: float
    j: float
    d: float

    def __post_init__(self) -> None:
        """Check that p is finite and nonzero and that v, a, j, d are finite and positive."""
        _check_nonzero("p", self.p)
        for name in ("v", "a", "j", "d"):
            _check_positive(name, getattr(self, name))


def padding_for(Ts: float, seconds: float) -> int:
    """Number of samples (rounded up) covering `seconds` (s) at sample time `Ts` (s).

    Parameters
    ----------
    Ts : float
        Sample time (s), > 0.
    seconds : float
        Duration to cover (s), finite and >= 0.

    Returns
    -------
    int
        Samples, ceil(seconds / Ts) (a residue below 1e-9 sample is not rounded up).

    Raises
    ------
    ValueError
        For a non-positive Ts or a negative, non-finite or non-numeric ``seconds``.
    """
    Ts = _check_positive("Ts", Ts)
    try:
        sec = float(seconds)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"seconds must be a real number, got {seconds!r}") from exc
    if not math.isfinite(sec) or sec < 0.0:
        raise ValueError(f"seconds must be finite and >= 0, got {seconds!r}")
    return max(0, math.ceil(sec / Ts - _SAMPLE_SLACK))


def fourth_order_reference(move: Move, Ts: float, pre: int = 0, post: int = 0, dwell: int = 0,
                           rule: str = "rounded_together") -> np.ndarray:
    """Sampled position reference (m), float64, for `move` at sample time `Ts` (s).

    Layout: `pre` samples at 0, then the n_move = T/Ts + 1 samples of the move (durations whole multiples
    of Ts, so sample 0 of the move is 0 and its last sample is move.p exactly), then move.p held for
    `dwell + post` samples. Returns shape (pre + n_move + dwell + post,). ``rule``: how durations are
    rounded to samples, "rounded_together" (:func:`make4_rounded_together`, the default: the built-in
    stages' tasks) or "make4" (:func:`make4`, the rule of make4.m).

    Parameters
    ----------
    move : Move
        Bounds of the move.
    Ts : float
        Sample time (s), > 0.
    pre : int, optional
        Samples at rest at 0 before the move.
    post : int, optional
        Samples at rest at move.p after the dwell.
    dwell : int, optional
        Samples at rest at move.p right after the move.
    rule : str, optional
        Duration rule, a key of ``DURATION_RULES``.

    Returns
    -------
    numpy.ndarray
        Position reference (m), shape (pre + n_move + dwell + post,).

    Raises
    ------
    ValueError
        For an unknown rule, a ``move`` that is not a Move, bad sample counts or a non-positive Ts.
    """
    if rule not in DURATION_RULES:
        raise ValueError(f"rule must be one of {sorted(DURATION_RULES)}, got {rule!r}")
    if not isinstance(move, Move):
        raise ValueError(f"move must be a Move, got {type(move).__name__}")
    pre = _check_count("pre", pre)
    post = _check_count("post", post)
    dwell = _check_count("dwell", dwell)
    t, d_used = DURATION_RULES[rule](move.p, move.v, move.a, move.j, move.d, Ts)
    x = profile(t, d_used, Ts)["x"]
    x[-1] = abs(move.p)
    x = math.copysign(1.0, move.p) * x
    return np.concatenate((np.zeros(pre), x, np.full(dwell + post, float(move.p))))


def default_move() -> Move:
    """The default wafer-stage move: 0.27 m, v = 1.5 m/s, a = 50 m/s^2, j = 1e4 m/s^3, d = 5e6 m/s^4.

    An aggressive scan-like move (about 5 g) whose snap content excites the first flexible mode, so the
    difference between bases is visible. It takes 0.217 s in continuous time and 0.2184 s at
    Ts = 1/2500 s (546 sample intervals, i.e. 547 samples); all four durations are nonzero.
    """
    return Move(p=0.27, v=1.5, a=50.0, j=1e4, d=5e6)


def second_move() -> Move:
    """The second move of the extrapolation pair (``ratff_gym.tasks.TaskSet.pair``): 60 % of the default
    distance, lower v, a, j and d bounds (v = 1 m/s, a = 35 m/s^2, j = 8e3 m/s^3, d = 4e6 m/s^4)."""
    base = default_move()
    return Move(p=0.6 * base.p, v=1.0, a=35.0, j=8e3, d=4e6)


def _log_uniform(rng: np.random.Generator, centre: float, spread: float) -> float:
    """Draw log-uniformly from [centre (1 - spread), centre (1 + spread)] for centre > 0."""
    return centre * math.exp(rng.uniform(math.log1p(-spread), math.log1p(spread)))


def random_move(rng: np.random.Generator, base: Move | None = None, spread: float = 0.3) -> Move:
    """A random move for non-repeating tasks.

    Each of |p|, v, a, j, d is drawn log-uniformly within [x (1 - spread), x (1 + spread)] of `base`
    (default_move() if None); the sign of p is kept. 0 <= spread < 1. Uses only `rng`.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of randomness (the only one used).
    base : Move or None, optional
        Centre of the draw; None for :func:`default_move`.
    spread : float, optional
        Relative half-width of the log-uniform draw, 0 <= spread < 1.

    Returns
    -------
    Move
        The drawn move (p with the sign of base.p).

    Raises
    ------
    ValueError
        If ``rng`` is not a Generator, ``base`` not a Move or None, or ``spread`` outside [0, 1).
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    base = default_move() if base is None else base
    if not isinstance(base, Move):
        raise ValueError(f"base must be a Move or None, got {type(base).__name__}")
    try:
        spread = float(spread)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"spread must be a real number, got {spread!r}") from exc
    if not (0.0 <= spread < 1.0):
        raise ValueError(f"spread must satisfy 0 <= spread < 1, got {spread!r}")
    p = math.copysign(_log_uniform(rng, abs(base.p), spread), base.p)
    v, a, j, d = (_log_uniform(rng, x, spread) for x in (base.v, base.a, base.j, base.d))
    return Move(p=p, v=v, a=a, j=j, d=d)
