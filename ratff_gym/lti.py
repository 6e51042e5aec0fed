"""Plain functions over python-control LTI objects: validation, discretisation, accurate roots.

Everything the simulator and the learners need from a plant or a controller is computed here from a
state-space realisation (never from high-order polynomial coefficients):

- poles: eigenvalues of A (for a ZOH-discretised continuous system: exp(Ts * continuous poles),
  which keeps rigid-body poles exactly at z = 1);
- zeros: finite generalised eigenvalues of the Rosenbrock system pencil, on a scaled realisation;
- frequency response: C (zI - A)^-1 B + D by a linear solve.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import control as ct
import numpy as np
import scipy.linalg as sla

from .filters import ZpkFilter, zpk_from_roots

#: Relative tolerance when comparing sample times.
DT_RTOL = 1e-9


def _require_siso(sys: ct.LTI, name: str) -> None:
    if not isinstance(sys, ct.LTI):
        raise ValueError(f"{name} must be a python-control LTI object (StateSpace or TransferFunction), "
                         f"got {type(sys).__name__}")
    if sys.ninputs != 1 or sys.noutputs != 1:
        raise ValueError(f"{name} must be SISO, got {sys.noutputs} outputs x {sys.ninputs} inputs")


def _tf_coefficients(sys: ct.TransferFunction) -> tuple[np.ndarray, np.ndarray]:
    """(num, den) of a SISO transfer function, descending powers, leading zeros removed."""
    num = np.atleast_1d(np.squeeze(np.asarray(sys.num[0][0])))
    den = np.atleast_1d(np.squeeze(np.asarray(sys.den[0][0])))
    return np.trim_zeros(num, "f"), np.trim_zeros(den, "f")


def _to_ss(sys: ct.LTI, name: str) -> ct.StateSpace:
    if isinstance(sys, ct.TransferFunction):
        num, den = _tf_coefficients(sys)
        if np.iscomplexobj(num) or np.iscomplexobj(den):
            raise ValueError(f"{name} has complex transfer-function coefficients; a physical system has "
                             "real ones")
        num, den = num.astype(float), den.astype(float)
        if not (np.all(np.isfinite(num)) and np.all(np.isfinite(den))):
            raise ValueError(f"{name} has non-finite transfer-function coefficients")
        num = np.trim_zeros(num, "f")
        den = np.trim_zeros(den, "f")
        if den.size == 0:
            raise ValueError(f"{name} has a zero denominator")
        if num.size > den.size:
            raise ValueError(f"{name} is improper (numerator degree {num.size - 1} > denominator degree "
                             f"{den.size - 1}); only proper systems can be simulated")
        if num.size == 0:
            raise ValueError(f"{name} is identically zero (its numerator is 0)")
        return tf_realization(num, den, sys.dt, name)
    if isinstance(sys, ct.StateSpace):
        return sys
    raise ValueError(f"{name}: unsupported LTI type {type(sys).__name__}")


def polynomial_roots(coeffs: np.ndarray) -> np.ndarray:
    """Roots of a polynomial (coefficients in descending powers), computed on a rescaled variable.

    Roots at 0 (trailing zero coefficients) are returned exactly. The other roots are those of the
    polynomial in x / sigma, sigma the geometric mean of their magnitudes (|c_n / c_0|^(1/n)), whose
    coefficients are of comparable size: a continuous motion plant's denominator has coefficients
    from 1 to (2 pi 1000 Hz)^6 and more, which an unscaled companion matrix handles poorly.

    Parameters
    ----------
    coeffs : numpy.ndarray
        Real coefficients in descending powers (leading zeros are ignored).

    Returns
    -------
    numpy.ndarray
        Complex roots (the roots at 0 last), one per degree.

    Raises
    ------
    ValueError
        For the zero polynomial, or coefficients too far apart in magnitude to scale (degree <= 2).
    """
    c = np.trim_zeros(np.asarray(coeffs, dtype=float), "f")
    if c.size == 0:
        raise ValueError("the zero polynomial has no roots")
    n_zero = c.size - np.trim_zeros(c, "b").size
    c = np.trim_zeros(c, "b")
    n = c.size - 1
    if n == 0:
        return np.zeros(n_zero, dtype=complex)
    sigma = float(np.exp((np.log(abs(c[-1])) - np.log(abs(c[0]))) / n))
    if n >= 3:  # the scaling is done in extended precision: rounding it would perturb clustered roots
        roots = _precise_roots(c, sigma)
    else:
        scaled = c / c[0] / sigma ** np.arange(n + 1, dtype=float)  # p(sigma x) / (c_0 sigma^n)
        if not np.all(np.isfinite(scaled)):
            raise ValueError("polynomial coefficients span too many orders of magnitude to find its roots")
        roots = np.roots(scaled).astype(complex) * sigma
    return np.concatenate([roots, np.zeros(n_zero, dtype=complex)])


def _precise_roots(coeffs: np.ndarray, sigma: float) -> np.ndarray:
    """Roots of a polynomial whose (float) coefficients are taken as exact, found in 40-digit
    arithmetic (mpmath) on the variable x / sigma, so that clustered and multiple roots - the double
    pole at z = 1 of a sampled rigid body, poles crowded near z = 1 at short Ts - come out as
    accurately as a double can hold them; a double-precision companion matrix puts them off by up to
    ~sqrt(eps). Falls back to ``np.roots`` if mpmath does not converge."""
    key = np.asarray(coeffs, dtype=float).tobytes()
    return np.array(_precise_roots_cached(key, float(sigma)), dtype=complex)


@functools.lru_cache(maxsize=256)
def _precise_roots_cached(key: bytes, sigma: float) -> tuple[complex, ...]:
    import mpmath

    coeffs = np.frombuffer(key, dtype=float)
    try:
        with mpmath.workdps(40):
            s = mpmath.mpf(sigma)
            c0 = mpmath.mpf(float(coeffs[0]))
            scaled = [mpmath.mpf(float(x)) / c0 / s**k for k, x in enumerate(coeffs)]
            roots = mpmath.polyroots(scaled, maxsteps=400, extraprec=80)
            return tuple(complex(r * s) for r in roots)
    except mpmath.libmp.NoConvergence:
        return tuple(complex(r) for r in np.roots(coeffs))


def tf_realization(num: np.ndarray, den: np.ndarray, dt, name: str = "system") -> ct.StateSpace:
    """A well-conditioned state-space realisation of num/den (descending coefficients, proper).

    python-control's own conversion gives the controllable canonical (companion) form, whose
    conditioning ruins the poles, zeros and ZOH sampling of motion plants and of controllers with
    poles clustered near z = 1. Here the roots of numerator and denominator are computed (on a
    rescaled variable, :func:`polynomial_roots`) and realised as first- and second-order sections in
    series (:func:`ss_from_roots`); the gain is the ratio of the leading coefficients.

    Parameters
    ----------
    num : numpy.ndarray
        Numerator coefficients, descending powers.
    den : numpy.ndarray
        Denominator coefficients, descending powers (degree >= that of ``num``).
    dt : float, bool or None
        Sample time (s) of the result, as python-control takes it (None or 0 for continuous time).
    name : str, optional
        Name used in error messages.

    Returns
    -------
    control.StateSpace
        Balanced realisation of num/den with sample time ``dt``.

    Raises
    ------
    ValueError
        If the roots of num or den cannot be computed in floating point.
    """
    num = np.trim_zeros(np.asarray(num, dtype=float), "f")
    den = np.trim_zeros(np.asarray(den, dtype=float), "f")
    zeros, poles = polynomial_roots(num), polynomial_roots(den)
    if not (np.all(np.isfinite(zeros)) and np.all(np.isfinite(poles))):
        raise ValueError(f"{name}: the roots of its transfer function could not be computed (coefficients "
                         "overflow); give it as a state-space system with scaled states")
    gain = float(num[0] / den[0])
    real = modal_realization(zeros, poles, gain, int(den.size - num.size))
    if real is None:  # clustered poles: modal residues would be ill-conditioned
        real = ss_from_roots(zeros, poles, gain)
    A, B, C = balance_realization(real.A, real.B, real.C)
    return ct.ss(A, B, C, real.D, dt)


def modal_realization(zeros: np.ndarray, poles: np.ndarray, gain: float, relative_degree: int,
                      cluster_rtol: float = 1e-6) -> Realization | None:
    """The parallel (modal) realisation of gain prod(x - z_i) / prod(x - p_i): one block per real pole
    or complex pole pair with its residue, and a chain of integrators (a Jordan block at 0) for a
    multiple pole at exactly x = 0 (the rigid body of a continuous plant). Its eigenvalues are as
    well-conditioned as the poles allow, unlike those of a series or companion form.

    Returns None when two poles other than those at 0 are closer than ``cluster_rtol`` (relative):
    their residues would be huge and cancel.

    Parameters
    ----------
    zeros : numpy.ndarray
        Complex zeros z_i (conjugate pairs complete).
    poles : numpy.ndarray
        Complex poles p_i (conjugate pairs complete).
    gain : float
        Leading gain.
    relative_degree : int
        len(poles) - len(zeros); D = gain when it is 0, else D = 0.
    cluster_rtol : float, optional
        Relative distance under which two poles count as clustered.

    Returns
    -------
    Realization or None
        The modal realisation, or None when it would be ill-conditioned (clustered poles, poles near 0
        other than exact ones, a pole and a zero both at 0).
    """
    zeros = np.asarray(zeros, dtype=complex)
    poles = np.asarray(poles, dtype=complex)
    at_zero_p = poles == 0
    at_zero_z = zeros == 0
    if at_zero_p.any() and at_zero_z.any():
        return None  # a pole and a zero at the origin cancel: leave it to the series form
    common = 0
    m = int(at_zero_p.sum())
    other = poles[~at_zero_p]
    if other.size > 1:
        gaps = np.abs(other[:, None] - other[None, :]) + np.where(np.eye(other.size) > 0, np.inf, 0.0)
        if np.any(gaps < cluster_rtol * np.maximum(np.abs(other)[:, None], 1e-300)):
            return None
    if np.any(np.abs(other) < 1e-12 * max(np.max(np.abs(poles)), 1.0)):
        return None
    blocks_a, blocks_b, blocks_c = [], [], []
    if m:
        # principal part at 0: sum_k c_k / x^k, c_k the Taylor coefficients of g = gain prod(x - z)/prod(x - p)
        # over the other poles, from log g = log g(0) + sum_k a_k x^k, a_k = (sum p^-k - sum z^-k)/k
        if np.any(zeros == 0):
            return None
        g0 = gain * np.prod(-zeros) / np.prod(-other) if other.size else gain * np.prod(-zeros)
        a = [(np.sum(other ** -float(k)) - np.sum(zeros ** -float(k))) / k for k in range(1, m)]
        series = [complex(g0)]  # exp of the series, by the recurrence n s_n = sum_k k a_k s_(n-k)
        for n in range(1, m):
            series.append(sum(k * a[k - 1] * series[n - k] for k in range(1, n + 1)) / n)
        coeff = np.real(np.array(series))  # x^0..x^(m-1) of g; c_k = coeff[m - k]
        J = np.diag(np.ones(m - 1), 1)  # x1' = x2, ..., xm' = u: x1 = u / x^m
        B = np.zeros((m, 1))
        B[-1, 0] = 1.0
        C = coeff[None, :]  # x_j = u / x^(m-j+1) carries c_(m-j+1) = coeff[j-1]
        blocks_a.append(J)
        blocks_b.append(B)
        blocks_c.append(C)
    taken = np.zeros(other.size, dtype=bool)
    for i, p in enumerate(other):
        if taken[i] or (p.imag < 0 and abs(p.imag) > 1e-12 * abs(p)):
            continue
        taken[i] = True
        rest = np.delete(poles, np.flatnonzero(~at_zero_p)[i])
        res = gain * np.prod(p - zeros) / np.prod(p - rest)
        if abs(p.imag) <= 1e-12 * abs(p):
            s = np.sqrt(abs(res.real)) or 1.0
            blocks_a.append(np.array([[p.real]]))
            blocks_b.append(np.array([[s]]))
            blocks_c.append(np.array([[res.real / s]]))
        else:
            j = int(np.argmin(np.abs(other - np.conj(p)) + np.where(taken, np.inf, 0.0)))
            taken[j] = True
            s = np.sqrt(abs(res)) or 1.0
            blocks_a.append(np.array([[p.real, -p.imag], [p.imag, p.real]]))
            blocks_b.append(np.array([[s], [0.0]]))
            blocks_c.append(np.array([[2 * res.real / s, -2 * res.imag / s]]))
    n = sum(b.shape[0] for b in blocks_a)
    if n != poles.size - common:
        return None
    D = np.array([[gain if relative_degree == 0 else 0.0]])
    if not blocks_a:
        return Realization(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), D)
    A = sla.block_diag(*blocks_a)
    return Realization(A, np.vstack(blocks_b), np.hstack(blocks_c), D)


def balance_realization(A: np.ndarray, B: np.ndarray, C: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(T^-1 A T, T^-1 B, C T) with T diagonal: the same system, with rows and columns of comparable size
    (better eigenvalues, zeros and matrix exponentials).

    T balances the whole system matrix [[A, B], [C, 0]] (``scipy.linalg.matrix_balance``, no
    permutation, powers of 2), not A alone: a block-triangular A (a rigid body in series with a mode)
    gives A's balancing nothing to do while B and C span thirty decades, and then the pencil of
    :func:`transmission_zeros` loses finite zeros. B and C enter it normalised, and are scaled to equal
    norms by one more scalar factor afterwards.

    Parameters
    ----------
    A : numpy.ndarray
        State matrix, shape (n, n).
    B : numpy.ndarray
        Input matrix, n rows.
    C : numpy.ndarray
        Output matrix, n columns.

    Returns
    -------
    tuple of numpy.ndarray
        The balanced (A, B, C); input and output units are unchanged.
    """
    A = np.asarray(A, dtype=float)
    if A.size == 0:
        return A, np.asarray(B, dtype=float), np.asarray(C, dtype=float)
    n = A.shape[0]
    B = np.asarray(B, dtype=float).reshape(n, -1)
    C = np.asarray(C, dtype=float).reshape(-1, n)
    system = np.zeros((n + B.shape[1], n + C.shape[0]))
    system[:n, :n] = A
    system[:n, n:] = B / _magnitude(B)  # the loop gain's size (1e300 P) is no state-scaling matter
    system[n:, :n] = C / _magnitude(C)
    _, (scale, _) = sla.matrix_balance(system, permute=False, separate=True)
    scale = scale[:n] / scale[n]  # input and output keep their units: a pure state scaling
    Ab = A / scale[:, None] * scale[None, :]
    Bb = B / scale[:, None]
    Cb = C * scale[None, :]
    nb, nc = np.max(np.abs(Bb)), np.max(np.abs(Cb))
    if nb > 0 and nc > 0 and np.isfinite(nb) and np.isfinite(nc):
        # one scalar factor: a plant scaled by 1e300 gets 1e150 in B and C, not 1e300 in C
        k = np.exp(0.5 * (np.log(nc) - np.log(nb)))
        Bb, Cb = Bb * k, Cb / k
    return Ab, Bb, Cb


