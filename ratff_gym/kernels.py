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

import math
import os
from dataclasses import dataclass, field

import numpy as np

from .inversion import EXTENSION_EPS, UNIT_CIRCLE_TOL, UnitCircleRootError, max_extension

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


#: Samples (rows x columns) from which the noise is drawn in compiled code: a call costs ~1 us more than
#: NumPy's (the generators' addresses, numba's dispatch) and a sample ~5 ns less (measured: 2.1 against
#: 1.2 us for one sample, 13.7 against 26.4 us for 2433), so below ~200 samples NumPy's draw is the faster.
COMPILED_NOISE_MIN = 256


def bit_generator_addresses(rngs) -> np.ndarray | None:
    """Addresses of the generators' ``bitgen_t`` structs (NumPy's C interface of a bit generator:
    ``bit_generator.ctypes.bit_generator``), what the compiled draw takes instead of the generators.

    Parameters
    ----------
    rngs : sequence of numpy.random.Generator
        The generators (they must stay alive while the addresses are used).

    Returns
    -------
    numpy.ndarray or None
        int64, shape (len(rngs),); None when an entry is not a ``numpy.random.Generator`` itself (a
        subclass may override ``standard_normal``: it is drawn by its own method instead).
    """
    generator = np.random.Generator
    try:
        return np.fromiter((g.bit_generator.ctypes.bit_generator.value if type(g) is generator else None
                            for g in rngs), dtype=np.int64, count=len(rngs))
    except TypeError:  # a None: not a Generator
        return None


def standard_normal_rows(rngs, out: np.ndarray, compiled: bool | None = None) -> None:
    """Fill row i of ``out`` with ``rngs[i].standard_normal(out.shape[1])``, rows in order: the same
    numbers and the same generator states afterwards as NumPy's draws, all rows in one compiled call
    (``_trial_kernel.standard_normal_rows``: NumPy's ziggurat on each generator's own bit generator, at
    about twice NumPy's rate) where the kernels run and ``out`` has at least ``COMPILED_NOISE_MIN``
    samples, by NumPy itself otherwise.

    Parameters
    ----------
    rngs : sequence of numpy.random.Generator
        One generator per row of ``out`` (each advanced by ``out.shape[1]`` standard normals; one that
        appears in several rows is drawn from for each of them, in row order).
    out : numpy.ndarray
        C-contiguous float64 array of shape (rows, n), overwritten.
    compiled : bool or None, optional
        Whether the kernels run (``enabled()``); None reads it (a batch passes what it read once).

    Raises
    ------
    ValueError
        If ``rngs`` does not have one generator per row of ``out``.
    """
    rows, n = out.shape
    if len(rngs) != rows:
        raise ValueError(f"rngs: need one generator per row of out, got {len(rngs)} for {rows} rows")
    if rows * n >= COMPILED_NOISE_MIN and (enabled() if compiled is None else compiled):
        addresses = bit_generator_addresses(rngs)
        if addresses is not None and kernel_module().HAS_COMPILED_NORMAL:
            kernel_module().standard_normal_rows(addresses, out)
            return
    for g, row in zip(rngs, out, strict=True):
        g.standard_normal(n, out=row)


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


_POWERS: dict = {}
_COMPANIONS: dict = {}


def _denominator_coefficients(basis, theta_b: np.ndarray) -> np.ndarray:
    """Coefficients of B in ascending powers of xi for each row (the rule of ``Rational``: a term whose
    largest gain |theta_q| (2/tau)^q is below 1e-9 is dropped)."""
    key = (basis.denominator, basis.time_scale)
    if key not in _POWERS:
        q = np.array(basis.denominator, dtype=int)
        _POWERS[key] = (q, (2.0 / basis.time_scale) ** q.astype(float), int(q.max()) + 1)
    q, nyquist_gain, width = _POWERS[key]
    coeffs = np.zeros((theta_b.shape[0], width))
    coeffs[:, 0] = 1.0
    coeffs[:, q] = np.where(np.abs(theta_b) * nyquist_gain < 1e-9, 0.0, theta_b)
    return coeffs


