"""Plain functions over python-control LTI objects: validation, discretisation, accurate roots.

Everything the simulator and the learners need from a plant or a controller is computed here from a
state-space realisation (never from high-order polynomial coefficients):

- poles: eigenvalues of A (for a ZOH-discretised continuous system: exp(Ts * continuous poles),
  which keeps rigid-body poles exactly at z = 1);
- zeros: finite generalised eigenvalues of the Rosenbrock system pencil, on a scaled realisation;
- frequency response: C (zI - A)^-1 B + D by a linear solve.
"""

from __future__ import annotations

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


def _to_ss(sys: ct.LTI, name: str) -> ct.StateSpace:
    if isinstance(sys, ct.TransferFunction):
        num = np.atleast_1d(np.squeeze(np.asarray(sys.num[0][0], dtype=float)))
        den = np.atleast_1d(np.squeeze(np.asarray(sys.den[0][0], dtype=float)))
        if not (np.all(np.isfinite(num)) and np.all(np.isfinite(den))):
            raise ValueError(f"{name} has non-finite transfer-function coefficients")
        num = np.trim_zeros(num, "f")
        den = np.trim_zeros(den, "f")
        if den.size == 0:
            raise ValueError(f"{name} has a zero denominator")
        if num.size > den.size:
            raise ValueError(f"{name} is improper (numerator degree {num.size - 1} > denominator degree "
                             f"{den.size - 1}); only proper systems can be simulated")
        return ct.ss(sys)
    if isinstance(sys, ct.StateSpace):
        return sys
    raise ValueError(f"{name}: unsupported LTI type {type(sys).__name__}")


def _check_finite(sys: ct.StateSpace, name: str) -> None:
    for label, m in zip("ABCD", (sys.A, sys.B, sys.C, sys.D), strict=True):
        if not np.all(np.isfinite(m)):
            raise ValueError(f"{name} has non-finite entries in its {label} matrix")


def is_discrete(sys: ct.LTI) -> bool:
    """True for a discrete-time system (dt > 0 or dt = True)."""
    return sys.dt is not None and sys.dt is not False and sys.dt != 0


def sample_time_of(sys: ct.LTI) -> float | None:
    """The sample time (s) of a discrete system with a numeric dt, else None."""
    if is_discrete(sys) and sys.dt is not True:
        return float(sys.dt)
    return None


def discretize(sys: ct.LTI, Ts: float, name: str) -> tuple[ct.StateSpace, np.ndarray]:
    """A discrete SISO state-space system at sample time ``Ts`` (s) and its poles.

    A continuous system is ZOH-discretised; its discrete poles are returned as exp(Ts * s_i) from the
    continuous poles (accurate for rigid-body double poles). A discrete system must have the same Ts
    (or an unspecified dt=True). Raises ValueError naming ``name`` when the system is not SISO, is
    improper, has non-finite entries, or its sample time does not match.
    """
    _require_siso(sys, name)
    if not (np.isfinite(Ts) and Ts > 0):
        raise ValueError(f"Ts must be a positive finite sample time in seconds, got {Ts}")
    ss = _to_ss(sys, name)
    _check_finite(ss, name)
    if is_discrete(ss):
        dt = sample_time_of(ss)
        if dt is not None and abs(dt - Ts) > DT_RTOL * Ts:
            raise ValueError(f"{name} has sample time {dt} s but the environment runs at Ts = {Ts} s "
                             "(sample-time mismatch); pass a continuous system or one sampled at Ts")
        ssd = ct.ss(ss.A, ss.B, ss.C, ss.D, Ts)
        poles = np.linalg.eigvals(ssd.A) if ssd.nstates else np.zeros(0)
    else:
        ssd = ct.sample_system(ss, Ts, method="zoh")
        poles = np.exp(Ts * continuous_poles(ss)) if ss.nstates else np.zeros(0)
    return ssd, poles.astype(complex)


def continuous_poles(sys: ct.StateSpace) -> np.ndarray:
    """Eigenvalues of a continuous A, with rigid-body poles put exactly at s = 0.

    A double (defective) eigenvalue 0, as in any free mass, comes out of LAPACK as +-sqrt(eps ||A||)
    (about 1e-5 rad/s for the wafer stage), which would put one discrete pole outside the unit circle.
    Eigenvalues within 4 sqrt(eps ||A||) of 0 are therefore set to 0; a physical pole that slow
    (periods of days) is indistinguishable from an integrator in any trial.
    """
    A = np.asarray(sys.A, dtype=float)
    lam = np.linalg.eigvals(A).astype(complex)
    tol = 4.0 * np.sqrt(np.finfo(float).eps * max(np.linalg.norm(A, 1), 1.0))
    lam[np.abs(lam) < tol] = 0.0
    return lam


def evalfr(sys: ct.StateSpace, z: complex) -> complex:
    """Frequency response C (zI - A)^-1 B + D at one complex point, by a linear solve."""
    D = complex(np.asarray(sys.D).item())
    if sys.nstates == 0:
        return D
    x = np.linalg.solve(z * np.eye(sys.nstates) - sys.A, np.asarray(sys.B, dtype=complex))
    return complex((sys.C @ x).item()) + D