def _magnitude(M: np.ndarray) -> float:
    """max |M|, or 1 where that is 0 or not finite."""
    m = float(np.max(np.abs(M), initial=0.0))
    return m if m > 0 and np.isfinite(m) else 1.0


def _check_finite(sys: ct.StateSpace, name: str) -> None:
    for label, m in zip("ABCD", (sys.A, sys.B, sys.C, sys.D), strict=True):
        if not np.all(np.isfinite(m)):
            raise ValueError(f"{name} has non-finite entries in its {label} matrix")


def is_discrete(sys: ct.LTI) -> bool:
    """True for a discrete-time system (dt > 0 or dt = True).

    Parameters
    ----------
    sys : control.LTI
        A python-control system.

    Returns
    -------
    bool
        Whether ``sys`` is a discrete-time system.
    """
    return sys.dt is not None and sys.dt is not False and sys.dt != 0


def sample_time_of(sys: ct.LTI) -> float | None:
    """The sample time (s) of a discrete system with a numeric dt, else None.

    Parameters
    ----------
    sys : control.LTI
        A python-control system.

    Returns
    -------
    float or None
        Its sample time (s), or None for a continuous system or dt = True.
    """
    if is_discrete(sys) and sys.dt is not True:
        return float(sys.dt)
    return None


