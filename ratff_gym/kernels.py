"""Compiled trials for a batch of parameter vectors: the fast path of :class:`ratff_gym.trial.TrialRunner`.

For each row (its own theta) one backward and one forward pass over the trial:

- backward (rational bases): x = (Psi_A r) theta_A formed on the fly, the anti-stable part of
  B(theta)^-1 from the end of the window (the input held at rest beyond it) and on before the window
  until its tail is below ``EXTENSION_EPS`` (the pre-actuation the window cannot hold still sets the
  state of the causal part: the result is the exact two-sided filter on the window, not a truncation);
- forward: the causal part of B^-1 gives f, then SP (f + d), S v, e = S r - SP (f + d) - S v, y = r - e,
  the cost sum_t w_t e_t^2 and max|e| in the same loop.

B(theta)^-1 is built for all rows at once: roots of B in xi by one stacked eigenvalue call on the
companion matrices (the same matrices ``numpy.roots`` forms, so the same roots as the reference path),
mapped to z and turned into second-order sections straight from the paired roots. No BLAS call is made
per trial (the regressor products are loops in the kernel), so trials never start BLAS threads.

numba and the compiled kernel load on the first trial, not on ``import ratff_gym``; the compiled code is
cached on disk (numba ``cache=True``), so only the first process after an install compiles it.
Set ``RATFF_GYM_KERNEL=0`` to run every trial on the scipy reference path instead.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from .inversion import UNIT_CIRCLE_TOL, UnitCircleRootError, decay_samples, extension_samples

#: Samples of the noise and disturbance buffers filled per block of rows (about 1 MB each).
BLOCK_SAMPLES = 1 << 17
#: Roots with |imag| <= this times max(1, |p|) count as real (as in ``ratff_gym.filters``).
REAL_TOL = 1e-12
#: Relative size at which the pre- and post-actuation of info's n_pre/n_post count as decayed.
INFO_EPS = 1e-10

#: Kernel modes (the values of ``ratff_gym._trial_kernel``).
MODE_RATIONAL, MODE_LINEAR, MODE_FREE = 0, 1, 2

_kernel = None
_blas_controller = None


def single_threaded_blas():
    """A context in which BLAS runs on one thread (``threadpoolctl``): for code that still makes small
    BLAS products per trial (the scipy reference path), so that parallel workers do not oversubscribe
    the cores. Entering it costs ~0.1 ms, so the compiled path makes no BLAS call instead."""
    global _blas_controller
    if _blas_controller is None:
        from threadpoolctl import ThreadpoolController

        _blas_controller = ThreadpoolController()
    return _blas_controller.limit(limits=1, user_api="blas")


def enabled() -> bool:
    """False when ``RATFF_GYM_KERNEL=0`` asks for the scipy reference path."""
    return os.environ.get("RATFF_GYM_KERNEL", "1") != "0"


def kernel_module():
    """The compiled kernel module (imports numba and compiles or loads the cache on first use)."""
    global _kernel
    if _kernel is None:
        from . import _trial_kernel

        _kernel = _trial_kernel
    return _kernel


@dataclass(frozen=True)
class InverseDenominators:
    """B(theta)^-1 of a batch of rows as kernel input, with what the info dict reports per row."""

    causal: np.ndarray  # (rows, m, 5) sections of the causal part
    anti: np.ndarray  # (rows, m, 5) sections of the anti-stable part in reversed time
    gain: np.ndarray  # (rows,) 1/gain of B times the anticausal gain
    n_ext: np.ndarray  # (rows,) samples the anticausal tail is continued before the window
    tail: np.ndarray  # (rows,) relative size of the anticausal tail left out before the window
    needs_stable_inversion: np.ndarray  # (rows,) bool
    n_pre: np.ndarray  # (rows,) int
    n_post: np.ndarray  # (rows,) int


def _denominator_coefficients(basis, theta_b: np.ndarray) -> np.ndarray:
    """Coefficients of B in ascending powers of xi for each row (the rule of ``Rational``: a term whose
    largest gain |theta_q| (2/tau)^q is below 1e-9 is dropped)."""
    rows = theta_b.shape[0]
    q = np.array(basis.denominator, dtype=int)
    coeffs = np.zeros((rows, int(q.max()) + 1))
    coeffs[:, 0] = 1.0
    small = np.abs(theta_b) * (2.0 / basis.time_scale) ** q.astype(float) < 1e-9
    coeffs[:, q] = np.where(small, 0.0, theta_b)
    return coeffs


def _roots_xi(coeffs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Roots in xi of each row's B (padded with zeros), their count per row and the leading coefficients.
    Rows of the same degree share one stacked eigenvalue call on numpy.roots' companion matrices."""
    rows, width = coeffs.shape
    nonzero = coeffs != 0.0
    degree = width - 1 - np.argmax(nonzero[:, ::-1], axis=1)
    roots = np.zeros((rows, max(width - 1, 1)), dtype=complex)
    lead = coeffs[np.arange(rows), degree]
    for d in np.unique(degree):
        if d == 0:
            continue
        idx = np.flatnonzero(degree == d)
        desc = coeffs[idx, d::-1]  # descending powers, leading coefficient first
        comp = np.zeros((idx.size, d, d))
        comp[:, 0, :] = -desc[:, 1:] / desc[:, :1]
        if d > 1:
            comp[:, np.arange(1, d), np.arange(d - 1)] = 1.0
        roots[idx, :d] = np.linalg.eigvals(comp)
    return roots, degree, lead


