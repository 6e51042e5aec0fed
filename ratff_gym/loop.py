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
from .lti import check_zpk, discretize, evalfr, transmission_zeros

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
        (N). Arrays broadcast over leading axes; time is the last axis."""
        e = self.S.apply(np.asarray(r, float) if v is None else np.asarray(r, float) - v)
        force = _add(f, d)
        if force is not None:
            e = e - self.SP.apply(force)
        return e

    def sensitivity_response(self, z: complex) -> complex:
        """S(z) from the state-space systems."""
        return 1.0 / (1.0 + evalfr(self.plant, z) * evalfr(self.controller, z))

    def process_sensitivity_response(self, z: complex) -> complex:
        """S(z)P(z) from the state-space systems."""
        p = evalfr(self.plant, z)
        return p / (1.0 + p * evalfr(self.controller, z))


def _add(a: np.ndarray | None, b: np.ndarray | None) -> np.ndarray | None:
    if a is None:
        return None if b is None else np.asarray(b, float)
    return np.asarray(a, float) if b is None else np.asarray(a, float) + b


def closed_loop_matrix(plant: ct.StateSpace, controller: ct.StateSpace) -> np.ndarray:
    """State matrix of the loop with states [x_plant, x_controller] (negative feedback)."""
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


def close_loop(plant: ct.LTI, controller: ct.LTI, Ts: float) -> ClosedLoop:
    """Discretise and validate plant and controller, check stability, and build the loop filters.

    Raises ValueError (``UnstableLoopError`` for an unstable loop) naming what is wrong.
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
    p_zeros = transmission_zeros(Pd)
    loop = ClosedLoop(Pd, Cd, Ts, ZpkFilter([], [], 1.0), ZpkFilter([], [], 1.0), cl_poles)
    S = zpk_from_roots(np.concatenate([p_poles, c_poles]), cl_poles, z0, loop.sensitivity_response(z0))
    SP = zpk_from_roots(np.concatenate([p_zeros, c_poles]), cl_poles, z0,
                        loop.process_sensitivity_response(z0))
    check_zpk(S, loop.sensitivity_response, Ts, "sensitivity S")
    check_zpk(SP, loop.process_sensitivity_response, Ts, "process sensitivity SP")
    return ClosedLoop(Pd, Cd, Ts, S, SP, cl_poles)