def discretize(sys: ct.LTI, Ts: float, name: str) -> tuple[ct.StateSpace, np.ndarray]:
    """A discrete SISO state-space system at sample time ``Ts`` (s) and its poles.

    A continuous system is ZOH-discretised; its discrete poles are returned as exp(Ts * s_i) from the
    continuous poles (accurate for rigid-body double poles). A discrete system must have the same Ts
    (or an unspecified dt=True). Raises ValueError naming ``name`` when the system is not SISO, is
    improper, has non-finite entries, or its sample time does not match.

    Parameters
    ----------
    sys : control.LTI
        SISO continuous or discrete system (StateSpace or TransferFunction).
    Ts : float
        Sample time (s), positive and finite.
    name : str
        Name used in error messages (e.g. "plant").

    Returns
    -------
    control.StateSpace
        The balanced discrete system at ``Ts``.
    numpy.ndarray
        Its complex poles in z.

    Raises
    ------
    ValueError
        For a bad ``Ts``, a non-SISO, improper or non-finite system, a sample-time mismatch, or ZOH
        sampling that overflows.
    """
    _require_siso(sys, name)
    if isinstance(Ts, bool) or not isinstance(Ts, int | float | np.integer | np.floating) \
            or not (np.isfinite(Ts) and Ts > 0):
        raise ValueError(f"Ts must be a positive finite sample time in seconds, got {Ts!r}")
    ss = _to_ss(sys, name)
    _check_finite(ss, name)
    # poles: of a transfer function its denominator roots (found precisely), else the eigenvalues
    roots = polynomial_roots(_tf_coefficients(sys)[1]) if isinstance(sys, ct.TransferFunction) else None
    poles_c = None
    if roots is not None and roots.size == ss.nstates:
        poles_c = roots
    elif not is_discrete(ss) and ss.nstates:
        poles_c = continuous_poles(ss)
    A, B, C = balance_realization(ss.A, ss.B, ss.C)
    ss = ct.ss(A, B, C, ss.D, ss.dt)
    _check_finite(ss, name)
    if is_discrete(ss):
        dt = sample_time_of(ss)
        if dt is not None and abs(dt - Ts) > DT_RTOL * Ts:
            raise ValueError(f"{name} has sample time {dt} s but the environment runs at Ts = {Ts} s "
                             "(sample-time mismatch); pass a continuous system or one sampled at Ts")
        ssd = ct.ss(ss.A, ss.B, ss.C, ss.D, Ts)
        if poles_c is not None:
            poles = poles_c
        else:
            poles = np.linalg.eigvals(ssd.A) if ssd.nstates else np.zeros(0)
    else:
        fastest = float(np.max(np.abs(poles_c))) if ss.nstates else 0.0
        if Ts * fastest > 700.0:  # exp(Ts * pole) overflows: the sampled system is not representable
            raise ValueError(f"{name}: ZOH sampling at Ts = {Ts:g} s overflows: its fastest pole ({fastest:.3g} "
                             f"rad/s) decays or grows by exp({Ts * fastest:.3g}) per sample; choose Ts well "
                             "below the system's time scales")
        nb = float(np.max(np.abs(ss.B), initial=0.0)) or 1.0  # the exponential of [[A, B], [0, 0]] Ts needs B ~ A
        with np.errstate(all="ignore"):
            ssd = ct.sample_system(ct.ss(ss.A, ss.B / nb, ss.C, ss.D), Ts, method="zoh")
            ssd = ct.ss(ssd.A, ssd.B * nb, ssd.C, ssd.D, Ts)
        poles = np.exp(Ts * poles_c) if ss.nstates else np.zeros(0)
        if not all(np.all(np.isfinite(m)) for m in (ssd.A, ssd.B, ssd.C, ssd.D)):
            raise ValueError(f"{name}: ZOH sampling at Ts = {Ts:g} s overflowed; choose Ts well below the "
                             "system's time scales or scale its states")
        A, B, C = balance_realization(ssd.A, ssd.B, ssd.C)  # sampling mixes the scales again
        ssd = ct.ss(A, B, C, ssd.D, Ts)
    return ssd, poles.astype(complex)