def inverse_denominators(basis, thetas: np.ndarray, stable_inversion: bool, N: int) -> InverseDenominators:
    """B(theta)^-1 for each row of ``thetas`` (rows, n_params) of a rational basis. Raises
    :class:`UnitCircleRootError` for a pole on the unit circle and ValueError for a pole at infinity, as
    the reference path does."""
    tau = basis.time_scale
    coeffs = _denominator_coefficients(basis, thetas[:, basis.n_a:])
    xi, count, lead = _roots_xi(coeffs)
    valid = np.arange(xi.shape[1])[None, :] < count[:, None]
    w = np.where(valid, 1.0 - tau * xi, 1.0)
    if np.any(np.abs(w) < 1e-12):
        raise ValueError("B(theta) has a root at xi = 1/tau (a pole at z = infinity): C_ff would be "
                         "improper; change theta_B")
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        poles = np.where(valid, 1.0 / w, 0.0)
        gain_b = np.where(count > 0, (lead * np.prod(w / tau, axis=1)).real, 1.0)
    if not np.all(np.isfinite(poles)):
        raise ValueError(f"poles must be finite, got {poles[~np.all(np.isfinite(poles), axis=1)][0]}")
    mag = np.abs(poles)
    on_circle = valid & (np.abs(mag - 1.0) < UNIT_CIRCLE_TOL)
    if np.any(on_circle):
        bad = poles[on_circle][0]
        raise UnitCircleRootError(
            f"pole at z = {bad:.12g} (|z| = {abs(bad):.12g}) lies on the unit circle; such a filter "
            f"has no bounded inverse (stable inversion needs | |z| - 1 | > {UNIT_CIRCLE_TOL:g}); "
            "regularise or change the parameters")
    causal, anti, anti_gain, rho_anti = binv_sections(poles, valid, bool(stable_inversion))
    unstable = valid & (mag > 1.0)
    stable = valid & (mag < 1.0)
    needs = np.any(unstable, axis=1)
    rho_pre = np.max(np.where(unstable, 1.0 / np.where(unstable, mag, 1.0), 0.0), axis=1)
    rho_post = np.max(np.where(stable, mag, 0.0), axis=1)
    n_pre = np.array([decay_samples(float(x), INFO_EPS) for x in rho_pre], dtype=np.int64)
    n_post = np.array([decay_samples(float(x), INFO_EPS) for x in rho_post], dtype=np.int64)
    ext = [extension_samples(float(x), N) for x in rho_anti]
    return InverseDenominators(causal, anti, anti_gain / gain_b, np.array([e[0] for e in ext], dtype=np.int64),
                               np.array([e[1] for e in ext]), needs, n_pre, n_post)