def transmission_zeros(sys) -> np.ndarray:
    """Finite zeros of a SISO state-space system (generalised eigenvalues of the system pencil).

    The realisation is balanced and its input and output are normalised first; zeros are invariant
    under both, and the pencil becomes far better conditioned for stiff motion systems.
    """
    n = np.asarray(sys.A).shape[0]
    if n == 0:
        return np.zeros(0, dtype=complex)
    A, T = sla.matrix_balance(np.asarray(sys.A, dtype=float), permute=False)
    B = np.linalg.solve(T, np.asarray(sys.B, dtype=float))
    C = np.asarray(sys.C, dtype=float) @ T
    D = np.asarray(sys.D, dtype=float)
    bs = np.linalg.norm(B) or 1.0
    cs = np.linalg.norm(C) or 1.0
    B, C, D = B / bs, C / cs, D / (bs * cs)
    M = np.block([[A, B], [C, D]])
    N = np.zeros_like(M)
    N[:n, :n] = np.eye(n)
    ab = sla.eig(M, N, left=False, right=False, homogeneous_eigvals=True)
    alpha, beta = ab[0], ab[1]
    finite = np.abs(beta) > 1e-9 * np.maximum(np.abs(alpha), 1.0)
    return (alpha[finite] / beta[finite]).astype(complex)


def check_zpk(filt: ZpkFilter, response, Ts: float, name: str, rtol: float = 1e-7) -> None:
    """Raise if a zpk filter departs from a reference frequency response at test frequencies."""
    for frac in (0.013, 0.07, 0.21):
        z = np.exp(1j * np.pi * frac)
        ref = response(z)
        got = complex(filt.freqresp(z))
        if abs(got - ref) > rtol * abs(ref) + 1e-300:
            raise ValueError(f"{name}: pole/zero form departs from the state-space response at "
                             f"{frac / (2 * Ts):.1f} Hz ({got:.6g} vs {ref:.6g}); roots are inaccurate")


def zpk_of(sys: ct.StateSpace, poles: np.ndarray | None = None, name: str = "system") -> ZpkFilter:
    """The accurate pole/zero/gain filter of a discrete SISO state-space system, checked against it."""
    Ts = sample_time_of(sys) or 1.0
    p = np.linalg.eigvals(sys.A).astype(complex) if poles is None else np.asarray(poles, dtype=complex)
    z = transmission_zeros(sys)
    z0 = np.exp(0.37j)
    filt = zpk_from_roots(z, p, z0, evalfr(sys, z0))
    check_zpk(filt, lambda zz: evalfr(sys, zz), Ts, name)
    return filt


def standard_form(filt: ZpkFilter) -> tuple[np.ndarray, np.ndarray, float]:
    """(zeros, poles, gain) of H(z) = gain prod(z - z_i) / prod(z - p_i): the filter's roots with its
    delay and relative degree made explicit as roots at the origin."""
    m = filt.delay + filt.zeros.size - filt.poles.size
    zeros = np.concatenate([filt.zeros, np.zeros(max(-m, 0))])
    poles = np.concatenate([filt.poles, np.zeros(max(m, 0))])
    return zeros.astype(complex), poles.astype(complex), float(filt.gain)


def _split_roots(roots: np.ndarray) -> tuple[list[float], list[complex]]:
    real = [float(r.real) for r in roots if abs(r.imag) <= 1e-12 * max(1.0, abs(r))]
    upper = [complex(r) for r in roots if r.imag > 1e-12 * max(1.0, abs(r))]
    return real, upper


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
        """other after self."""
        n1, n2 = self.nstates, other.nstates
        A = np.block([[self.A, np.zeros((n1, n2))], [other.B @ self.C, other.A]])
        return Realization(A, np.vstack([self.B, other.B @ self.D]), np.hstack([other.D @ self.C, other.C]),
                           other.D @ self.D)

    def parallel(self, other: Realization) -> Realization:
        """self + other."""
        n1, n2 = self.nstates, other.nstates
        A = np.block([[self.A, np.zeros((n1, n2))], [np.zeros((n2, n1)), other.A]])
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
    the realisation has exactly these poles (no padding)."""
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
        num = np.real(np.poly(bz)) if bz else np.array([1.0])
        sys = sys.series(_block(num, np.real(np.poly(bp))))
    return sys


def add_filters(f1: ZpkFilter, f2: ZpkFilter, Ts: float = 1.0) -> ZpkFilter:
    """The parallel connection f1 + f2 as an accurate zpk filter (causal filters): poles are those of
    both in standard form, zeros the transmission zeros of the summed minimal realisation; checked
    against f1 + f2 at test frequencies."""
    if f1.gain == 0.0:
        return f2
    if f2.gain == 0.0:
        return f1
    z1, p1, k1 = standard_form(f1)
    z2, p2, k2 = standard_form(f2)
    total = ss_from_roots(z1, p1, k1).parallel(ss_from_roots(z2, p2, k2))
    poles = np.concatenate([p1, p2])
    zeros = transmission_zeros(total)

    def response(z):
        return complex(f1.freqresp(z)) + complex(f2.freqresp(z))

    z0 = np.exp(0.37j)
    out = zpk_from_roots(zeros, poles, z0, response(z0))
    check_zpk(out, response, Ts, "sum of filters", rtol=1e-6)
    return out