def continuous_poles(sys: ct.StateSpace) -> np.ndarray:
    """Eigenvalues of a continuous A, with rigid-body poles put exactly at s = 0.

    A double (defective) eigenvalue 0, as in any free mass, comes out of LAPACK as +-sqrt(eps ||A||)
    (about 1e-5 rad/s for the wafer stage), which would put one discrete pole outside the unit circle.
    Eigenvalues within 4 sqrt(eps ||A||) of 0 are therefore set to 0; a physical pole that slow
    (periods of days) is indistinguishable from an integrator in any trial.

    Parameters
    ----------
    sys : control.StateSpace
        Continuous-time system.

    Returns
    -------
    numpy.ndarray
        Complex eigenvalues of A (rad/s), the near-zero ones set to 0.
    """
    A = np.asarray(sys.A, dtype=float)
    lam = np.linalg.eigvals(A).astype(complex)
    tol = 4.0 * np.sqrt(np.finfo(float).eps * max(np.linalg.norm(A, 1), 1.0))
    lam[np.abs(lam) < tol] = 0.0
    return lam


def evalfr(sys: ct.StateSpace, z: complex) -> complex:
    """Frequency response C (zI - A)^-1 B + D at one complex point, by a linear solve.

    Parameters
    ----------
    sys : control.StateSpace
        SISO system.
    z : complex
        Point of evaluation (z for discrete, s for continuous systems).

    Returns
    -------
    complex
        The response at ``z`` (output units per input unit).
    """
    D = complex(np.asarray(sys.D).item())
    if sys.nstates == 0:
        return D
    x = np.linalg.solve(z * np.eye(sys.nstates) - sys.A, np.asarray(sys.B, dtype=complex))
    return complex((sys.C @ x).item()) + D