def _sort_rows(values: np.ndarray, member: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each row's members in ascending order first (non-members after them), and the member count."""
    keyed = np.where(member, values, np.inf)
    return np.sort(keyed, axis=1), member.sum(axis=1)


def _group_sections(poles: np.ndarray, member: np.ndarray, backward: bool) -> np.ndarray:
    """Sections (rows, slots, 5) of the poles in ``member`` (closed under conjugation): one per complex
    pair, one per two real poles (sorted), one for an odd real pole; identities [1, 0, 0, 0, 0] fill
    unused slots. Causal: 1/((1 - p z^-1)(1 - q z^-1)). Backward (a = the reversed-time pole): the
    strictly causal rho^2/((1 - a rho)(1 - b rho)) or rho/(1 - a rho)."""
    rows, m = poles.shape
    mag = np.abs(poles)
    real = member & (np.abs(poles.imag) <= REAL_TOL * np.maximum(1.0, mag))
    upper = member & ~real & (poles.imag > 0)
    n_pair_slots = m // 2
    sec = np.zeros((rows, 2 * n_pair_slots + 1, 5))
    sec[:, :, 0] = 1.0
    # complex pairs: the upper member of each
    n_u = upper.sum(axis=1)
    order = np.argsort(np.where(upper, poles.real, np.inf), axis=1, kind="stable")
    up_sorted = np.take_along_axis(poles, order, axis=1)[:, :n_pair_slots]
    used = np.arange(n_pair_slots)[None, :] < n_u[:, None]
    block = sec[:, :n_pair_slots]
    block[:, :, 3] = np.where(used, -2.0 * up_sorted.real, 0.0)
    block[:, :, 4] = np.where(used, up_sorted.real**2 + up_sorted.imag**2, 0.0)
    # real poles, sorted and paired
    re_r, n_r = _sort_rows(poles.real, real)
    a, b = re_r[:, 0 : 2 * n_pair_slots : 2], re_r[:, 1 : 2 * n_pair_slots + 1 : 2]
    pair_used = 2 * np.arange(n_pair_slots)[None, :] + 1 < n_r[:, None]
    block = sec[:, n_pair_slots : 2 * n_pair_slots]
    with np.errstate(invalid="ignore"):
        block[:, :, 3] = np.where(pair_used, -(a + b), 0.0)
        block[:, :, 4] = np.where(pair_used, a * b, 0.0)
    odd = n_r % 2 == 1
    last = np.take_along_axis(re_r, np.maximum(n_r - 1, 0)[:, None], axis=1)[:, 0]
    sec[:, -1, 3] = np.where(odd, -last, 0.0)
    if backward:
        both = np.concatenate([used, pair_used], axis=1)
        sec[:, : 2 * n_pair_slots, 0] = np.where(both, 0.0, 1.0)
        sec[:, : 2 * n_pair_slots, 2] = np.where(both, 1.0, 0.0)
        sec[:, -1, 0] = np.where(odd, 0.0, 1.0)
        sec[:, -1, 1] = np.where(odd, 1.0, 0.0)
    # drop slots that are identities in every row
    identity = np.all(sec == np.array([1.0, 0.0, 0.0, 0.0, 0.0]), axis=2)
    keep = ~np.all(identity, axis=0)
    if not np.any(keep):
        keep[0] = True
    return np.ascontiguousarray(sec[:, keep])


def binv_sections(poles: np.ndarray, valid: np.ndarray, stable_inversion: bool):
    """Sections of B(theta)^-1 for each row from its poles (``poles[i][valid[i]]``, closed under
    conjugation), built straight from the paired roots.

    Returns (causal, anti, anti_gain, rho_anti): sections (rows, slots, 5) of the causal part (the stable
    poles; all poles when ``stable_inversion`` is False) and of the anti-stable part in reversed time
    (a = 1/p), the anticausal gain prod(-a) per row, and the largest |a| (0 without anti-stable poles).
    """
    backward = valid & (np.abs(poles) > 1.0) if stable_inversion else np.zeros_like(valid)
    forward = valid & ~backward
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(backward, 1.0 / np.where(backward, poles, 1.0), 0.0)
    causal = _group_sections(poles, forward, backward=False)
    anti = _group_sections(inv, backward, backward=True)
    anti_gain = np.prod(np.where(backward, -inv, 1.0), axis=1).real
    rho_anti = np.max(np.where(backward, np.abs(inv), 0.0), axis=1)
    return causal, anti, anti_gain, rho_anti


def _as_rows(a: np.ndarray, N: int, tail: tuple[int, ...] = ()) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(a, dtype=float).reshape((-1, N) + tail))