def _eigvals(a: np.ndarray) -> np.ndarray:
    """Eigenvalues (complex) of a stack of real square matrices: numpy's LAPACK gufunc directly (the
    public ``numpy.linalg.eigvals`` costs more in checks than the 3 x 3 problems here); a matrix on which
    LAPACK does not converge gives NaNs, which the caller refuses as non-finite poles."""
    gufunc = getattr(getattr(np.linalg, "_umath_linalg", None), "eigvals", None)
    if gufunc is None:
        return np.linalg.eigvals(a).astype(complex)
    with np.errstate(all="ignore"):
        return gufunc(a, signature="d->D")


def _companions(desc: np.ndarray) -> np.ndarray:
    """numpy.roots' companion matrices (rows, d, d) of polynomials in descending powers (rows, d + 1),
    leading coefficients nonzero: ones on the subdiagonal, -desc[1:] / desc[0] in the first row."""
    rows, d = desc.shape[0], desc.shape[1] - 1
    template = _COMPANIONS.get(d)
    if template is None:
        template = _COMPANIONS[d] = np.eye(d, k=-1)
    comp = np.empty((rows, d, d))
    comp[:] = template
    np.divide(-desc[:, 1:], desc[:, :1], out=comp[:, 0, :])
    return comp


def _roots_xi(coeffs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Roots in xi of each row's B (padded with zeros), their count per row and the leading coefficients
    (contiguous arrays in both branches, so that the compiled set-up has one signature to compile).
    Rows of the same degree share one stacked eigenvalue call on numpy.roots' companion matrices."""
    rows, width = coeffs.shape
    if width > 1 and coeffs[:, -1].all():  # the common case: every row has the full degree
        return _eigvals(_companions(coeffs[:, ::-1])), np.full(rows, width - 1), np.ascontiguousarray(coeffs[:, -1])
    roots = np.zeros((rows, max(width - 1, 1)), dtype=complex)
    degree = width - 1 - np.argmax(coeffs[:, ::-1] != 0.0, axis=1)
    lead = coeffs[np.arange(rows), degree]
    for d in np.unique(degree):
        if d > 0:
            idx = np.flatnonzero(degree == d)
            roots[idx, :d] = _eigvals(_companions(coeffs[idx, d::-1]))
    return roots, degree, lead


def _row_sections(roots: list, n: int, g_re: float, tau: float, stable_inversion: bool, ext_cap: int) -> tuple:
    """B(theta)^-1 of one row from the roots of its B in xi, built straight from the paired roots: plain
    Python on a handful of roots for the single env (nothing to compile for the first trial, and cheaper
    than numpy calls), and the same source compiled by numba for a batch (``_trial_kernel.binv_sections``:
    ~10 us a row in Python), so that both give the same numbers. Keep it to what numba compiles.

    Poles p = 1/(1 - tau xi) (a root counts as real when |imag| <= REAL_TOL max(1, |p|)); gain of B^-1 =
    1/(lead prod((1 - tau xi)/tau)). Complex pairs give one section each (in the order of their roots),
    real poles are sorted and paired (an odd one last, as a first-order section).

    Parameters
    ----------
    roots : list of complex
        Roots of B in xi (closed under conjugation); the first ``n`` are used.
    n : int
        Roots in use.
    g_re : float
        Leading coefficient of B.
    tau : float
        Time scale of the basis (s): xi = (1 - 1/z) / tau.
    stable_inversion : bool
        Whether anti-stable poles go to the anticausal part (else every pole is causal).
    ext_cap : int
        Most samples the backward continuation before the window may take.

    Returns
    -------
    tuple
        ``(status, bad_pole, gain, n_pre, n_post, n_ext, tail, unstable, causal, anti)``: the status 0
        (fine), 1 (a pole at z = infinity), 2 (a pole on the unit circle) or 3 (a non-finite pole) and the
        offending pole (complex, else 0); the gain of B^-1 times the anticausal gain prod(-a); n_pre and
        n_post (samples for the anti-stable and stable tails to fall below ``INFO_EPS``); n_ext (the
        backward continuation to ``EXTENSION_EPS``, at most ``ext_cap``) and the relative size of what it
        leaves out; whether a pole is anti-stable; the sections [b0, b1, b2, a1, a2] of the causal part of
        the stable poles (each [1, 0, 0, a1, a2]) and of the anticausal part of the anti-stable poles in
        reversed time (a = 1/p, each a strictly causal rho/(1 - a rho) or rho^2/((1 - a rho)(1 - conj(a)
        rho))), as lists of 5-tuples, at least one identity section [1, 0, 0, 0, 0] each.
    """
    g_im = 0.0
    status = 0
    bad = 0j
    unstable = False
    poles = []
    n_real_c = n_real_a = n_cplx_c = n_cplx_a = 0
    for root in roots[:n]:  # the poles, their gain product and the bad ones
        w_re = 1.0 - tau * root.real
        w_im = -tau * root.imag
        w2 = w_re * w_re + w_im * w_im
        if math.sqrt(w2) < 1e-12:
            status = 1
            continue
        g_re, g_im = (g_re * w_re - g_im * w_im) / tau, (g_re * w_im + g_im * w_re) / tau
        p_re = w_re / w2
        p_im = -w_im / w2
        mag = math.sqrt(p_re * p_re + p_im * p_im)
        if not (math.isfinite(p_re) and math.isfinite(p_im)):
            status = 3
            bad = complex(p_re, p_im)
            continue
        poles.append((p_re, p_im))
        if abs(mag - 1.0) < UNIT_CIRCLE_TOL and status == 0:
            status = 2
            bad = complex(p_re, p_im)
        is_real = abs(p_im) <= REAL_TOL * (mag if mag > 1.0 else 1.0)
        if mag > 1.0:
            unstable = True
        if stable_inversion and mag > 1.0:
            n_real_a += is_real
            n_cplx_a += not is_real and p_im > 0
        else:
            n_real_c += is_real
            n_cplx_c += not is_real and p_im > 0
    gain = 1.0 / g_re if n > 0 else 1.0
    identity = (1.0, 0.0, 0.0, 0.0, 0.0)
    causal = [identity] * max(1, n_cplx_c + (n_real_c + 1) // 2)
    anti = [identity] * max(1, n_cplx_a + (n_real_a + 1) // 2)
    if status != 0:
        return status, bad, gain, 0, 0, 0, 0.0, unstable, causal, anti
    real_c = []
    real_a = []
    nc = na = 0
    rho_out = rho_in = rho_anti = 0.0  # largest 1/|p| anti-stable, |p| stable, 1/|p| anticausal
    for p_re, p_im in poles:
        mag2 = p_re * p_re + p_im * p_im
        mag = math.sqrt(mag2)
        is_real = abs(p_im) <= REAL_TOL * (mag if mag > 1.0 else 1.0)
        if mag > 1.0 and 1.0 / mag > rho_out:
            rho_out = 1.0 / mag
        elif mag <= 1.0 and mag > rho_in:
            rho_in = mag
        if stable_inversion and mag > 1.0:
            ar = p_re / mag2  # a = 1/p = conj(p)/|p|^2
            ai = -p_im / mag2
            rho_anti = max(rho_anti, 1.0 / mag)
            if is_real:
                real_a.append(ar)
                gain *= -ar
            elif ai < 0:  # p in the upper half plane
                anti[na] = (0.0, 0.0, 1.0, -2.0 * ar, ar * ar + ai * ai)
                gain *= ar * ar + ai * ai  # (-a)(-conj a) = |a|^2
                na += 1
        elif is_real:
            real_c.append(p_re)
        elif p_im > 0:
            causal[nc] = (1.0, 0.0, 0.0, -2.0 * p_re, mag2)
            nc += 1
    real_c.sort()
    real_a.sort()
    for j in range(0, len(real_c) - 1, 2):
        causal[nc] = (1.0, 0.0, 0.0, -(real_c[j] + real_c[j + 1]), real_c[j] * real_c[j + 1])
        nc += 1
    if len(real_c) % 2 == 1:
        causal[nc] = (1.0, 0.0, 0.0, -real_c[-1], 0.0)
    for j in range(0, len(real_a) - 1, 2):
        anti[na] = (0.0, 0.0, 1.0, -(real_a[j] + real_a[j + 1]), real_a[j] * real_a[j + 1])
        na += 1
    if len(real_a) % 2 == 1:
        anti[na] = (0.0, 1.0, 0.0, -real_a[-1], 0.0)
    # samples for a geometric tail with ratio rho to fall below eps (as inversion.decay_samples)
    n_pre = math.ceil(_LOG_INFO_EPS / math.log(rho_out)) if rho_out > 0 else 0
    n_post = math.ceil(_LOG_INFO_EPS / math.log(rho_in)) if rho_in > 0 else 0
    n_ext = min(math.ceil(_LOG_EXT_EPS / math.log(rho_anti)), ext_cap) if rho_anti > 0 else 0
    tail = math.exp(n_ext * math.log(rho_anti)) if rho_anti > 0 else 0.0
    return status, bad, gain, n_pre, n_post, n_ext, tail, unstable, causal, anti


_LOG_INFO_EPS, _LOG_EXT_EPS = math.log(INFO_EPS), math.log(EXTENSION_EPS)


def inverse_denominators(basis, thetas: np.ndarray, stable_inversion: bool, N: int) -> InverseDenominators:
    """B(theta)^-1 for each row of ``thetas`` (rows, n_params) of a rational basis. Raises
    :class:`UnitCircleRootError` for a pole on the unit circle and ValueError for a pole at infinity, as
    the reference path does.

    Parameters
    ----------
    basis : Rational
        A bound rational basis.
    thetas : numpy.ndarray
        Parameter vectors, shape (rows, n_params).
    stable_inversion : bool
        Whether anti-stable poles are applied backward in time (two-sided) or forward.
    N : int
        Trial length (samples), which caps the backward continuation.

    Returns
    -------
    InverseDenominators
        The sections, gains and per-row stable-inversion figures.

    Raises
    ------
    UnitCircleRootError
        If a row has a pole on the unit circle.
    ValueError
        If a row has a pole at z = infinity or a non-finite pole.
    """
    xi, count, lead = _roots_xi(_denominator_coefficients(basis, thetas[:, basis.n_a:]))
    rows, m = xi.shape
    sections = np.zeros((2, rows, max((m + 1) // 2, 1), 5))
    sections[..., 0] = 1.0
    info = np.zeros((9, rows))
    mc, ma = kernel_module().binv_sections(xi, count.astype(np.int64, copy=False), lead, float(basis.time_scale),
                                           bool(stable_inversion), max_extension(N), sections, info)
    status = info[6]
    if status.any():
        row = int(np.flatnonzero(status)[0])
        _raise_bad_pole(int(status[row]), complex(info[7, row], info[8, row]))
    whole = info.astype(np.int64)
    causal, anti = sections[0, :, :mc], sections[1, :, :ma]
    if not causal.flags.c_contiguous:
        causal = np.ascontiguousarray(causal)
    if not anti.flags.c_contiguous:
        anti = np.ascontiguousarray(anti)
    return InverseDenominators(causal, anti, info[0], whole[3], info[4], info[5] != 0.0, whole[1], whole[2])


_NONE_3D = np.zeros((1, 1, 1))


def _row_roots_xi(basis, theta_b: list) -> tuple[list, int, float]:
    """Roots in xi of one row's B (as :func:`_roots_xi` finds them: numpy.roots' companion matrix, the
    same LAPACK call, the same drop rule), with their count and B's leading coefficient, in plain Python."""
    key = (basis.denominator, basis.time_scale)
    if key not in _POWERS:
        _denominator_coefficients(basis, np.zeros((1, len(basis.denominator))))
    q, nyquist_gain, width = _POWERS[key]
    coeffs = [0.0] * width
    coeffs[0] = 1.0
    for power, gain, value in zip(q.tolist(), nyquist_gain.tolist(), theta_b, strict=True):
        coeffs[power] = 0.0 if abs(value) * gain < 1e-9 else value
    degree = width - 1
    while degree > 0 and coeffs[degree] == 0.0:
        degree -= 1
    lead = coeffs[degree]
    if degree == 0:
        return [], 0, lead
    comp = _COMPANIONS.get(degree)
    if comp is None:
        comp = _COMPANIONS[degree] = np.eye(degree, k=-1)
    comp = comp.copy()
    comp[0] = [-coeffs[degree - 1 - j] / lead for j in range(degree)]
    return _eigvals(comp).tolist(), degree, lead


def row_inverse_denominator(basis, theta: np.ndarray, stable_inversion: bool, N: int) -> tuple:
    """B(theta)^-1 of one parameter vector of a rational basis, as :func:`_row_sections` gives it (the
    same numbers as row 0 of :func:`inverse_denominators`, without its batch arrays). Raises as
    :func:`inverse_denominators` does.

    Parameters
    ----------
    basis : Rational
        A bound rational basis.
    theta : numpy.ndarray
        Parameters, shape (n_params,).
    stable_inversion : bool
        Whether anti-stable poles are applied backward in time (two-sided) or forward.
    N : int
        Trial length (samples), which caps the backward continuation.

    Returns
    -------
    tuple
        ``_row_sections``' tuple (status 0).

    Raises
    ------
    UnitCircleRootError
        If a pole lies on the unit circle.
    ValueError
        If a pole lies at z = infinity or is not finite.
    """
    roots, count, lead = _row_roots_xi(basis, theta[basis.n_a:].tolist())
    row = _row_sections(roots, count, lead, float(basis.time_scale), bool(stable_inversion), max_extension(N))
    if row[0] != 0:
        _raise_bad_pole(row[0], row[1])
    return row


def _raise_bad_pole(code: int, p: complex) -> None:
    """The error of a status of :func:`_row_sections` (1: pole at infinity, 3: not finite, 2: unit circle)."""
    if code == 1:
        raise ValueError("B(theta) has a root at xi = 1/tau (a pole at z = infinity): C_ff would be "
                         "improper; change theta_B")
    if code == 3:
        raise ValueError(f"poles must be finite, got {p}")
    raise UnitCircleRootError(
        f"pole at z = {p:.12g} (|z| = {abs(p):.12g}) lies on the unit circle; such a filter "
        f"has no bounded inverse (stable inversion needs | |z| - 1 | > {UNIT_CIRCLE_TOL:g}); "
        "regularise or change the parameters")


class RowTrial:
    """One trial (a single row) through the register kernel, with every argument that depends only on
    the task, the loop, the weight and the noise level packed once: per trial only theta, B(theta)^-1,
    the noise draw and the outputs change. For the single env, whose trials are otherwise dominated by
    Python set-up at N ~ 1e4; :func:`run_trials` is the general path (blocks of rows, any filter size),
    and both give the same numbers (the same kernel on the same inputs).

    Parameters
    ----------
    mode : int
        ``MODE_FREE``, ``MODE_LINEAR`` or ``MODE_RATIONAL``.
    r, Sr : numpy.ndarray
        Reference and feedback-only error (m) of one task, shape (N,).
    psi, sp_psi : numpy.ndarray or None
        The task's regressors Psi r (N, n) (numerator only in the rational mode) and SP Psi r (linear mode).
    S, SP : LoopSections
        Sensitivity and process sensitivity; at most 6 sections each (:meth:`fits`).
    weight : numpy.ndarray
        Cost weight, contiguous float64 of one or N entries.
    noise_std : float
        Standard deviation of the measurement noise (m).
    """

    def __init__(self, mode: int, r: np.ndarray, Sr: np.ndarray, psi: np.ndarray | None, sp_psi: np.ndarray | None,
                 S: LoopSections, SP: LoopSections, weight: np.ndarray, noise_std: float):
        k = kernel_module()
        self.mode = mode
        self.N = N = r.shape[-1]
        self.kernel, width = k.fast_kernel(mode, S.sections.shape[0], SP.sections.shape[0])
        self.counts = np.array([S.sections.shape[0], SP.sections.shape[0], 1, 1, S.delay, SP.delay],
                               dtype=np.int64)
        ident = np.zeros((1, 1, 5))
        ident[..., 0] = 1.0
        self.causal, self.anti = k.padded(ident, width), k.padded(ident, width)
        self.gain, self.n_ext = np.ones(1), np.zeros(1, dtype=np.int64)
        self.noise = np.empty((1, N if noise_std > 0 else 0))
        self.noise_std = float(noise_std)
        self.ext = np.empty(2 * k.FAST_LOOP_SECTIONS)
        self.cost, self.peak, self.finite = np.empty(1), np.empty(1), np.empty(1, dtype=np.bool_)
        self.task = (_NONE_3D if psi is None else _as_rows(psi, N, (psi.shape[-1],)),
                     _NONE_3D if sp_psi is None else _as_rows(sp_psi, N, (sp_psi.shape[-1],)),
                     _as_rows(r, N), _as_rows(Sr, N))
        self.loop = (S.padded(width), SP.padded(width), self.counts, weight)
        self.width = width
        self._zeros = [0.0] * width

    @staticmethod
    def fits(S: LoopSections, SP: LoopSections) -> bool:
        """True when the register kernels hold the loop (at most 6 sections of S and of SP).

        Parameters
        ----------
        S, SP : LoopSections
            Sensitivity and process sensitivity.

        Returns
        -------
        bool
        """
        return kernel_module().fits_fast(S.sections, SP.sections, np.empty((1, 2, 5)), np.empty((1, 2, 5)))

    def set_inverse_denominator(self, causal: list, anti: list, gain: float, n_ext: int) -> None:
        """Load B(theta)^-1 of this trial (sections of :func:`_row_sections`: at most 2 per part).

        Parameters
        ----------
        causal, anti : list of tuple
            Sections [b0, b1, b2, a1, a2] of the causal and of the anticausal part.
        gain : float
            Gain of B^-1 times the anticausal gain.
        n_ext : int
            Samples of the backward continuation before the window.
        """
        pad = self._zeros
        self.causal[0] = [c for section in causal for c in section] + pad[: self.width - 5 * len(causal)]
        self.anti[0] = [c for section in anti for c in section] + pad[: self.width - 5 * len(anti)]
        self.counts[2:4] = (len(causal), len(anti))
        self.gain[0], self.n_ext[0] = gain, n_ext
        if self.ext.shape[0] < n_ext:
            self.ext = np.empty(max(n_ext, 2 * self.width // 5))

    def run(self, theta: np.ndarray, E: np.ndarray, Y: np.ndarray, F: np.ndarray) -> tuple[float, float, bool]:
        """The trial with kernel parameters ``theta`` (1, n) (theta_A in the rational mode) and the noise
        already drawn into ``self.noise``; fills E, Y, F (1, N).

        Parameters
        ----------
        theta : numpy.ndarray
            Kernel parameters, C-contiguous float64 of shape (1, n).
        E, Y, F : numpy.ndarray
            Outputs: e (m), y (m) and f (N), C-contiguous float64 of shape (1, N).

        Returns
        -------
        tuple
            The cost (m^2 times the weight's unit), max|e| (m) and whether f is finite.
        """
        self.kernel(*self.task, theta, self.causal, self.anti, self.gain, self.n_ext, *self.loop, self.noise,
                    self.noise_std, _NO_DIST, E, Y, F, self.cost, self.peak, self.finite, self.ext)
        return float(self.cost[0]), float(self.peak[0]), bool(self.finite[0])


_NO_DIST = np.empty((1, 0))


def _as_rows(a: np.ndarray, N: int, tail: tuple[int, ...] = ()) -> np.ndarray:
    """``a`` with a leading row axis (a view when it is already contiguous float64)."""
    a = a.reshape((-1, N) + tail) if a.dtype == np.float64 else np.asarray(a, dtype=float).reshape((-1, N) + tail)
    return a if a.flags.c_contiguous else np.ascontiguousarray(a)


def run_trials(mode: int, thetas: np.ndarray, r: np.ndarray, Sr: np.ndarray, psi: np.ndarray | None,
               sp_psi: np.ndarray | None, binv: InverseDenominators | None, S, SP, weight,
               draw_rows, noise_std: float, E: np.ndarray, Y: np.ndarray, F: np.ndarray):
    """Run the trials of every row in blocks; fills E, Y, F (rows, N) and returns (cost, max|e|,
    all(isfinite(f))) per row. ``draw_rows(start, stop)`` returns the block's standard normals and
    disturbance forces (arrays with zero columns when absent), drawn row by row from each row's generator.

    Parameters
    ----------
    mode : int
        ``MODE_FREE``, ``MODE_LINEAR`` or ``MODE_RATIONAL``.
    thetas : numpy.ndarray
        Parameters per row, shape (rows, n) (theta_A only in the rational mode).
    r : numpy.ndarray
        Reference (m), shape (N,) or (rows, N).
    Sr : numpy.ndarray
        Feedback-only error S r (m), shaped as ``r``.
    psi : numpy.ndarray or None
        Regressors Psi r, shape r.shape + (n,); None in the free mode.
    sp_psi : numpy.ndarray or None
        Their loop responses SP Psi r (linear mode only), else None.
    binv : InverseDenominators or None
        B(theta)^-1 per row (rational mode), else None.
    S : LoopSections
        Sensitivity S.
    SP : LoopSections
        Process sensitivity SP (m/N).
    weight : float or numpy.ndarray
        Cost weight, a scalar or one per sample.
    draw_rows : callable
        ``draw_rows(start, stop)`` returning (noise, dist) for those rows: standard normals and forces (N)
        of shape (stop - start, N), or with zero columns when absent.
    noise_std : float
        Standard deviation of the measurement noise (m).
    E : numpy.ndarray
        Output, the error e (m), shape (rows, N).
    Y : numpy.ndarray
        Output, the measured position y (m), shape (rows, N).
    F : numpy.ndarray
        Output, the feedforward f (N), shape (rows, N).

    Returns
    -------
    tuple of numpy.ndarray
        Cost (m^2 times the weight's unit), max|e| (m) and whether f is finite, each of shape (rows,).
    """
    k = kernel_module()
    rows, N = E.shape
    r, Sr = _as_rows(r, N), _as_rows(Sr, N)
    n_cols = 1 if psi is None else psi.shape[-1]
    psi = _NONE_3D if psi is None else _as_rows(psi, N, (n_cols,))
    sp_psi = _NONE_3D if sp_psi is None else _as_rows(sp_psi, N, (n_cols,))
    if binv is None:
        ident = np.zeros((rows, 1, 5))
        ident[:, :, 0] = 1.0
        causal = anti = ident
        gain, n_ext = np.ones(rows), np.zeros(rows, dtype=np.int64)
    else:
        causal, anti, gain, n_ext = binv.causal, binv.anti, binv.gain, binv.n_ext
    if not (isinstance(weight, np.ndarray) and weight.ndim == 1 and weight.dtype == np.float64):
        weight = np.ascontiguousarray(np.atleast_1d(np.asarray(weight, dtype=float)))
    # scratch: the backward continuation, and the states of a steady state (2 per section)
    ext = np.empty(max(int(n_ext.max(initial=0)), 2 * k.FAST_LOOP_SECTIONS))
    cost, peak = np.empty(rows), np.empty(rows)
    finite = np.empty(rows, dtype=np.bool_)
    thetas = np.ascontiguousarray(thetas, dtype=float)
    block = max(1, min(rows, BLOCK_SAMPLES // max(N, 1)))
    fast = k.fits_fast(S.sections, SP.sections, causal, anti)
    if fast:  # the register kernel: coefficients padded to its loop size once for all blocks
        kernel, width = k.fast_kernel(mode, S.sections.shape[0], SP.sections.shape[0])
        counts = np.array([S.sections.shape[0], SP.sections.shape[0], causal.shape[1], anti.shape[1], S.delay,
                           SP.delay], dtype=np.int64)
        causal, anti = k.padded(causal, width), k.padded(anti, width)
        loop = (S.padded(width), SP.padded(width), counts)
    per_row_task = r.shape[0] > 1
    for start in range(0, rows, block):
        stop = min(start + block, rows)
        noise, dist = draw_rows(start, stop)
        sl = slice(start, stop)
        task_sl = sl if per_row_task else slice(0, 1)
        task = (psi[task_sl] if psi.shape[0] > 1 else psi, sp_psi[task_sl] if sp_psi.shape[0] > 1 else sp_psi,
                r[task_sl], Sr[task_sl], thetas[sl], causal[sl], anti[sl], gain[sl], n_ext[sl])
        outputs = (E[sl], Y[sl], F[sl], cost[sl], peak[sl], finite[sl], ext)
        if fast:
            kernel(*task, *loop, weight, noise, float(noise_std), dist, *outputs)
        else:
            k.run_block(mode, *task, S.sections, S.delay, SP.sections, SP.delay, weight, noise, float(noise_std),
                        dist, *outputs)
    return cost, peak, finite


@dataclass(frozen=True)
class LoopSections:
    """A causal filter as kernel input: sections [b0, b1, b2, a1, a2] and a delay (samples >= 0)."""

    sections: np.ndarray
    delay: int
    _padded: dict = field(default_factory=dict, compare=False, repr=False)

    def padded(self, width: int) -> np.ndarray:
        """The sections as one row of ``width`` coefficients (b0, b1, b2, a1, a2 per section, then zeros),
        as the register kernels take them; made once per width.

        Parameters
        ----------
        width : int
            Coefficients of the row (5 per section of the kernel's loop size).

        Returns
        -------
        numpy.ndarray
            Shape (width,).
        """
        if width not in self._padded:
            self._padded[width] = kernel_module().padded(self.sections, width)
        return self._padded[width]

    @classmethod
    def of(cls, filt) -> LoopSections:
        """From a :class:`ratff_gym.filters.ZpkFilter` (gain in its first section).

        Parameters
        ----------
        filt : ZpkFilter
            A causal filter (delay >= 0).

        Returns
        -------
        LoopSections
            Its normalised sections and delay.

        Raises
        ------
        ValueError
            If the filter's delay is negative.
        """
        if filt.delay < 0:
            raise ValueError(f"the loop filters must be causal (delay >= 0), got delay {filt.delay}")
        sos = np.asarray(filt.sos, dtype=float)
        if not np.allclose(sos[:, 3], 1.0):
            sos = sos / sos[:, 3:4]
        return cls(np.ascontiguousarray(sos[:, [0, 1, 2, 4, 5]]), int(filt.delay))