def _balanced(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``scipy.linalg.matrix_balance(A, permute=False)``: LAPACK's gebal (scaling only, by powers of
    2) and the diagonal similarity T, called directly: the wrapper's checks cost more than the balancing
    of the small realisations built for every new theta. Falls back to scipy where gebal reports more
    than a scaling."""
    if not np.all(np.isfinite(A)):
        raise ValueError("array must not contain infs or NaNs")
    gebal = sla.get_lapack_funcs("gebal", (A,))
    balanced, lo, hi, scale, info = gebal(A, scale=True, permute=False, overwrite_a=False)
    if info < 0 or lo != 0 or hi != A.shape[0] - 1:
        return sla.matrix_balance(A, permute=False)
    return balanced, np.diag(scale.astype(float))


def transmission_zeros(sys) -> np.ndarray:
    """Finite zeros of a SISO state-space system (generalised eigenvalues of the system pencil).

    The realisation is balanced and its input and output are normalised first; zeros are invariant
    under both, and the pencil becomes far better conditioned for stiff motion systems.

    Parameters
    ----------
    sys : control.StateSpace
        SISO system (anything with A, B, C, D matrices).

    Returns
    -------
    numpy.ndarray
        Complex finite zeros; empty for a system without states.
    """
    n = np.asarray(sys.A).shape[0]
    if n == 0:
        return np.zeros(0, dtype=complex)
    A, T = _balanced(np.asarray(sys.A, dtype=float))
    B = np.linalg.solve(T, np.asarray(sys.B, dtype=float))
    C = np.asarray(sys.C, dtype=float) @ T
    D = np.asarray(sys.D, dtype=float)
    bs = np.linalg.norm(B) or 1.0
    cs = np.linalg.norm(C) or 1.0
    B, C, D = B / bs, C / cs, D / (bs * cs)
    M = np.block([[A, B], [C, D]])
    N = np.zeros_like(M)
    N[:n, :n] = np.eye(n)
    if not np.all(np.isfinite(M)):
        raise ValueError("array must not contain infs or NaNs")  # scipy's check, made once here
    ab = sla.eig(M, N, left=False, right=False, homogeneous_eigvals=True, check_finite=False)
    alpha, beta = ab[0], ab[1]
    finite = np.abs(beta) > 1e-9 * np.maximum(np.abs(alpha), 1.0)
    return (alpha[finite] / beta[finite]).astype(complex)


def discrete_zeros(sys: ct.LTI, sampled: ct.StateSpace) -> np.ndarray:
    """Zeros of a system after :func:`discretize`: of a discrete transfer function its numerator roots
    (found precisely from the coefficients given), else the transmission zeros of the sampled
    realisation ``sampled``.

    Parameters
    ----------
    sys : control.LTI
        The system as given (before discretisation).
    sampled : control.StateSpace
        Its discretised realisation, as :func:`discretize` returns it.

    Returns
    -------
    numpy.ndarray
        Complex zeros in z.
    """
    if isinstance(sys, ct.TransferFunction) and is_discrete(sys):
        roots = polynomial_roots(_tf_coefficients(sys)[0].astype(float))
        if roots.size <= sampled.nstates:
            return roots
    return transmission_zeros(sampled)


def check_zpk(filt: ZpkFilter, response, Ts: float, name: str, rtol: float = 1e-7) -> None:
    """Raise if a zpk filter departs from a reference frequency response at test frequencies.

    Parameters
    ----------
    filt : ZpkFilter
        Filter to check.
    response : callable
        Reference response, complex z -> complex.
    Ts : float
        Sample time (s), used to report the failing frequency in Hz.
    name : str
        Name used in the error message.
    rtol : float, optional
        Relative tolerance on the response.

    Raises
    ------
    ValueError
        If the filter's response departs by more than ``rtol`` at one of three test frequencies.
    """
    for frac in (0.013, 0.07, 0.21):
        z = np.exp(1j * np.pi * frac)
        ref = response(z)
        got = complex(filt.freqresp(z))
        if abs(got - ref) > rtol * abs(ref) + 1e-300:
            raise ValueError(f"{name}: pole/zero form departs from the state-space response at "
                             f"{frac / (2 * Ts):.1f} Hz ({got:.6g} vs {ref:.6g}); roots are inaccurate")


def zpk_of(sys: ct.StateSpace, poles: np.ndarray | None = None, name: str = "system") -> ZpkFilter:
    """The accurate pole/zero/gain filter of a discrete SISO state-space system, checked against it.

    Parameters
    ----------
    sys : control.StateSpace
        Discrete SISO system.
    poles : numpy.ndarray or None, optional
        Its poles in z when known accurately (e.g. from :func:`discretize`); else the eigenvalues of A.
    name : str, optional
        Name used in error messages.

    Returns
    -------
    ZpkFilter
        The filter, with its gain fitted to the state-space response.

    Raises
    ------
    ValueError
        If the filter does not match the state-space response (see :func:`check_zpk`).
    """
    Ts = sample_time_of(sys) or 1.0
    p = np.linalg.eigvals(sys.A).astype(complex) if poles is None else np.asarray(poles, dtype=complex)
    z = transmission_zeros(sys)
    z0 = np.exp(0.37j)
    filt = zpk_from_roots(z, p, z0, evalfr(sys, z0))
    check_zpk(filt, lambda zz: evalfr(sys, zz), Ts, name)
    return filt


def standard_form(filt: ZpkFilter) -> tuple[np.ndarray, np.ndarray, float]:
    """(zeros, poles, gain) of H(z) = gain prod(z - z_i) / prod(z - p_i): the filter's roots with its
    delay and relative degree made explicit as roots at the origin.

    Parameters
    ----------
    filt : ZpkFilter
        Filter with zeros, poles, gain and delay.

    Returns
    -------
    tuple
        Complex zeros, complex poles (numpy.ndarray) and the float gain.
    """
    m = filt.delay + filt.zeros.size - filt.poles.size
    zeros = np.concatenate([filt.zeros, np.zeros(max(-m, 0))])
    poles = np.concatenate([filt.poles, np.zeros(max(m, 0))])
    return zeros.astype(complex), poles.astype(complex), float(filt.gain)


def _split_roots(roots: np.ndarray) -> tuple[list[float], list[complex]]:
    """(real roots, roots above the real axis) of conjugate-closed roots, as Python numbers in order."""
    roots = np.asarray(roots, dtype=complex).ravel()
    tol = 1e-12 * np.maximum(1.0, np.abs(roots))
    return roots.real[np.abs(roots.imag) <= tol].tolist(), roots[roots.imag > tol].tolist()


@dataclass(frozen=True)
class Realization:
    """A plain discrete state-space realisation (A, B, C, D) as numpy arrays (SISO)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray

    @property
    def nstates(self) -> int:
        return self.A.shape[0]

    def series(self, other: Realization) -> Realization:
        """other after self.

        Parameters
        ----------
        other : Realization
            The system that follows this one.

        Returns
        -------
        Realization
            The series connection (this system's output drives ``other``).
        """
        n1, n2 = self.nstates, other.nstates
        A = np.zeros((n1 + n2, n1 + n2))  # [[A1, 0], [B2 C1, A2]], assembled in place (np.block costs more)
        A[:n1, :n1] = self.A
        A[n1:, :n1] = other.B @ self.C
        A[n1:, n1:] = other.A
        B = np.empty((n1 + n2, 1))
        B[:n1] = self.B
        B[n1:] = other.B @ self.D
        C = np.empty((1, n1 + n2))
        C[:, :n1] = other.D @ self.C
        C[:, n1:] = other.C
        return Realization(A, B, C, other.D @ self.D)

    def parallel(self, other: Realization) -> Realization:
        """self + other.

        Parameters
        ----------
        other : Realization
            The system added to this one.

        Returns
        -------
        Realization
            The parallel connection (common input, summed outputs).
        """
        n1, n2 = self.nstates, other.nstates
        A = np.zeros((n1 + n2, n1 + n2))  # block diagonal
        A[:n1, :n1] = self.A
        A[n1:, n1:] = other.A
        return Realization(A, np.vstack([self.B, other.B]), np.hstack([self.C, other.C]), self.D + other.D)