def run_trials(mode: int, thetas: np.ndarray, r: np.ndarray, Sr: np.ndarray, psi: np.ndarray | None,
               sp_psi: np.ndarray | None, binv: InverseDenominators | None, S, SP, weight,
               draw_rows, noise_std: float, E: np.ndarray, Y: np.ndarray, F: np.ndarray):
    """Run the trials of every row in blocks; fills E, Y, F (rows, N) and returns (cost, max|e|,
    all(isfinite(f))) per row. ``draw_rows(start, stop, noise, dist)`` fills the block's standard normals
    and disturbance forces (arrays with zero columns when absent), row by row from each row's generator."""
    k = kernel_module()
    rows, N = E.shape
    r, Sr = _as_rows(r, N), _as_rows(Sr, N)
    n_cols = 1 if psi is None else psi.shape[-1]
    psi = np.zeros((1, 1, 1)) if psi is None else _as_rows(psi, N, (n_cols,))
    sp_psi = np.zeros((1, 1, 1)) if sp_psi is None else _as_rows(sp_psi, N, (n_cols,))
    if binv is None:
        ident = np.zeros((rows, 1, 5))
        ident[:, :, 0] = 1.0
        causal = anti = ident
        gain, n_ext = np.ones(rows), np.zeros(rows, dtype=np.int64)
    else:
        causal, anti, gain, n_ext = binv.causal, binv.anti, binv.gain, binv.n_ext
    weight = np.ascontiguousarray(np.atleast_1d(np.asarray(weight, dtype=float)))
    ext = np.empty(max(int(n_ext.max(initial=0)), 1))
    cost, peak = np.empty(rows), np.empty(rows)
    finite = np.empty(rows, dtype=np.bool_)
    thetas = np.ascontiguousarray(thetas, dtype=float)
    block = max(1, min(rows, BLOCK_SAMPLES // max(N, 1)))
    per_row_task = r.shape[0] > 1
    for start in range(0, rows, block):
        stop = min(start + block, rows)
        noise, dist = draw_rows(start, stop)
        sl = slice(start, stop)
        task_sl = sl if per_row_task else slice(0, 1)
        k.run_block(mode, psi[task_sl] if psi.shape[0] > 1 else psi,
                    sp_psi[task_sl] if sp_psi.shape[0] > 1 else sp_psi, r[task_sl], Sr[task_sl], thetas[sl],
                    causal[sl], anti[sl], gain[sl], n_ext[sl], S.sections, S.delay, SP.sections, SP.delay, weight,
                    noise, float(noise_std), dist, E[sl], Y[sl], F[sl], cost[sl], peak[sl], finite[sl], ext)
    return cost, peak, finite


@dataclass(frozen=True)
class LoopSections:
    """A causal filter as kernel input: sections [b0, b1, b2, a1, a2] and a delay (samples >= 0)."""

    sections: np.ndarray
    delay: int

    @classmethod
    def of(cls, filt) -> LoopSections:
        """From a :class:`ratff_gym.filters.ZpkFilter` (gain in its first section)."""
        if filt.delay < 0:
            raise ValueError(f"the loop filters must be causal (delay >= 0), got delay {filt.delay}")
        sos = np.asarray(filt.sos, dtype=float)
        if not np.allclose(sos[:, 3], 1.0):
            sos = sos / sos[:, 3:4]
        return cls(np.ascontiguousarray(sos[:, [0, 1, 2, 4, 5]]), int(filt.delay))
