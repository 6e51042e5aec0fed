"""The discrete feedback loop of plant P and controller C_fb, simulated in O(N) by accurate filters.

Signals (all of length N, zero initial state, SI units):

    u = C_fb e + f            actuator force (N): feedback plus feedforward f
    y_true = P (u + d)        position (m); d is a force disturbance (N)
    y = y_true + v            measured position; v is measurement noise (m)
    e = r - y                 measured servo error (m)

hence e = S (r - v) - S P (f + d) with S = 1 / (1 + P C_fb). Both S and SP are applied as second-order
sections from their roots: zeros of S are the open-loop poles, zeros of SP the plant zeros and the
controller poles, and the poles of both are the closed-loop eigenvalues. Each filter is checked against
the state-space frequency response of the loop when it is built.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import control as ct
import numpy as np

from .filters import ZpkFilter, zpk_from_roots
from .lti import check_zpk, discrete_zeros, discretize, evalfr

#: Closed-loop poles must lie inside the circle of this radius.
STABILITY_RADIUS = 1.0 - 1e-9


class UnstableLoopError(ValueError):
    """The closed loop of the given plant and controller is not stable."""


@dataclass(frozen=True)
class ClosedLoop:
    """A stable discrete feedback loop; build it with :func:`close_loop`.

    Attributes: ``plant`` and ``controller`` as discrete state-space systems at ``Ts`` (s); ``S`` and
    ``SP`` as accurate filters; ``closed_loop_poles``.
    """

    plant: ct.StateSpace
    controller: ct.StateSpace
    Ts: float
    S: ZpkFilter
    SP: ZpkFilter
    closed_loop_poles: np.ndarray = field(repr=False)

    def __getstate__(self) -> dict:
        # python-control 0.10 StateSpace objects hold local lambdas and cannot be pickled: store matrices
        state = self.__dict__.copy()
        for key in ("plant", "controller"):
            sys = state[key]
            state[key] = (sys.A, sys.B, sys.C, sys.D, sys.dt)
        return state

    def __setstate__(self, state: dict) -> None:
        for key in ("plant", "controller"):
            state[key] = ct.ss(*state[key])
        for key, value in state.items():
            object.__setattr__(self, key, value)

    def error(self, r: np.ndarray, f: np.ndarray | None = None, v: np.ndarray | None = None,
              d: np.ndarray | None = None) -> np.ndarray:
        """Measured error e (m) for reference r (m), feedforward f (N), noise v (m), force disturbance d
        (N). Arrays broadcast over leading axes; time is the last axis.

        Parameters
        ----------
        r : numpy.ndarray
            Reference (m), samples along the last axis.
        f : numpy.ndarray or None, optional
            Feedforward force (N); None for none.
        v : numpy.ndarray or None, optional
            Measurement noise (m); None for none.
        d : numpy.ndarray or None, optional
            Force disturbance (N); None for none.

        Returns
        -------
        numpy.ndarray
            e = S (r - v) - SP (f + d) (m), the broadcast shape of the inputs.
        """
        e = self.S.apply(np.asarray(r, float) if v is None else np.asarray(r, float) - v)
        force = _add(f, d)
        if force is not None:
            e = e - self.SP.apply(force)
        return e

    def sensitivity_response(self, z: complex) -> complex:
        """S(z) from the state-space systems.

        Parameters
        ----------
        z : complex
            Point of evaluation, e.g. exp(1j omega Ts).

        Returns
        -------
        complex
            S(z) (dimensionless).
        """
        return 1.0 / (1.0 + evalfr(self.plant, z) * evalfr(self.controller, z))

    def process_sensitivity_response(self, z: complex) -> complex:
        """S(z)P(z) from the state-space systems.

        Parameters
        ----------
        z : complex
            Point of evaluation, e.g. exp(1j omega Ts).

        Returns
        -------
        complex
            S(z) P(z) (m/N).
        """
        p = evalfr(self.plant, z)
        return p / (1.0 + p * evalfr(self.controller, z))


def _add(a: np.ndarray | None, b: np.ndarray | None) -> np.ndarray | None:
    if a is None:
        return None if b is None else np.asarray(b, float)
    return np.asarray(a, float) if b is None else np.asarray(a, float) + b


def closed_loop_matrix(plant: ct.StateSpace, controller: ct.StateSpace) -> np.ndarray:
    """State matrix of the loop with states [x_plant, x_controller] (negative feedback).

    Parameters
    ----------
    plant : control.StateSpace
        Discrete plant (force in N to position in m).
    controller : control.StateSpace
        Discrete controller at the same sample time (N/m).

    Returns
    -------
    numpy.ndarray
        The closed-loop state matrix, shape (n_plant + n_controller,) * 2.

    Raises
    ------
    ValueError
        If 1 + Dp Dc = 0 (an ill-posed algebraic loop).
    """
    Ap, Bp, Cp, Dp = (np.asarray(m, float) for m in (plant.A, plant.B, plant.C, plant.D))
    Ac, Bc, Cc, Dc = (np.asarray(m, float) for m in (controller.A, controller.B, controller.C,
                                                      controller.D))
    g = 1.0 + (Dp @ Dc).item()
    if abs(g) < 1e-12:
        raise ValueError("plant and controller form an ill-posed algebraic loop (1 + Dp*Dc = 0)")
    # e = (-Cp xp - Dp Cc xc)/g (exogenous inputs zero); u = Cc xc + Dc e
    e_x = np.hstack([-Cp, -Dp @ Cc]) / g
    u_x = np.hstack([np.zeros((1, Ap.shape[0])), Cc]) + Dc @ e_x
    top = np.hstack([Ap, np.zeros((Ap.shape[0], Ac.shape[0]))]) + Bp @ u_x
    bottom = np.hstack([np.zeros((Ac.shape[0], Ap.shape[0])), Ac]) + Bc @ e_x
    return np.vstack([top, bottom])


def refine_closed_loop_poles(poles: np.ndarray, plant: ZpkFilter, controller: ZpkFilter,
                             steps: int = 8) -> np.ndarray:
    """Closed-loop poles polished by Newton steps on 1 + P(z) C(z) = 0, with P and C evaluated in
    product form from their roots.

    Eigenvalues of a closed-loop state matrix lose accuracy when poles crowd near z = 1 (short Ts, a
    rigid body, an integrator) or the realisation is far from normal (a transfer function with a
    nearly double pole): 1e-7 off was measured, enough to put e 1e-5 off. The characteristic
    polynomial D_P D_C + k N_P N_C, evaluated as products of (z - root) factors, does not suffer from
    either. A step is taken as (1 + L) / (sum_p 1/(z - p) + L sum_z 1/(z - z_i)) (Newton on that
    polynomial, finite next to an open-loop pole); a pole is only moved when the residual falls, and
    the whole set is kept unless refinement leaves every pole distinct and conjugate-closed.

    Parameters
    ----------
    poles : numpy.ndarray
        Closed-loop poles in z (eigenvalues of the closed-loop matrix).
    plant : ZpkFilter
        Discrete plant in root form.
    controller : ZpkFilter
        Discrete controller in root form.
    steps : int, optional
        Most Newton steps per pole.

    Returns
    -------
    numpy.ndarray
        The refined complex poles, or ``poles`` unchanged when refinement would merge poles, break
        conjugate symmetry, or the root counts do not match.
    """
    zeros = np.concatenate([plant.zeros, controller.zeros])
    open_poles = np.concatenate([plant.poles, controller.poles])
    if zeros.size != open_poles.size - plant.delay - controller.delay:
        return poles
    gain = plant.gain * controller.gain

    def loop_gain(z):
        return gain * np.prod(z - zeros) / np.prod(z - open_poles)

    refined = np.array(poles, dtype=complex)
    for i, z in enumerate(refined):
        if abs(z.imag) <= 1e-12 * max(abs(z), 1.0):
            z = complex(z.real)
        best = abs(1.0 + loop_gain(z))
        for _ in range(steps):
            L = loop_gain(z)
            denom = np.sum(1.0 / (z - open_poles)) + L * np.sum(1.0 / (z - zeros))
            if not (np.isfinite(L) and np.isfinite(denom)) or denom == 0:
                break
            candidate = z - (1.0 + L) / denom
            if isinstance(z, complex) and z.imag == 0:
                candidate = complex(candidate.real)
            residual = abs(1.0 + loop_gain(candidate))
            if not residual < best or abs(candidate - z) > 1e-3 * max(abs(z), 1e-300):
                break
            z, best = candidate, residual
        refined[i] = z
    # keep the refinement only if it did not merge poles or break conjugate symmetry
    gaps_before = np.abs(poles[:, None] - poles[None, :]) + np.where(np.eye(poles.size) > 0, np.inf, 0.0)
    gaps_after = np.abs(refined[:, None] - refined[None, :]) + np.where(np.eye(poles.size) > 0, np.inf, 0.0)
    if np.any(gaps_after < 0.5 * gaps_before) or not np.allclose(np.sort_complex(refined),
                                                                 np.sort_complex(np.conj(refined)), atol=1e-12):
        return poles
    return refined


def close_loop(plant: ct.LTI, controller: ct.LTI, Ts: float) -> ClosedLoop:
    """Discretise and validate plant and controller, check stability, and build the loop filters.

    Raises ValueError (``UnstableLoopError`` for an unstable loop) naming what is wrong.

    Parameters
    ----------
    plant : control.LTI
        SISO plant, force (N) to position (m), continuous or discrete at Ts.
    controller : control.LTI
        SISO feedback controller (N/m), continuous or discrete at Ts.
    Ts : float
        Sample time (s).

    Returns
    -------
    ClosedLoop
        The validated loop with its S and SP filters.

    Raises
    ------
    UnstableLoopError
        If a closed-loop pole has magnitude >= ``STABILITY_RADIUS``.
    ValueError
        For invalid systems or Ts (see :func:`ratff_gym.lti.discretize`), a static plant, an overflowing
        loop gain, or filters that do not reproduce the loop's response.
    """
    Pd, p_poles = discretize(plant, Ts, "plant")
    Cd, c_poles = discretize(controller, Ts, "controller")
    if Pd.nstates == 0:
        raise ValueError("plant has no dynamics (a static gain); a motion plant needs states")
    with np.errstate(all="ignore"):
        acl = closed_loop_matrix(Pd, Cd)
    if not np.all(np.isfinite(acl)):
        raise ValueError("the loop gain P*C_fb overflows (the closed-loop state matrix has inf/NaN entries): "
                         "plant and controller gains are out of range; check their units (N to m, N/m)")
    cl_poles = np.linalg.eigvals(acl).astype(complex)
    rho = float(np.max(np.abs(cl_poles)))
    if not rho < STABILITY_RADIUS:
        raise UnstableLoopError(
            f"the closed loop of plant and controller is unstable: largest closed-loop pole magnitude "
            f"{rho:.6g} >= 1 at Ts = {Ts} s; retune the controller (lower its bandwidth) or check the "
            "plant's and controller's gains and units (N to m, N/m)"
        )
    z0 = np.exp(0.37j)
    p_zeros = discrete_zeros(plant, Pd)
    cl_poles = refine_closed_loop_poles(
        cl_poles, zpk_from_roots(p_zeros, p_poles, z0, evalfr(Pd, z0)),
        zpk_from_roots(discrete_zeros(controller, Cd), c_poles, z0, evalfr(Cd, z0)))
    loop = ClosedLoop(Pd, Cd, Ts, ZpkFilter([], [], 1.0), ZpkFilter([], [], 1.0), cl_poles)
    S = zpk_from_roots(np.concatenate([p_poles, c_poles]), cl_poles, z0, loop.sensitivity_response(z0))
    SP = zpk_from_roots(np.concatenate([p_zeros, c_poles]), cl_poles, z0,
                        loop.process_sensitivity_response(z0))
    check_zpk(S, loop.sensitivity_response, Ts, "sensitivity S")
    check_zpk(SP, loop.process_sensitivity_response, Ts, "process sensitivity SP")
    return ClosedLoop(Pd, Cd, Ts, S, SP, cl_poles)