def _block(num: np.ndarray, den: np.ndarray) -> Realization:
    """Controllable canonical form of num/den (monic den of degree 1 or 2, deg num <= deg den)."""
    n = den.size - 1
    num = np.concatenate([np.zeros(n + 1 - num.size), num])
    b0 = num[0]
    A = np.vstack([-den[1:][None, :], np.eye(n - 1, n)]) if n > 1 else np.array([[-den[1]]])
    B = np.eye(n, 1)
    C = (num[1:] - b0 * den[1:])[None, :]
    return Realization(A, B, C, np.array([[b0]]))


def ss_from_roots(zeros: np.ndarray, poles: np.ndarray, gain: float) -> Realization:
    """A minimal, well-conditioned realisation of gain prod(z - z_i)/prod(z - p_i) (len(zeros) <=
    len(poles)): first- and second-order blocks in series, one per real pole or complex pole pair, so
    the realisation has exactly these poles (no padding).

    Parameters
    ----------
    zeros : numpy.ndarray
        Complex zeros (conjugate pairs complete).
    poles : numpy.ndarray
        Complex poles (conjugate pairs complete), at least as many as zeros.
    gain : float
        Leading gain.

    Returns
    -------
    Realization
        The series realisation.

    Raises
    ------
    ValueError
        If there are more zeros than poles (improper).
    """
    rz, cz = _split_roots(np.asarray(zeros, complex))
    rp, cp = _split_roots(np.asarray(poles, complex))
    if len(rz) + 2 * len(cz) > len(rp) + 2 * len(cp):
        raise ValueError("improper: more zeros than poles")
    blocks: list[tuple[list[complex], list[complex]]] = []
    while cz:
        zz = cz.pop()
        pp = [cp.pop(), None] if cp else [rp.pop(), rp.pop()]
        blocks.append(([zz, np.conj(zz)], [pp[0], np.conj(pp[0])] if pp[1] is None else pp))
    while cp:
        pz = cp.pop()
        blocks.append(([rz.pop() for _ in range(min(2, len(rz)))], [pz, np.conj(pz)]))
    while rp:
        blocks.append(([rz.pop()] if rz else [], [rp.pop()]))
    sys = Realization(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.array([[float(gain)]]))
    for bz, bp in blocks:
        sys = sys.series(_block(_monic(bz), _monic(bp)))
    return sys


