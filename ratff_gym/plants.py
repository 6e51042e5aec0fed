"""Built-in motion stages: physical two-mass plants and their feedback controllers (python-control).

A stage is a plant P (continuous, force in N to position in m) and a discrete feedback controller
C_fb at sample time Ts. The physical parameters are keyword arguments, so a perturbed model for a
model-based learner is one call, e.g. ``wafer_stage_plant(m1=11.0, k=0.9 * WAFER.k)`` or
``WAFER.perturbed(mass=1.1, stiffness=0.9, damping=1.1).plant()``.

Stages
------
``wafer_stage``  (default): rigid body plus the first flexible mode, anti-resonance 180 Hz, resonance
    220 Hz, zeta = 0.01, Ts = 1/2500 s; PID + lead + low-pass, ZOH-discretised, crossover 19.8 Hz,
    max|S| = 5.3 dB.
``bolder_motion``: the fourth-order motion system of Bolder et al. (2015) section V, rebuilt from
    physical parameters (the printed matrices are rounded and do not reproduce the text): anti-resonance
    3 Hz, resonance 10 Hz (the mode of the printed A0), zeta = 0.05; crossover 0.93 Hz, max|S| = 4.4 dB,
    Ts = 1 ms.
``noncollocated_stage``: the wafer stage measured at a point beyond the second body, so that the
    flexible mode puts a real zero pair (one in the right half plane) into P; a robustness check.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import control as ct
import numpy as np

#: Default sample time of the wafer stage (s).
WAFER_TS = 1.0 / 2500.0
#: Sample time of Bolder et al. section V (s).
BOLDER_TS = 1e-3


@dataclass(frozen=True)
class TwoMass:
    """Two bodies joined by a spring and a damper; the force acts on body 1.

    m1, m2: masses (kg); k: stiffness (N/m); c: damping (N s/m); sensor: where position is measured,
    y = x1 + sensor * (x2 - x1) (0: collocated on body 1, 1: on body 2, > 1: beyond body 2, which gives
    a non-minimum-phase zero).
    """

    m1: float
    m2: float
    k: float
    c: float
    sensor: float = 0.0

    def __post_init__(self) -> None:
        for name in ("m1", "m2", "k"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive and finite, got {value}")
        if not (np.isfinite(self.c) and self.c >= 0):
            raise ValueError(f"c must be non-negative and finite, got {self.c}")
        if not np.isfinite(self.sensor):
            raise ValueError(f"sensor must be finite, got {self.sensor}")

    @classmethod
    def from_frequencies(cls, m1: float, f_anti: float, f_res: float, zeta: float,
                         sensor: float = 0.0) -> TwoMass:
        """From body-1 mass (kg), anti-resonance and resonance of the collocated FRF (Hz), and the
        damping ratio of the anti-resonance."""
        if not 0 < f_anti < f_res:
            raise ValueError(f"need 0 < f_anti < f_res, got f_anti={f_anti}, f_res={f_res}")
        m2 = m1 * ((f_res / f_anti) ** 2 - 1.0)
        wa = 2 * np.pi * f_anti
        k = m2 * wa**2
        return cls(m1=m1, m2=m2, k=k, c=2 * zeta * m2 * wa, sensor=sensor)

    @property
    def mass(self) -> float:
        """Total (rigid-body) mass (kg)."""
        return self.m1 + self.m2

    @property
    def anti_resonance_hz(self) -> float:
        """Anti-resonance of the collocated FRF (Hz)."""
        return float(np.sqrt(self.k / self.m2) / (2 * np.pi))

    @property
    def resonance_hz(self) -> float:
        """Undamped frequency of the flexible mode (Hz)."""
        return float(np.sqrt(self.k * self.mass / (self.m1 * self.m2)) / (2 * np.pi))

    def perturbed(self, mass: float = 1.0, stiffness: float = 1.0, damping: float = 1.0) -> TwoMass:
        """The same stage with masses, stiffness and damping scaled by the given factors."""
        return replace(self, m1=self.m1 * mass, m2=self.m2 * mass, k=self.k * stiffness,
                       c=self.c * damping)

    def plant(self) -> ct.StateSpace:
        """Continuous state-space plant, states [x1, v1, x2, v2], input force (N), output y (m)."""
        m1, m2, k, c = self.m1, self.m2, self.k, self.c
        A = np.array([[0, 1, 0, 0],
                      [-k / m1, -c / m1, k / m1, c / m1],
                      [0, 0, 0, 1],
                      [k / m2, c / m2, -k / m2, -c / m2]], dtype=float)
        B = np.array([[0.0], [1.0 / m1], [0.0], [0.0]])
        C = np.array([[1.0 - self.sensor, 0.0, self.sensor, 0.0]])
        return ct.ss(A, B, C, 0.0, inputs="F", outputs="y", name="two_mass")


def pid_lead_lowpass(crossover_hz: float, mass: float, Ts: float, integrator: float = 0.1,
                     lead: float = 3.0, lowpass: float = 6.0) -> ct.StateSpace:
    """A motion controller designed on the rigid-body mass and ZOH-discretised at Ts.

    C(s) = kp (1 + wi/s) (s/wz + 1)/(s/wp + 1) / (s/wl + 1) with wc = 2 pi crossover_hz, wi = integrator
    * wc, wz = wc/lead, wp = lead * wc, wl = lowpass * wc, and kp such that |C(j wc)| / (mass wc^2) = 1.
    """
    if not (crossover_hz > 0 and mass > 0 and Ts > 0):
        raise ValueError("crossover_hz, mass and Ts must be positive")
    wc = 2 * np.pi * crossover_hz
    s = ct.tf("s")
    shape = (1 + integrator * wc / s) * (s / (wc / lead) + 1) / (s / (lead * wc) + 1) / (s / (lowpass * wc) + 1)
    kp = mass * wc**2 / abs(complex(shape(1j * wc)))
    return ct.sample_system(ct.ss(kp * shape), Ts, method="zoh")


#: The default wafer stage.
WAFER = TwoMass.from_frequencies(m1=10.0, f_anti=180.0, f_res=220.0, zeta=0.01)
#: The rebuilt Bolder et al. section V system (masses in kg, ~1 Hz loop).
BOLDER = TwoMass.from_frequencies(m1=1.0, f_anti=3.0, f_res=10.0, zeta=0.05)


def wafer_stage_plant(m1: float = WAFER.m1, m2: float = WAFER.m2, k: float = WAFER.k, c: float = WAFER.c,
                      sensor: float = 0.0) -> ct.StateSpace:
    """The default wafer-stage plant (continuous), physical parameters as keywords."""
    return TwoMass(m1, m2, k, c, sensor).plant()


def wafer_stage_controller(Ts: float = WAFER_TS) -> ct.StateSpace:
    """The wafer stage's PID + lead + low-pass controller (20 Hz design, discrete at Ts)."""
    return pid_lead_lowpass(20.0, WAFER.mass, Ts)


