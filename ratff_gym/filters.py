"""Causal discrete-time filters built from poles and zeros, applied as second-order sections.

Why not transfer-function coefficients: the closed loops of motion stages (a double pole at z = 1,
Ts <= 1 ms, order 6-10) have polynomial coefficients so ill-conditioned that ``lfilter`` on them is off
by 1e-4..1e-2 relative. Second-order sections built from accurately computed roots are accurate to
~1e-12 and run in compiled code, O(N).

A filter here is

    H(z) = gain * z**(-delay) * prod(1 - z_i z^-1) / prod(1 - p_i z^-1),

i.e. the usual zero-pole-gain form with the relative degree made explicit as a delay.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np
from scipy import signal

from .fpu import flush_denormals

#: Where the CPU's flush-to-zero mode cannot be used (``ratff_gym.fpu``), state entries below this
#: magnitude are set to zero between chunks. It keeps IIR states that decay towards zero (after a move
#: has ended) out of the subnormal range, where arithmetic is ~20x slower. Signals here are physical
#: (metres, newtons); 1e-200 is far below anything meaningful.
FLUSH_THRESHOLD = 1e-200
#: Samples filtered between two flushes of the filter state.
CHUNK = 8192
#: Inputs of at least ``COMPILED_ROWS`` rows and ``COMPILED_SAMPLES`` samples in all are filtered in the
#: compiled kernel (``ratff_gym._filter_kernel``; the same numbers as scipy's sosfilt, all rows at once).
COMPILED_SAMPLES = 1 << 15
COMPILED_ROWS = 4


def _pair_conjugates(roots: np.ndarray, what: str) -> np.ndarray:
    """Return roots as complex with exact conjugate symmetry (needed to form real sections): each root
    above the real axis is matched with the nearest conjugate of a root below it."""
    roots = np.asarray(roots, dtype=complex).ravel()
    if roots.size <= _FEW_ROOTS:
        paired = _pair_exact_conjugates(roots)
        if paired is not None:
            return paired
    if roots.size and not np.all(np.isfinite(roots)):
        raise ValueError(f"{what} contain non-finite values: {roots}")
    is_real = np.abs(roots.imag) <= 1e-12 * np.maximum(1.0, np.abs(roots))
    real = roots[is_real].real
    upper, lower = roots[~is_real & (roots.imag > 0)], np.conj(roots[~is_real & (roots.imag < 0)])
    if upper.size == lower.size and np.array_equal(upper, lower) and np.all(upper.real != 0) and \
            np.all(np.abs(upper) < 1e300):
        # exact conjugates in the same order (as roots of real matrices come): each u meets its own
        # conjugate below, and 0.5 (u + u) is u to the bit (no zero real part whose sign could change)
        return np.concatenate([real.astype(complex), upper, np.conj(upper)])
    upper, lower = list(upper), list(lower)
    if len(upper) != len(lower):
        raise ValueError(f"{what} are not closed under complex conjugation: {roots}")
    pairs = []
    for u in upper:
        i = int(np.argmin(np.abs(np.asarray(lower) - u)))
        v = lower.pop(i)
        if abs(u - v) > 1e-8 * max(1.0, abs(u)):
            raise ValueError(f"{what} are not closed under complex conjugation: {roots}")
        pairs.append(0.5 * (u + v))
    pairs = np.asarray(pairs, dtype=complex)
    return np.concatenate([real.astype(complex), pairs, np.conj(pairs)])


#: Up to this many roots ``_pair_conjugates`` first tries ``_pair_exact_conjugates`` (Python scalars).
_FEW_ROOTS = 32


def _pair_exact_conjugates(roots: np.ndarray) -> np.ndarray | None:
    """``_pair_conjugates(roots)`` for finite roots whose complex ones come as exact conjugates in the same
    order (as the roots of real matrices do), by the same tests and with the same result, in Python
    scalars (the numpy calls on a handful of roots cost more than the work, for every filter built per
    theta); None for any other input (then the general path decides, and raises)."""
    real, upper, lower = [], [], []
    for v in roots.tolist():
        re, im = v.real, v.imag
        if not (math.isfinite(re) and math.isfinite(im)):
            return None
        size = abs(v)
        if abs(im) <= 1e-12 * (size if size > 1.0 else 1.0):
            real.append(complex(re, 0.0))
        elif im > 0:
            if re == 0 or not size < 1e300:
                return None
            upper.append(v)
        else:
            lower.append(v.conjugate())
    if upper != lower:
        return None
    return np.array(real + upper + [u.conjugate() for u in upper], dtype=complex)


def sosfilt_flushed(sos: np.ndarray, x: np.ndarray, zi: np.ndarray | None = None, compiled: bool = True) -> np.ndarray:
    """``scipy.signal.sosfilt`` along the last axis, from state ``zi`` (zero by default), with the state
    flushed of near-zero entries every ``CHUNK`` samples (see ``FLUSH_THRESHOLD``).

    Parameters
    ----------
    sos : numpy.ndarray
        Second-order sections, shape (n_sections, 6).
    x : numpy.ndarray
        Input, samples along the last axis.
    zi : numpy.ndarray or None, optional
        Initial state, shape (n_sections,) + x.shape[:-1] + (2,).
    compiled : bool, optional
        Use the compiled kernels (the same numbers as scipy; False for one-off filtering, which then
        compiles nothing: e.g. a task's set-up before the first trial).

    Returns
    -------
    numpy.ndarray
        The filtered signal, shape of ``x``.
    """
    x = np.asarray(x, dtype=float)
    n = x.shape[-1]
    if zi is None:
        zi = np.zeros((sos.shape[0],) + x.shape[:-1] + (2,))
    with flush_denormals() as flushing:
        if flushing and compiled and _compiled_allowed() and x.size:
            out = _sosfilt_compiled(sos, x, zi)
            if out is not None:
                return out
        if flushing or n <= CHUNK:
            return signal.sosfilt(sos, x, axis=-1, zi=zi)[0]
    out = np.empty_like(x)
    for start in range(0, n, CHUNK):
        stop = min(start + CHUNK, n)
        out[..., start:stop], zi = signal.sosfilt(sos, x[..., start:stop], axis=-1, zi=zi)
        zi[np.abs(zi) < FLUSH_THRESHOLD] = 0.0
    return out


def _compiled_allowed() -> bool:
    """False when ``RATFF_GYM_KERNEL=0`` asks for scipy only (as for the trial kernel)."""
    return os.environ.get("RATFF_GYM_KERNEL", "1") != "0"


def _sosfilt_compiled(sos: np.ndarray, x: np.ndarray, zi: np.ndarray) -> np.ndarray | None:
    """``scipy.signal.sosfilt(sos, x, axis=-1, zi=zi)[0]`` (the same numbers) in the compiled kernels of
    :mod:`ratff_gym._filter_kernel`: with at least ``COMPILED_ROWS`` rows and ``COMPILED_SAMPLES`` samples in
    all, the rows advanced together (SIMD lanes); otherwise one row at a time (no per-call set-up, which
    dominates scipy's sosfilt on short signals). None for sections with a0 != 1 (scipy normalises them)."""
    from ._filter_kernel import sosfilt_row, sosfilt_rows

    sos = np.ascontiguousarray(sos, dtype=float)
    if sos.ndim != 2 or sos.shape[1] != 6 or not np.all(sos[:, 3] == 1.0):
        return None
    rows = np.ascontiguousarray(x.reshape(-1, x.shape[-1]))
    states = np.asarray(zi, dtype=float).reshape(sos.shape[0], rows.shape[0], 2)
    out = np.empty(rows.shape)
    if rows.size >= COMPILED_SAMPLES and rows.shape[0] >= COMPILED_ROWS:
        z0, z1 = np.ascontiguousarray(states[..., 0]), np.ascontiguousarray(states[..., 1])
        sosfilt_rows(sos, rows, z0, z1, out)
    else:
        for i in range(rows.shape[0]):
            z0, z1 = np.ascontiguousarray(states[:, i, 0]), np.ascontiguousarray(states[:, i, 1])
            sosfilt_row(sos, rows[i], z0, z1, out[i])
    return out.reshape(x.shape)


def unit_step_states(sos: np.ndarray) -> np.ndarray:
    """``scipy.signal.sosfilt_zi(sos)``, the same numbers by the same operations (section by section:
    the 2 x 2 solve of ``lfilter_zi`` on I - companion(a)^T, scaled by the gains at z = 1 of the sections
    before), without scipy's per-call array-namespace set-up, which cost more than the solves for the
    few sections of the filters built for every new theta. Sections with a0 != 1 go to scipy.

    Parameters
    ----------
    sos : numpy.ndarray
        Second-order sections, shape (n_sections, 6).

    Returns
    -------
    numpy.ndarray
        Initial states for a unit-step input at rest, shape (n_sections, 2).
    """
    sos = np.asarray(sos, dtype=float)
    if sos.ndim != 2 or sos.shape[1] != 6 or not (sos[:, 3] == 1.0).all():
        return signal.sosfilt_zi(sos)
    # every section's 2 x 2 system in one batched solve (LAPACK's gesv per matrix, as one solve each)
    systems = np.zeros((sos.shape[0], 2, 2))
    systems[:, 0, 0] = 1.0 - (-sos[:, 4] / 1.0)  # I - companion(a)^T, companion(a) = [[-a1, -a2], [1, 0]]
    systems[:, 0, 1] = -1.0
    systems[:, 1, 0] = 0.0 - (-sos[:, 5] / 1.0)
    systems[:, 1, 1] = 1.0
    rhs = sos[:, 1:3] - sos[:, 4:6] * sos[:, :1]
    solved = np.linalg.solve(systems, rhs[..., None])[..., 0]
    zi = np.empty((sos.shape[0], 2))
    scale = 1.0
    for section in range(sos.shape[0]):
        zi[section] = scale * solved[section]
        scale *= sos[section, :3].sum() / sos[section, 3:].sum()
    return zi


def shift(x: np.ndarray, delay: int, hold_end: bool = False, hold_start: bool = False) -> np.ndarray:
    """Delay (delay > 0) or advance (delay < 0) a signal along its last axis.

    The samples shifted in come from outside the window: zeros by default; ``hold_start`` repeats the
    first sample for a delay, ``hold_end`` the last sample for an advance (a signal at rest there).

    Parameters
    ----------
    x : numpy.ndarray
        Signal, samples along the last axis.
    delay : int
        Samples of delay (> 0) or advance (< 0).
    hold_end : bool, optional
        For an advance, fill with the last sample instead of zeros.
    hold_start : bool, optional
        For a delay, fill with the first sample instead of zeros.

    Returns
    -------
    numpy.ndarray
        The shifted signal, shape of ``x`` (``x`` itself when delay is 0).
    """
    if delay == 0:
        return x
    out = np.empty_like(x)
    n = x.shape[-1]
    if delay > 0:
        d = min(delay, n)
        out[..., :d] = x[..., :1] if hold_start else 0.0
        out[..., d:] = x[..., : n - d]
    else:
        a = min(-delay, n)
        out[..., : n - a] = x[..., a:]
        out[..., n - a :] = x[..., -1:] if hold_end else 0.0
    return out


def _all_pole_sos(poles: np.ndarray, gain: float) -> np.ndarray:
    """Sections of gain / prod(1 - p_i z^-1) (conjugate-closed poles, as from ``_pair_conjugates``):
    one section per complex pair or per two real poles, the gain in the first. Faster than
    ``zpk2sos`` for the low-order all-pole filters (B^-1) built in every trial."""
    real = np.sort(poles[poles.imag == 0].real)
    upper = poles[poles.imag > 0]
    rows = [[1.0, 0.0, 0.0, 1.0, -2.0 * p.real, abs(p) ** 2] for p in upper]
    for i in range(0, real.size - 1, 2):
        a, b = real[i], real[i + 1]
        rows.append([1.0, 0.0, 0.0, 1.0, -(a + b), a * b])
    if real.size % 2:
        rows.append([1.0, 0.0, 0.0, 1.0, -real[-1], 0.0])
    sos = np.array(rows, dtype=float)
    sos[0, 0] = gain
    return sos


def _section(num: list, den: list) -> list:
    """[b0, b1, b2, 1, a1, a2] of prod(1 - z_i z^-1) / prod(1 - p_i z^-1) over up to two zeros and two
    poles (conjugate pairs or real roots): the products written out as ``numpy.convolve`` forms them
    in ``scipy.signal.zpk2tf`` (the same rounding, checked bit for bit in the tests)."""
    row = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    for roots, at in ((num, 0), (den, 3)):
        coeffs = [1.0]
        if len(roots) == 1:
            coeffs = [1.0, (-roots[0]).real]
        elif len(roots) == 2:
            a, b = -roots[0], -roots[1]
            coeffs = [1.0, (b + a).real, (a * b).real]
        row[at + 3 - len(coeffs) : at + 3] = coeffs
    return row


def _without(roots: np.ndarray, i: int) -> np.ndarray:
    """``np.delete(roots, i)`` for a 1-D array (the same values in the same order), without its argument
    handling (called for every section built)."""
    return np.concatenate((roots[:i], roots[i + 1 :]))


def _nearest(candidates: np.ndarray, target: complex, which: str = "any") -> int:
    """Index of the candidate nearest to ``target`` ("any", or only "real" or "complex" candidates),
    found by the same sort zpk2sos uses (``argsort``), so that ties go the same way."""
    order = np.abs(candidates - target).argsort()
    if which == "any":
        return int(order[0])
    real = candidates[order].imag == 0
    return int(order[(real if which == "real" else ~real).nonzero()[0][0]])


def nearest_pairing_sos(zeros: np.ndarray, poles: np.ndarray, gain: float) -> np.ndarray:
    """Second-order sections of gain prod(1 - z_i z^-1) / prod(1 - p_i z^-1) (equally many conjugate-
    closed roots, as ``ZpkFilter`` pads them), paired as ``scipy.signal.zpk2sos(..., pairing="nearest")``
    pairs them and with the same coefficients to the bit: the pole nearest the unit circle goes into the
    last section with the zero nearest to it, and so on inward; the gain multiplies the first section.
    zpk2sos itself costs several times more (a polynomial conversion per section), which dominated the
    set-up of the filters for each new theta in the IV update.

    Parameters
    ----------
    zeros : numpy.ndarray
        Complex zeros, conjugate pairs exact (as ``_pair_conjugates`` returns them), as many as poles.
    poles : numpy.ndarray
        Complex poles, conjugate pairs exact.
    gain : float
        Gain.

    Returns
    -------
    numpy.ndarray
        Sections [b0, b1, b2, 1, a1, a2], shape ((n + 1) // 2, 6) for n poles (one section without roots).
    """
    z, p = np.asarray(zeros, dtype=complex), np.asarray(poles, dtype=complex)
    if z.size == 0 and p.size == 0:
        return np.array([[gain, 0.0, 0.0, 1.0, 0.0, 0.0]])
    n_sections = (p.size + 1) // 2
    if p.size % 2:
        z, p = np.append(z, 0.0), np.append(p, 0.0)
    z, p = _upper_then_real(z), _upper_then_real(p)
    p_list = p.tolist()
    p_worst = np.abs(1.0 - np.abs(p)).tolist()  # closeness to the unit circle, smallest first
    rows = [None] * n_sections
    for si in range(n_sections - 1, -1, -1):
        i = min(range(len(p_worst)), key=p_worst.__getitem__)
        p1 = p_list.pop(i)
        del p_worst[i]
        n_real_p = sum(1 for x in p_list if x.imag == 0)
        if p1.imag == 0 and n_real_p == 0:  # the last real pole: with the nearest real zero
            j = _nearest(z, p1, "real")
            num, den = [z[j], 0j], [p1, 0j]
            z = _without(z, j)
        elif p1.imag != 0 and len(p_list) + 1 == z.size and n_real_p == 1 and np.count_nonzero(z.imag == 0) == 1:
            # one real pole and one real zero left besides this pair: the pair takes a complex zero
            j = _nearest(z, p1, "complex")
            num, den = [z[j], np.conj(z[j])], [p1, p1.conjugate()]
            z = _without(z, j)
        else:
            if p1.imag == 0:  # a second real pole: the real one nearest the unit circle
                k = min((m for m, x in enumerate(p_list) if x.imag == 0), key=p_worst.__getitem__)
                den = [p1, p_list.pop(k)]
                del p_worst[k]
            else:
                den = [p1, p1.conjugate()]
            if z.size == 0:
                num = []
            else:
                j = _nearest(z, p1)
                z1 = z[j]
                z = _without(z, j)
                if z1.imag != 0:
                    num = [z1, np.conj(z1)]
                elif z.size:
                    k = _nearest(z, p1, "real")
                    num = [z1, z[k]]
                    z = _without(z, k)
                else:
                    num = [z1]
        rows[si] = _section([complex(x) for x in num], [complex(x) for x in den])
    sos = np.array(rows)
    sos[0, :3] *= gain
    return sos


def _upper_then_real(roots: np.ndarray) -> np.ndarray:
    """One root of each complex pair (the one above the real axis) then the real roots, in the order in
    which zpk2sos meets them: by real part, then |imag|, runs of equal real part (to 100 eps) by |imag|."""
    roots = roots[np.lexsort((np.abs(roots.imag), roots.real))]
    real = roots.imag == 0
    upper = roots[~real & (roots.imag > 0)]
    if upper.size > 1:
        tol = 100 * np.finfo(float).eps
        same = np.diff(upper.real) <= tol * np.abs(upper[:-1])
        edges = np.diff(np.concatenate(([0], same, [0])))
        for start, stop in zip(np.flatnonzero(edges > 0), np.flatnonzero(edges < 0) + 1, strict=True):
            run = upper[start:stop]
            upper[start:stop] = run[np.lexsort([np.abs(run.imag)])]
    return np.concatenate([upper, roots[real].real.astype(complex)])


def zpk_response(zeros: np.ndarray, poles: np.ndarray, gain: float, delay: int, z) -> np.ndarray:
    """gain z^-delay prod(1 - z_i/z) / prod(1 - p_i/z) at complex points z.

    Parameters
    ----------
    zeros : numpy.ndarray
        Complex zeros z_i.
    poles : numpy.ndarray
        Complex poles p_i.
    gain : float
        Gain.
    delay : int
        Delay (samples); negative for an advance.
    z : complex or numpy.ndarray
        Complex points of evaluation.

    Returns
    -------
    numpy.ndarray
        Complex response, shape of ``z``.
    """
    z = np.asarray(z, dtype=complex)
    if z.size <= RESPONSE_BLOCK:
        return _zpk_response_block(zeros, poles, gain, delay, z)
    out = np.empty(z.shape, dtype=complex)
    flat_z, flat_out = z.reshape(-1), out.reshape(-1)
    for start in range(0, flat_z.size, RESPONSE_BLOCK):
        flat_out[start : start + RESPONSE_BLOCK] = _zpk_response_block(zeros, poles, gain, delay,
                                                                       flat_z[start : start + RESPONSE_BLOCK])
    return out


def unit_circle_grid(m: int) -> tuple[np.ndarray, np.ndarray]:
    """(z, 1/z) at the m points z_k = exp(2 pi i k / m), k = 0 .. m - 1, of an m-point DFT, formed as
    ``np.exp(2j * np.pi * np.arange(m) / m)`` and ``1.0 / z`` (the same numbers) and kept for the last
    few m: the complex exponential of a 2^18-point grid costs more than the power responses evaluated on it,
    and the IV step check needs the same grid at every update. The arrays are read-only.

    Parameters
    ----------
    m : int
        Number of points (>= 1).

    Returns
    -------
    tuple of numpy.ndarray
        z and 1/z, complex, shape (m,) each.

    Raises
    ------
    ValueError
        If m is not a positive integer.
    """
    if isinstance(m, bool) or not isinstance(m, int | np.integer) or m < 1:
        raise ValueError(f"m must be a positive integer number of grid points, got {m!r}")
    m = int(m)
    found = _GRIDS.get(m)
    if found is None:
        while len(_GRIDS) >= _GRIDS_KEPT:
            _GRIDS.pop(next(iter(_GRIDS)))
        z = np.exp(2j * np.pi * np.arange(m) / m)
        with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
            zinv = 1.0 / z
        z.flags.writeable = False
        zinv.flags.writeable = False
        found = _GRIDS[m] = (z, zinv)
    return found


#: Grids of ``unit_circle_grid`` kept (one per trial length in use; 2^18 points are 8 MB for the pair).
_GRIDS_KEPT = 4
_GRIDS: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def zpk_power_response(zeros: np.ndarray, poles: np.ndarray, gain: float, delay: int, z,
                       zinv: np.ndarray | None = None) -> np.ndarray:
    """|H(z)|^2 of H = gain z^-delay prod(1 - z_i/z) / prod(1 - p_i/z) at complex points z: the squared
    magnitude of ``zpk_response`` (equal to it to rounding), in one compiled pass over the points for
    grids of at least ``RESPONSE_BLOCK`` points (``_filter_kernel.power_response``: each factor's squared
    magnitude as a real number, no (points, roots) tables).

    Parameters
    ----------
    zeros : numpy.ndarray
        Complex zeros z_i.
    poles : numpy.ndarray
        Complex poles p_i.
    gain : float
        Gain.
    delay : int
        Delay (samples); negative for an advance.
    z : complex or numpy.ndarray
        Complex points of evaluation.
    zinv : numpy.ndarray or None, optional
        ``1.0 / z`` when the caller has it (e.g. from :func:`unit_circle_grid`), shape of ``z``; formed
        here when None.

    Returns
    -------
    numpy.ndarray
        |H(z)|^2 (real, >= 0, inf where a pole is hit), shape of ``z``.
    """
    z = np.asarray(z, dtype=complex)
    if z.size < RESPONSE_BLOCK or not _compiled_allowed():
        return np.abs(zpk_response(zeros, poles, gain, delay, z)) ** 2
    from ._filter_kernel import power_response

    out = np.empty(z.shape)
    if zinv is None:
        with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
            zinv = 1.0 / z
    elif np.shape(zinv) != z.shape:
        raise ValueError(f"zinv must have the shape of z {z.shape}, got {np.shape(zinv)}; pass 1 / z or None")
    zinv = np.ascontiguousarray(np.asarray(zinv, dtype=complex).reshape(-1))
    power_response(zinv, np.ascontiguousarray(np.ravel(zeros), dtype=complex),
                   np.ascontiguousarray(np.ravel(poles), dtype=complex), float(gain) ** 2, int(delay),
                   out.reshape(-1))
    return out


#: Points of evaluation per block in ``zpk_response``: the (points, roots) factor tables of one block stay
#: in cache (on the 2^18-point grids of the IV step check a single table is hundreds of MB).
RESPONSE_BLOCK = 4096


def _zpk_response_block(zeros: np.ndarray, poles: np.ndarray, gain: float, delay: int, z: np.ndarray) -> np.ndarray:
    """``zpk_response`` at the points z (complex array) in one set of numpy operations; the blocks of
    ``zpk_response`` give every point the same operations as one call on all of them (elementwise), so
    the same numbers."""
    zinv = 1.0 / z
    num = np.prod(1.0 - np.multiply.outer(zinv, zeros), axis=-1) if np.size(zeros) else 1.0
    den = np.prod(1.0 - np.multiply.outer(zinv, poles), axis=-1) if np.size(poles) else 1.0
    return gain * zinv**delay * num / den


@dataclass(frozen=True)
class ZpkFilter:
    """A causal, stable-or-not discrete filter given by zeros, poles, gain and delay (see module doc).

    Poles outside the unit circle are allowed here (the filter then simply grows); for a bounded
    noncausal application of such a filter use :class:`ratff_gym.inversion.NoncausalFilter`.
    """

    zeros: np.ndarray
    poles: np.ndarray
    gain: float
    delay: int = 0
    _sos: list = field(default_factory=list, init=False, repr=False, compare=False)  # [sos, unit zi] cache
    _plan: dict = field(default_factory=dict, init=False, repr=False, compare=False)  # the kernels' arrays

    def __post_init__(self) -> None:
        z = _pair_conjugates(self.zeros, "zeros")
        p = _pair_conjugates(self.poles, "poles")
        if not np.isfinite(self.gain):
            raise ValueError(f"gain must be finite, got {self.gain}")
        if int(self.delay) != self.delay:
            raise ValueError(f"delay must be an integer number of samples, got {self.delay}")
        object.__setattr__(self, "zeros", z)
        object.__setattr__(self, "poles", p)
        object.__setattr__(self, "delay", int(self.delay))

    @property
    def sos(self) -> np.ndarray:
        """Second-order sections (built on first use)."""
        if not self._sos:
            if self.zeros.size == 0 and self.poles.size:
                self._sos.append(_all_pole_sos(self.poles, float(self.gain)))
            else:
                n = max(self.zeros.size, self.poles.size, 1)
                zp = np.concatenate([self.zeros, np.zeros(n - self.zeros.size)])
                pp = np.concatenate([self.poles, np.zeros(n - self.poles.size)])
                self._sos.append(nearest_pairing_sos(zp, pp, float(self.gain)))
        return self._sos[0]

    @property
    def order(self) -> int:
        """Number of poles."""
        return int(self.poles.size)

    def apply(self, x: np.ndarray, at_rest: bool = False, compiled: bool = True) -> np.ndarray:
        """Filter ``x`` along its last axis. Shape is preserved.

        By default the filter starts from zero state (the input was zero before the window); with
        ``at_rest=True`` it starts in the steady state of a constant input equal to the first sample
        (the input was at rest at that value), which needs all poles off z = 1.

        Parameters
        ----------
        x : numpy.ndarray
            Input, samples along the last axis.
        at_rest : bool, optional
            Start in the steady state of the first sample (True) or from zero state.
        compiled : bool, optional
            Filter in the compiled kernels (True) or with scipy (the same numbers; see
            :func:`sosfilt_flushed`).

        Returns
        -------
        numpy.ndarray
            The filtered signal, shape of ``x``.
        """
        x = np.asarray(x, dtype=float)
        zi = None
        if at_rest:
            if len(self._sos) < 2:
                self._sos.append(unit_step_states(self.sos))
            unit = self._sos[1].reshape((self.sos.shape[0],) + (1,) * (x.ndim - 1) + (2,))
            zi = unit * x[..., 0][None, ..., None]
        return shift(sosfilt_flushed(self.sos, x, zi, compiled), self.delay, hold_start=at_rest)

    def freqresp(self, z: complex | np.ndarray) -> np.ndarray:
        """Evaluate H at complex points z (e.g. exp(1j*w*Ts)).

        Parameters
        ----------
        z : complex or numpy.ndarray
            Complex points of evaluation.

        Returns
        -------
        numpy.ndarray
            Complex H(z), shape of ``z``.
        """
        return zpk_response(self.zeros, self.poles, self.gain, self.delay, z)

    def __mul__(self, other: ZpkFilter) -> ZpkFilter:
        """Series connection."""
        return ZpkFilter(
            np.concatenate([self.zeros, other.zeros]),
            np.concatenate([self.poles, other.poles]),
            self.gain * other.gain,
            self.delay + other.delay,
        )


def zpk_from_roots(zeros: np.ndarray, poles: np.ndarray, gain_at: complex, value: complex) -> ZpkFilter:
    """Build the filter with the given roots (in z) whose response at ``gain_at`` equals ``value``.

    The delay is the relative degree ``len(poles) - len(zeros)``; the gain is fixed by one reference
    evaluation (for instance from a state-space frequency response), which avoids ever forming the
    ill-conditioned polynomial coefficients.

    Parameters
    ----------
    zeros : numpy.ndarray
        Complex zeros in z (conjugate pairs complete).
    poles : numpy.ndarray
        Complex poles in z (conjugate pairs complete).
    gain_at : complex
        Point where the reference response is known.
    value : complex
        The reference response at ``gain_at``.

    Returns
    -------
    ZpkFilter
        The filter with a real gain.

    Raises
    ------
    ValueError
        If the fitted gain comes out complex (the roots do not match the response).
    """
    zeros = np.asarray(zeros, dtype=complex)
    poles = np.asarray(poles, dtype=complex)
    ratio = complex(value) / complex(zpk_response(zeros, poles, 1.0, poles.size - zeros.size, gain_at))
    if abs(ratio.imag) > 1e-6 * abs(ratio):
        raise ValueError(
            f"roots do not reproduce the reference response (gain came out complex: {ratio:.6g}); "
            "the zeros or poles are inaccurate"
        )
    return ZpkFilter(zeros, poles, ratio.real, poles.size - zeros.size)


def two_sided_apply(causal: ZpkFilter, anticausal: ZpkFilter | None, delay: int, ext: int, x: np.ndarray,
                    hold_end: bool = True, out: np.ndarray | None = None) -> np.ndarray:
    """The two-sided application of ``ratff_gym.inversion.NoncausalFilter.apply`` in one compiled call,
    with the same numbers: the anticausal part backward (from the end of the window, continued ``ext``
    samples before it), then the causal part forward, without the timeline's copies, reversals and
    shifts, and without scipy's per-call set-up (which dominates short signals). Where the CPU cannot
    flush subnormals (``ratff_gym.fpu``), or ``RATFF_GYM_KERNEL=0``, the caller's filter path is used
    (None is returned, and the caller applies its filter itself).

    Parameters
    ----------
    causal : ZpkFilter
        The zeros, stable poles and delay (>= 0) of the filter, applied forward.
    anticausal : ZpkFilter or None
        The reversed-time part of the anti-stable poles (see ``NoncausalFilter``), or None.
    delay : int
        The filter's delay (samples; negative for a time advance).
    ext : int
        Samples the backward pass continues before the window (``NoncausalFilter.extension``).
    x : numpy.ndarray
        Input, shape (N,) or (rows, N) (any unit u).
    hold_end : bool, optional
        Whether the input beyond the window holds its last value (True) or is zero.
    out : numpy.ndarray or None, optional
        Where to write the result: a C-contiguous float64 array of the shape of ``x`` that does not
        overlap it (a buffer reused across calls keeps large outputs from being allocated afresh);
        None: a new array.

    Returns
    -------
    numpy.ndarray or None
        The filtered signal, shape of ``x`` (C-contiguous; ``out`` when given), or None where the compiled
        path is not used (``out`` is then not written).

    Raises
    ------
    ValueError
        If ``out`` has another shape or type, is not C-contiguous or shares memory with ``x``.
    """
    x = np.asarray(x, dtype=float)
    if x.ndim not in (1, 2) or x.shape[-1] == 0 or not _compiled_allowed():
        return None
    causal_sos = _kernel_sections(causal)
    if causal_sos is None:
        return None
    if anticausal is not None:
        anti_sos = _kernel_sections(anticausal)
        if anti_sos is None:
            return None
        anti_unit = _kernel_unit_states(anticausal) if hold_end else np.zeros((anti_sos.shape[0], 2))
        anti_delay = anticausal.delay
    else:
        anti_sos, anti_unit, anti_delay = _NO_SECTIONS, _NO_STATES, 0
    from ._filter_kernel import two_sided_row, two_sided_rows

    if out is not None and (out.shape != x.shape or out.dtype != np.float64 or not out.flags.c_contiguous
                            or not out.flags.writeable or np.may_share_memory(out, x)):
        raise ValueError(f"out must be a writeable C-contiguous float64 array of shape {x.shape} apart from x, got "
                         f"{out.dtype} {out.shape}; pass None for a new array")
    rows = np.ascontiguousarray(x.reshape(-1, x.shape[-1]))  # one compiled signature (a cold cache compiles each)
    given, out = out, (np.empty(rows.shape) if out is None else out.reshape(rows.shape))
    kernel, args = (two_sided_row, (rows[0], out[0])) if rows.shape[0] == 1 else (two_sided_rows, (rows, out))
    with flush_denormals() as flushing:
        if not flushing:
            return None
        kernel(args[0], int(delay), bool(hold_end), int(ext), anti_sos, anti_unit, int(anti_delay), causal_sos,
               int(causal.delay), args[1])
    return out.reshape(x.shape) if given is None else given


_NO_SECTIONS = np.zeros((0, 6))
_NO_STATES = np.zeros((0, 2))


def _kernel_sections(filt: ZpkFilter) -> np.ndarray | None:
    """The filter's sections as the compiled kernels take them (C-contiguous float), None if a section
    has a0 != 1; kept with the filter (the same filter is applied many times per theta)."""
    plan = filt._plan
    if "sos" not in plan:
        sos = np.ascontiguousarray(filt.sos, dtype=float)
        plan["sos"] = sos if (sos[:, 3] == 1.0).all() else None
    return plan["sos"]


def _kernel_unit_states(filt: ZpkFilter) -> np.ndarray:
    """``unit_step_states(filt.sos)`` (C-contiguous float64 as built), kept with the filter."""
    if len(filt._sos) < 2:
        filt._sos.append(unit_step_states(filt.sos))
    return filt._sos[1]