def _monic(roots: list) -> np.ndarray:
    """``np.real(np.poly(roots))`` for no root, one root, two real roots or a conjugate pair (the blocks of
    :func:`ss_from_roots`), with the same numbers: the products of ``numpy.convolve`` written out (as in
    ``filters._section``), without np.poly's conversions and conjugate test for each block."""
    if len(roots) == 0:
        return np.array([1.0])
    if len(roots) == 1:
        return np.array([1.0, (-roots[0]).real])
    if len(roots) != 2:
        return np.real(np.poly(roots))
    a, b = -roots[0], -roots[1]
    return np.array([1.0, (b + a).real, (a * b).real])


#: Realisations kept by ``_realization_of`` (the feedback controller's is asked for with every theta).
_REALIZATIONS: dict = {}
_REALIZATIONS_KEPT = 16


def _realization_of(zeros: np.ndarray, poles: np.ndarray, gain: float) -> Realization:
    """``ss_from_roots(zeros, poles, gain)``, kept for the last few root sets (same arrays, same result)."""
    key = (zeros.tobytes(), poles.tobytes(), float(gain))
    found = _REALIZATIONS.get(key)
    if found is None:
        if len(_REALIZATIONS) >= _REALIZATIONS_KEPT:
            _REALIZATIONS.pop(next(iter(_REALIZATIONS)))
        found = _REALIZATIONS[key] = ss_from_roots(zeros, poles, gain)
    return found