def wafer_stage(**params: float) -> tuple[ct.StateSpace, ct.StateSpace, float]:
    """(plant, controller, Ts) of the default stage; keywords go to :func:`wafer_stage_plant`."""
    return wafer_stage_plant(**params), wafer_stage_controller(), WAFER_TS


def bolder_motion_plant(m1: float = BOLDER.m1, m2: float = BOLDER.m2, k: float = BOLDER.k,
                        c: float = BOLDER.c) -> ct.StateSpace:
    """The rebuilt Bolder et al. section V plant (continuous)."""
    return TwoMass(m1, m2, k, c).plant()


def bolder_motion_controller(Ts: float = BOLDER_TS) -> ct.StateSpace:
    """PID + lead + low-pass for the Bolder system (1 Hz design, discrete at Ts)."""
    return pid_lead_lowpass(1.0, BOLDER.mass, Ts, integrator=0.1, lead=3.0, lowpass=6.0)


def bolder_motion(**params: float) -> tuple[ct.StateSpace, ct.StateSpace, float]:
    """(plant, controller, Ts) of the Bolder et al. section V system; keywords as in the plant."""
    return bolder_motion_plant(**params), bolder_motion_controller(), BOLDER_TS


def noncollocated_stage(sensor: float = 1.3) -> tuple[ct.StateSpace, ct.StateSpace, float]:
    """The wafer stage measured beyond body 2 (y = x1 + sensor (x2 - x1)), which moves a flexible-mode
    zero pair onto the real axis with one zero in the right half plane; controller at 10 Hz."""
    return (TwoMass(WAFER.m1, WAFER.m2, WAFER.k, WAFER.c, sensor).plant(),
            pid_lead_lowpass(10.0, WAFER.mass, WAFER_TS), WAFER_TS)


#: Built-in stages by name, for ``gym.make(..., stage=NAME)`` and the command line.
STAGES = {"wafer": wafer_stage, "bolder": bolder_motion, "noncollocated": noncollocated_stage}
