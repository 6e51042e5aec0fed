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
        damping ratio of the anti-resonance.

        Parameters
        ----------
        m1 : float
            Mass of body 1 (kg).
        f_anti : float
            Anti-resonance of the collocated FRF (Hz), 0 < f_anti < f_res.
        f_res : float
            Resonance of the flexible mode (Hz).
        zeta : float
            Damping ratio of the anti-resonance (>= 0).
        sensor : float, optional
            Sensor position, y = x1 + sensor (x2 - x1).

        Returns
        -------
        TwoMass
            The stage with m2 = m1 ((f_res / f_anti)^2 - 1), k = m2 (2 pi f_anti)^2 and c = 2 zeta m2 (2 pi f_anti).

        Raises
        ------
        ValueError
            Unless 0 < f_anti < f_res (and as the constructor for non-physical values).
        """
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
        """The same stage with masses, stiffness and damping scaled by the given factors.

        Parameters
        ----------
        mass : float, optional
            Factor on m1 and m2.
        stiffness : float, optional
            Factor on k.
        damping : float, optional
            Factor on c.

        Returns
        -------
        TwoMass
            The scaled stage (same sensor position).
        """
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

    Parameters
    ----------
    crossover_hz : float
        Crossover frequency (Hz), > 0.
    mass : float
        Rigid-body mass the design assumes (kg), > 0.
    Ts : float
        Sample time (s), > 0.
    integrator : float, optional
        Integrator corner as a fraction of the crossover.
    lead : float, optional
        Ratio of the crossover to the lead zero, and of the lead pole to the crossover.
    lowpass : float, optional
        Low-pass corner as a multiple of the crossover.

    Returns
    -------
    control.StateSpace
        The discrete controller (N/m) at ``Ts``.

    Raises
    ------
    ValueError
        If crossover_hz, mass or Ts is not positive.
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
    """The default wafer-stage plant (continuous), physical parameters as keywords.

    Parameters
    ----------
    m1 : float, optional
        Mass of body 1 (kg).
    m2 : float, optional
        Mass of body 2 (kg).
    k : float, optional
        Stiffness (N/m).
    c : float, optional
        Damping (N s/m).
    sensor : float, optional
        Sensor position, y = x1 + sensor (x2 - x1).

    Returns
    -------
    control.StateSpace
        Continuous plant, force (N) to position (m).
    """
    return TwoMass(m1, m2, k, c, sensor).plant()


def wafer_stage_controller(Ts: float = WAFER_TS) -> ct.StateSpace:
    """The wafer stage's PID + lead + low-pass controller (20 Hz design, discrete at Ts).

    Parameters
    ----------
    Ts : float, optional
        Sample time (s).

    Returns
    -------
    control.StateSpace
        The discrete controller (N/m).
    """
    return pid_lead_lowpass(20.0, WAFER.mass, Ts)


def wafer_stage(**params: float) -> tuple[ct.StateSpace, ct.StateSpace, float]:
    """(plant, controller, Ts) of the default stage; keywords go to :func:`wafer_stage_plant`.

    Parameters
    ----------
    **params : float
        Physical parameters m1, m2 (kg), k (N/m), c (N s/m), sensor.

    Returns
    -------
    tuple
        Continuous plant (control.StateSpace), discrete controller (control.StateSpace) and Ts (s).
    """
    return wafer_stage_plant(**params), wafer_stage_controller(), WAFER_TS


def bolder_motion_plant(m1: float = BOLDER.m1, m2: float = BOLDER.m2, k: float = BOLDER.k,
                        c: float = BOLDER.c) -> ct.StateSpace:
    """The rebuilt Bolder et al. section V plant (continuous).

    Parameters
    ----------
    m1 : float, optional
        Mass of body 1 (kg).
    m2 : float, optional
        Mass of body 2 (kg).
    k : float, optional
        Stiffness (N/m).
    c : float, optional
        Damping (N s/m).

    Returns
    -------
    control.StateSpace
        Continuous plant, force (N) to position (m).
    """
    return TwoMass(m1, m2, k, c).plant()


def bolder_motion_controller(Ts: float = BOLDER_TS) -> ct.StateSpace:
    """PID + lead + low-pass for the Bolder system (1 Hz design, discrete at Ts).

    Parameters
    ----------
    Ts : float, optional
        Sample time (s).

    Returns
    -------
    control.StateSpace
        The discrete controller (N/m).
    """
    return pid_lead_lowpass(1.0, BOLDER.mass, Ts, integrator=0.1, lead=3.0, lowpass=6.0)


def bolder_motion(**params: float) -> tuple[ct.StateSpace, ct.StateSpace, float]:
    """(plant, controller, Ts) of the Bolder et al. section V system; keywords as in the plant.

    Parameters
    ----------
    **params : float
        Physical parameters m1, m2 (kg), k (N/m), c (N s/m).

    Returns
    -------
    tuple
        Continuous plant (control.StateSpace), discrete controller (control.StateSpace) and Ts (s).
    """
    return bolder_motion_plant(**params), bolder_motion_controller(), BOLDER_TS


def noncollocated_stage(sensor: float = 1.3) -> tuple[ct.StateSpace, ct.StateSpace, float]:
    """The wafer stage measured beyond body 2 (y = x1 + sensor (x2 - x1)), which moves a flexible-mode
    zero pair onto the real axis with one zero in the right half plane; controller at 10 Hz.

    Parameters
    ----------
    sensor : float, optional
        Sensor position, y = x1 + sensor (x2 - x1); > 1 lies beyond body 2.

    Returns
    -------
    tuple
        Continuous plant (control.StateSpace), discrete controller (control.StateSpace) and Ts (s).
    """
    return (TwoMass(WAFER.m1, WAFER.m2, WAFER.k, WAFER.c, sensor).plant(),
            pid_lead_lowpass(10.0, WAFER.mass, WAFER_TS), WAFER_TS)


#: Built-in stages by name, for ``gym.make(..., stage=NAME)`` and the command line.
STAGES = {"wafer": wafer_stage, "bolder": bolder_motion, "noncollocated": noncollocated_stage}


# --------------------------------------------------------------------------------------------------------
# A family of random stages (for robustness studies: learners must hold on any plant, not on three)
# --------------------------------------------------------------------------------------------------------

#: Sample times the random family draws from (s): 1/1000 to 1/10000 s.
RANDOM_SAMPLE_TIMES = (1e-3, 1 / 2000, 1 / 2500, 1 / 4000, 1 / 5000, 1 / 8000, 1e-4)
#: Every drawn loop has max|S| at most this (6 dB): a designed controller that exceeds it is redrawn.
MAX_SENSITIVITY = 2.0
#: Crossover / first-mode frequency ratios tried, in order, before the plant itself is redrawn.
CROSSOVER_FRACTIONS = (1 / 5, 1 / 8, 1 / 12, 1 / 18)
#: Bounds of a drawn task (samples): the move is shortened to fit a slow loop into a trial of this size.
MAX_MOVE_SAMPLES, MAX_POST_SAMPLES = 1000, 600


@dataclass(frozen=True)
class Mode:
    """One flexible mode of a modal plant: frequency (Hz), damping ratio, and modal gain relative to the
    rigid body (residue gamma / mass: gamma > 0 in phase with the rigid body, as every mode of a
    collocated plant is; gamma < 0 in anti-phase, which a non-collocated sensor gives)."""

    hz: float
    zeta: float
    gamma: float


@dataclass(frozen=True)
class ModalPlant:
    """P(s) = (1 / mass) [1 / s^2 + sum_i gamma_i / (s^2 + 2 zeta_i w_i s + w_i^2)], force (N) to
    position (m); built as a scaled modal (block-diagonal) state space, which is close to balanced."""

    mass: float
    modes: tuple[Mode, ...]

    @property
    def collocated(self) -> bool:
        """True when every mode is in phase with the rigid body (alternating anti-resonances and
        resonances, minimum phase)."""
        return all(m.gamma > 0 for m in self.modes)

    def perturbed(self, mass: float = 1.0, stiffness: float = 1.0, damping: float = 1.0) -> ModalPlant:
        """The plant with masses scaled by ``mass``, stiffnesses by ``stiffness`` (mode frequencies by
        sqrt(stiffness / mass)) and damping coefficients by ``damping`` (zeta by damping /
        sqrt(stiffness mass)).

        Parameters
        ----------
        mass : float, optional
            Factor on the masses.
        stiffness : float, optional
            Factor on the stiffnesses.
        damping : float, optional
            Factor on the damping coefficients.

        Returns
        -------
        ModalPlant
            The scaled plant (modal gains unchanged).
        """
        scale_w = np.sqrt(stiffness / mass)
        scale_z = damping / np.sqrt(stiffness * mass)
        return ModalPlant(self.mass * mass, tuple(Mode(m.hz * scale_w, m.zeta * scale_z, m.gamma)
                                                  for m in self.modes))

    def plant(self) -> ct.StateSpace:
        """Continuous state space, states [x0, v0, then (x_i w_i, v_i) per mode], input F, output y."""
        n = 2 + 2 * len(self.modes)
        A = np.zeros((n, n))
        B = np.zeros((n, 1))
        C = np.zeros((1, n))
        A[0, 1] = 1.0
        B[1, 0] = 1.0 / self.mass
        C[0, 0] = 1.0
        for i, m in enumerate(self.modes):
            w = 2 * np.pi * m.hz
            k = 2 + 2 * i  # states q_i * w and dq_i/dt: both of the size of a velocity
            A[k, k + 1] = w
            A[k + 1, k] = -w
            A[k + 1, k + 1] = -2 * m.zeta * w
            B[k + 1, 0] = 1.0 / self.mass
            C[0, k] = m.gamma / w
        return ct.ss(A, B, C, 0.0, inputs="F", outputs="y", name="modal")


@dataclass(frozen=True)
class RandomStage:
    """A drawn stage: plant, controller design, sample time, tasks, and the checks it passed.

    ``describe()`` says what it is. ``tasks`` is a ``TaskSet`` scaled to the loop's bandwidth and the
    drawn stroke. ``max_sensitivity`` is max|S(e^{jwTs})| on a dense grid (<= ``MAX_SENSITIVITY``),
    ``closed_loop_radius`` the largest closed-loop pole magnitude (< 1), ``redraws`` how many designs
    were refused before this one (controller retuned or plant redrawn)."""

    seed: int
    modal: ModalPlant
    Ts: float
    crossover_hz: float
    max_sensitivity: float
    closed_loop_radius: float
    tasks: object
    redraws: int

    def plant(self) -> ct.StateSpace:
        """The continuous plant."""
        return self.modal.plant()

    def controller(self) -> ct.StateSpace:
        """PID + lead + low-pass designed for the crossover on the rigid-body mass, discrete at Ts."""
        return pid_lead_lowpass(self.crossover_hz, self.modal.mass, self.Ts)

    def system(self) -> tuple[ct.StateSpace, ct.StateSpace, float]:
        """(plant, controller, Ts) as the built-in stage functions give them."""
        return self.plant(), self.controller(), self.Ts

    def describe(self) -> dict:
        """Masses, modes, crossover, max|S| and the task of this stage, as plain numbers."""
        move = self.tasks.first
        return {
            "seed": self.seed, "mass_kg": self.modal.mass, "collocated": self.modal.collocated,
            "modes_hz": [m.hz for m in self.modal.modes], "zeta": [m.zeta for m in self.modal.modes],
            "gamma": [m.gamma for m in self.modal.modes], "Ts": self.Ts, "crossover_hz": self.crossover_hz,
            "max_sensitivity": self.max_sensitivity,
            "max_sensitivity_db": 20 * np.log10(self.max_sensitivity),
            "closed_loop_radius": self.closed_loop_radius, "stroke_m": move.p,
            "N": self.tasks.length(self.Ts), "redraws": self.redraws,
        }


def _draw_modal(rng: np.random.Generator, Ts: float) -> ModalPlant:
    mass = float(np.exp(rng.uniform(np.log(0.5), np.log(200.0))))
    n_modes = int(rng.integers(1, 4))
    collocated = bool(rng.random() < 0.5)
    f_high = 0.25 * 0.5 / Ts
    f = float(np.exp(rng.uniform(np.log(20.0), np.log(f_high))))
    modes = []
    for i in range(n_modes):
        if i:
            f *= float(np.exp(rng.uniform(np.log(1.3), np.log(3.0))))
            if f > 0.45 / Ts:  # higher modes stay below Nyquist
                break
        zeta = float(np.exp(rng.uniform(np.log(0.002), np.log(0.05))))
        gamma = float(np.exp(rng.uniform(np.log(0.1), np.log(2.0)))) / (i + 1)
        if not collocated and (i == 0 or rng.random() < 0.5):
            gamma = -min(gamma, 0.8)  # anti-phase mode; |gamma| < 1 keeps the high-frequency sign
        modes.append(Mode(f, zeta, gamma))
    return ModalPlant(mass, tuple(modes))


def _loop_checks(plant: ct.StateSpace, controller: ct.StateSpace, Ts: float,
                 modes_hz: tuple[float, ...] = ()) -> tuple[float, float]:
    """(largest closed-loop pole magnitude, max|S| on a grid) of the discrete loop, from state space
    alone (independent of the accuracy checks of ``loop.close_loop``). The grid is log-spaced and
    dense (0.05 % steps) within 10 % of each mode frequency, where lightly damped peaks lie."""
    from .loop import closed_loop_matrix

    Pd = ct.sample_system(plant, Ts, method="zoh")
    radius = float(np.max(np.abs(np.linalg.eigvals(closed_loop_matrix(Pd, controller)))))
    if not radius < 1.0 - 1e-9:
        return radius, np.inf
    grid = [np.logspace(-5, 0, 4000)]
    grid += [np.linspace(0.9, 1.1, 400) * 2 * hz * Ts for hz in modes_hz]
    w = np.exp(1j * np.pi * np.clip(np.concatenate(grid), 1e-6, 1.0))

    def response(sys):
        A, B, Cm, D = (np.asarray(m, float) for m in (sys.A, sys.B, sys.C, sys.D))
        eye = np.eye(A.shape[0])
        x = np.linalg.solve(w[:, None, None] * eye - A, np.broadcast_to(B, (w.size, *B.shape)))
        return (Cm @ x)[:, 0, 0] + D.item()

    S = 1.0 / (1.0 + response(Pd) * response(controller))
    return radius, float(np.max(np.abs(S)))


def _random_tasks(rng: np.random.Generator, Ts: float, crossover_hz: float):
    """A snap-limited move whose duration is a few crossover periods (shortened to at most
    ``MAX_MOVE_SAMPLES``), a stroke of 1 mm to 0.3 m, and a second move for extrapolation."""
    from .references import Move
    from .tasks import TaskSet

    stroke = float(np.exp(rng.uniform(np.log(1e-3), np.log(0.3))))
    T = min(float(rng.uniform(2.0, 5.0)) / crossover_hz, MAX_MOVE_SAMPLES * Ts / 1.25)
    # durations of constant snap, jerk, acceleration, velocity as fractions of the move time
    t = T * np.array([0.03, 0.03, 0.12, 0.28]) * rng.uniform(0.8, 1.25, 4)
    t1, t2, t3, t4 = t
    d = stroke / (t1 * (t1 + t2) * (2 * t1 + t2 + t3) * (4 * t1 + 2 * t2 + t3 + t4))
    j, a, v = d * t1, d * t1 * (t1 + t2), d * t1 * (t1 + t2) * (2 * t1 + t2 + t3)
    margin = 1.0 + 1e-9
    first = Move(stroke, v * margin, a * margin, j * margin, d * margin)
    second = Move(0.6 * stroke, 0.8 * v, 0.7 * a, 0.8 * j, 0.8 * d)
    post = min(3.0 / crossover_hz, MAX_POST_SAMPLES * Ts)
    return TaskSet(first, second, pre_s=max(0.15 * T, 100 * Ts), post_s=post, spread=0.2)


def random_stage(seed: int, max_sensitivity: float = MAX_SENSITIVITY, max_draws: int = 50) -> RandomStage:
    """Draw a stage of the random family, deterministically from ``seed`` (a non-negative integer).

    Plant: rigid body (0.5-200 kg) plus 1-3 flexible modes, the first at 20 Hz to Nyquist/4 (log-uniform),
    damping 0.002-0.05, collocated (every mode in phase) or not (at least the first mode in anti-phase,
    which gives non-minimum-phase zeros), Ts from ``RANDOM_SAMPLE_TIMES``. Controller:
    ``pid_lead_lowpass`` with its crossover at a fraction of the first mode (``CROSSOVER_FRACTIONS``,
    tried in order); a design is kept when the discrete closed loop is stable and max|S| <=
    ``max_sensitivity``, otherwise the next fraction is tried and, after the last, the plant is redrawn.
    Task: ``_random_tasks``. Raises ValueError if ``max_draws`` plants all fail (not seen with the
    defaults).

    Parameters
    ----------
    seed : int
        Non-negative integer that determines the stage.
    max_sensitivity : float, optional
        Largest max|S| a kept design may have (absolute, not dB).
    max_draws : int, optional
        Plants drawn before giving up.

    Returns
    -------
    RandomStage
        The drawn stage with its tasks and checks.

    Raises
    ------
    ValueError
        For a seed that is not a non-negative integer, or when ``max_draws`` plants all fail.
    """
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed (the env's plant_seed) must be a non-negative integer, got {seed!r}")
    rng = np.random.default_rng([int(seed), 0x5EED])
    redraws = 0
    for _ in range(max_draws):
        Ts = float(RANDOM_SAMPLE_TIMES[int(rng.integers(len(RANDOM_SAMPLE_TIMES)))])
        modal = _draw_modal(rng, Ts)
        plant = modal.plant()
        for fraction in CROSSOVER_FRACTIONS:
            fc = fraction * modal.modes[0].hz
            radius, max_s = _loop_checks(plant, pid_lead_lowpass(fc, modal.mass, Ts), Ts,
                                         tuple(m.hz for m in modal.modes))
            if max_s <= max_sensitivity:
                tasks = _random_tasks(rng, Ts, fc)
                return RandomStage(int(seed), modal, Ts, fc, max_s, radius, tasks, redraws)
            redraws += 1
    raise ValueError(f"no stage of the random family passed the checks in {max_draws} draws (seed {seed})")