def _kept_response(filt: ZpkFilter, z: complex) -> complex:
    """``complex(filt.freqresp(z))`` at one point, kept with the filter for the few points
    :func:`add_filters` evaluates (the feedback controller is added to a new C_ff(theta) for every theta
    of an IV update, always at the same points)."""
    plan = getattr(filt, "_plan", None)
    if not isinstance(plan, dict):
        return complex(filt.freqresp(z))
    kept = plan.setdefault("responses", {})
    key = complex(z)
    value = kept.get(key)
    if value is None:
        if len(kept) >= 8:
            kept.clear()
        value = kept[key] = complex(filt.freqresp(z))
    return value


def add_filters(f1: ZpkFilter, f2: ZpkFilter, Ts: float = 1.0) -> ZpkFilter:
    """The parallel connection f1 + f2 as an accurate zpk filter (causal filters): poles are those of
    both in standard form, zeros the transmission zeros of the summed minimal realisation; checked
    against f1 + f2 at test frequencies.

    Parameters
    ----------
    f1 : ZpkFilter
        First causal filter.
    f2 : ZpkFilter
        Second causal filter.
    Ts : float, optional
        Sample time (s), used only in the error message of the check.

    Returns
    -------
    ZpkFilter
        f1 + f2 (one of them unchanged when the other has zero gain).

    Raises
    ------
    ValueError
        If the sum's roots do not reproduce f1 + f2 (see :func:`check_zpk`).
    """
    if f1.gain == 0.0:
        return f2
    if f2.gain == 0.0:
        return f1
    z1, p1, k1 = standard_form(f1)
    z2, p2, k2 = standard_form(f2)
    total = _realization_of(z1, p1, k1).parallel(_realization_of(z2, p2, k2))
    poles = np.concatenate([p1, p2])
    zeros = transmission_zeros(total)

    def response(z):
        return _kept_response(f1, z) + _kept_response(f2, z)

    z0 = np.exp(0.37j)
    out = zpk_from_roots(zeros, poles, z0, response(z0))
    check_zpk(out, response, Ts, "sum of filters", rtol=1e-6)
    return out
