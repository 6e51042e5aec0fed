"""Tests of the closed-loop simulator (ratff_gym.loop) and the built-in stages (ratff_gym.plants)."""

from __future__ import annotations

import control as ct
import numpy as np
import pytest
from conftest import rel_err
from scipy import signal

from ratff_gym import lti, plants
from ratff_gym.loop import ClosedLoop, UnstableLoopError, close_loop
from ratff_gym.tasks import TASKS

STAGES = sorted(plants.STAGES)
INPUTS = ("r", "f", "v", "d")


def _reference_simulator(plant, controller, Ts) -> ct.StateSpace:
    """An independent state-space model of the loop, e = r - y - v, y = P (C e + f + d): the ZOH-sampled plant,
    the controller and two summing junctions joined by python-control's interconnect."""
    Pz = ct.sample_system(plant, Ts, method="zoh")
    P = ct.ss(Pz.A, Pz.B, Pz.C, Pz.D, Ts, inputs="w", outputs="y", name="P")
    C = ct.ss(controller.A, controller.B, controller.C, controller.D, Ts, inputs="e", outputs="uc", name="C")
    error = ct.summing_junction(inputs=["r", "-y", "-v"], output="e", dt=Ts, name="error")
    force = ct.summing_junction(inputs=["uc", "f", "d"], output="w", dt=Ts, name="force")
    return ct.interconnect([P, C, error, force], inputs=list(INPUTS), outputs="e")


@pytest.fixture(scope="module")
def simulators(stage_systems):
    return {name: _reference_simulator(*sys) for name, sys in stage_systems.items()}


def _signals(stage: str, Ts: float, n: int) -> dict[str, np.ndarray]:
    """A stage-typical reference (m) and random force (N), noise (m) and disturbance (N), n samples each."""
    rng = np.random.default_rng(7)
    tasks = TASKS[stage]
    r = tasks.reference(tasks.first, Ts)[:n]
    return {"r": r, "f": 5.0 * rng.standard_normal(n), "v": 1e-6 * rng.standard_normal(n),
            "d": np.cumsum(rng.standard_normal(n)) * 0.1}


@pytest.mark.parametrize("inputs", [(k,) for k in INPUTS] + [INPUTS], ids=[*INPUTS, "all"])
@pytest.mark.parametrize("stage", STAGES)
def test_error_matches_an_independent_state_space_simulation(stage, inputs, stage_systems, stage_loops,
                                                             simulators):
    _, _, Ts = stage_systems[stage]
    n = 700
    sig = _signals(stage, Ts, n)
    u = np.zeros((n, len(INPUTS)))
    for k in inputs:
        u[:, INPUTS.index(k)] = sig[k]
    sim = simulators[stage]
    _, expected, _ = signal.dlsim((sim.A, sim.B, sim.C, sim.D, Ts), u)
    loop = stage_loops[stage]
    kwargs = {k: sig[k] for k in inputs}
    kwargs.setdefault("r", np.zeros(n))
    got = loop.error(**kwargs)
    assert got.shape == (n,)
    assert np.max(np.abs(expected)) > 0
    assert rel_err(got, expected[:, 0]) <= 1e-6


@pytest.mark.parametrize("stage", STAGES)
def test_closed_loop_poles_match_python_control_feedback(stage, stage_systems, stage_loops):
    P, C, Ts = stage_systems[stage]
    loop = stage_loops[stage]
    expected = ct.feedback(ct.sample_system(P, Ts, method="zoh") * C).poles()
    np.testing.assert_allclose(np.sort_complex(loop.closed_loop_poles), np.sort_complex(expected), atol=1e-8)
    assert np.max(np.abs(loop.closed_loop_poles)) < 1.0


@pytest.mark.parametrize("stage", STAGES)
def test_loop_filters_match_the_state_space_responses(stage, stage_loops):
    loop = stage_loops[stage]
    for w in (1e-3, 0.05, 0.4, 1.5, 3.0):
        z = np.exp(1j * w)
        s_ref = loop.sensitivity_response(z)
        sp_ref = loop.process_sensitivity_response(z)
        assert abs(complex(loop.S.freqresp(z)) - s_ref) <= 1e-7 * abs(s_ref)
        assert abs(complex(loop.SP.freqresp(z)) - sp_ref) <= 1e-7 * abs(sp_ref)
    # S = 1/(1 + P C) and SP = P S from the discrete plant and controller themselves
    z = np.exp(0.2j)
    p, c = lti.evalfr(loop.plant, z), lti.evalfr(loop.controller, z)
    assert abs(loop.sensitivity_response(z) - 1 / (1 + p * c)) < 1e-12 * abs(1 / (1 + p * c))
    assert abs(loop.process_sensitivity_response(z) - p / (1 + p * c)) < 1e-12 * abs(p / (1 + p * c))


def _margins(loop: ClosedLoop, f_low: float) -> tuple[float, float]:
    """(crossover frequency in Hz where |L| first drops below 1, max|S| in dB) on a log frequency grid."""
    hz = np.logspace(np.log10(f_low), np.log10(0.5 / loop.Ts), 6000)[:-1]
    S = np.array([loop.sensitivity_response(np.exp(2j * np.pi * f * loop.Ts)) for f in hz])
    L = 1.0 / S - 1.0
    below = np.flatnonzero(np.abs(L) < 1.0)
    assert below.size and below[0] > 0, "|L| must start above 1 (integrating loop) and cross 1"
    return float(hz[below[0]]), float(20 * np.log10(np.max(np.abs(S))))


def test_wafer_loop_margins(wafer_loop):
    assert np.max(np.abs(wafer_loop.closed_loop_poles)) < 1.0
    crossover, max_s_db = _margins(wafer_loop, 0.1)
    assert 15.0 <= crossover <= 30.0
    assert max_s_db <= 6.0


def _frf_extrema_hz(tm: plants.TwoMass, lo: float, hi: float) -> tuple[float, float]:
    """(frequency of min, frequency of max) of |P(j w)| M w^2 on a fine grid: the anti-resonance and the
    resonance of the collocated FRF with the rigid-body line 1/(M w^2) divided out."""
    hz = np.linspace(lo, hi, 20001)
    w = 2 * np.pi * hz
    mag = ct.frequency_response(tm.plant(), w).magnitude.ravel() * tm.mass * w**2
    return float(hz[np.argmin(mag)]), float(hz[np.argmax(mag)])


def _modal_frequencies_hz(tm: plants.TwoMass) -> tuple[float, float]:
    """(|zero|, |flexible pole|) / 2 pi of the collocated plant: undamped anti-resonance and resonance."""
    zeros = lti.transmission_zeros(tm.plant())
    poles = np.linalg.eigvals(tm.plant().A)
    flexible = poles[np.abs(poles) > 1e-3 * np.max(np.abs(poles))]
    assert zeros.size == 2 and flexible.size == 2
    return float(np.mean(np.abs(zeros)) / (2 * np.pi)), float(np.mean(np.abs(flexible)) / (2 * np.pi))


def test_wafer_plant_anti_resonance_and_resonance():
    assert plants.WAFER.anti_resonance_hz == pytest.approx(180.0, rel=1e-12)
    assert plants.WAFER.resonance_hz == pytest.approx(220.0, rel=1e-12)
    f_anti, f_res = _modal_frequencies_hz(plants.WAFER)
    assert f_anti == pytest.approx(180.0, rel=1e-9)
    assert f_res == pytest.approx(220.0, rel=1e-9)
    f_anti, f_res = _frf_extrema_hz(plants.WAFER, 100.0, 300.0)  # lightly damped: the FRF shows them
    assert f_anti == pytest.approx(180.0, rel=0.01)
    assert f_res == pytest.approx(220.0, rel=0.01)


def test_bolder_loop_and_plant(stage_loops):
    loop = stage_loops["bolder"]
    assert loop.Ts == plants.BOLDER_TS
    crossover, max_s_db = _margins(loop, 0.01)
    assert 0.7 <= crossover <= 1.3
    assert max_s_db < 6.0
    assert plants.BOLDER.anti_resonance_hz == pytest.approx(3.0, rel=1e-12)
    assert plants.BOLDER.resonance_hz == pytest.approx(10.0, rel=1e-12)
    f_anti, f_res = _modal_frequencies_hz(plants.BOLDER)
    assert f_anti == pytest.approx(3.0, rel=1e-9)
    assert f_res == pytest.approx(10.0, rel=1e-9)
    f_anti, _ = _frf_extrema_hz(plants.BOLDER, 1.0, 6.0)
    assert f_anti == pytest.approx(3.0, rel=0.03)


def test_two_mass_from_frequencies_closed_form():
    tm = plants.TwoMass.from_frequencies(m1=2.0, f_anti=50.0, f_res=80.0, zeta=0.02)
    assert tm.anti_resonance_hz == pytest.approx(50.0, rel=1e-12)
    assert tm.resonance_hz == pytest.approx(80.0, rel=1e-12)
    assert tm.mass == pytest.approx(2.0 * (80.0 / 50.0) ** 2, rel=1e-12)
    # damping ratio of the anti-resonance: c = 2 zeta sqrt(k m2)
    assert tm.c == pytest.approx(2 * 0.02 * np.sqrt(tm.k * tm.m2), rel=1e-12)
    with pytest.raises(ValueError):
        plants.TwoMass.from_frequencies(m1=1.0, f_anti=80.0, f_res=50.0, zeta=0.02)
    with pytest.raises(ValueError, match="m2"):
        plants.TwoMass(m1=1.0, m2=-1.0, k=1.0, c=0.0)
    with pytest.raises(ValueError, match="c must"):
        plants.TwoMass(m1=1.0, m2=1.0, k=1.0, c=np.nan)


def test_perturbed_scales_the_parameters():
    base = plants.WAFER
    pert = base.perturbed(mass=1.1, stiffness=0.9)
    assert pert.m1 == pytest.approx(1.1 * base.m1, rel=1e-15)
    assert pert.m2 == pytest.approx(1.1 * base.m2, rel=1e-15)
    assert pert.k == pytest.approx(0.9 * base.k, rel=1e-15)
    assert pert.c == base.c
    assert pert.sensor == base.sensor
    assert pert.mass == pytest.approx(1.1 * base.mass, rel=1e-15)
    # frequencies scale with sqrt(stiffness / mass)
    assert pert.anti_resonance_hz == pytest.approx(base.anti_resonance_hz * np.sqrt(0.9 / 1.1), rel=1e-12)
    assert pert.resonance_hz == pytest.approx(base.resonance_hz * np.sqrt(0.9 / 1.1), rel=1e-12)
    assert plants.WAFER.m1 == 10.0  # the original is unchanged
    assert base.perturbed(damping=2.0).c == pytest.approx(2 * base.c, rel=1e-15)
    # keyword plant constructor builds the same system
    P = plants.wafer_stage_plant(m1=pert.m1, m2=pert.m2, k=pert.k)
    np.testing.assert_allclose(P.A, pert.plant().A, rtol=1e-15)


def test_noncollocated_plant_has_a_zero_outside_the_unit_circle(stage_loops):
    nc = lti.transmission_zeros(stage_loops["noncollocated"].plant)
    outside = nc[np.abs(nc) > 1.0]
    assert outside.size >= 1
    assert np.all(np.abs(outside.imag) < 1e-9) and np.all(outside.real > 1.0)  # from the right-half-plane zero
    # the collocated wafer plant has all its zeros inside
    assert np.all(np.abs(lti.transmission_zeros(stage_loops["wafer"].plant)) < 1.0)


def test_too_aggressive_controller_raises_unstable_loop_error():
    Ts = plants.WAFER_TS
    P = plants.WAFER.plant()
    C = plants.pid_lead_lowpass(60.0, plants.WAFER.mass, Ts)
    # independently: the loop is unstable
    assert np.max(np.abs(ct.feedback(ct.sample_system(P, Ts, method="zoh") * C).poles())) > 1.0
    with pytest.raises(UnstableLoopError, match="unstable"):
        close_loop(P, C, Ts)
    assert issubclass(UnstableLoopError, ValueError)


def test_close_loop_refuses_a_static_plant():
    with pytest.raises(ValueError, match="static"):
        close_loop(ct.ss([], [], [], [[1.0]]), plants.wafer_stage_controller(), plants.WAFER_TS)


def test_error_on_a_long_signal(wafer_loop):
    n = 100_000
    rng = np.random.default_rng(11)
    r = np.cumsum(rng.standard_normal(n)) * 1e-6
    f, v, d = rng.standard_normal(n), 1e-9 * rng.standard_normal(n), rng.standard_normal(n)
    e = wafer_loop.error(r, f=f, v=v, d=d)
    assert e.shape == (n,)
    assert np.all(np.isfinite(e))
    # causal: the start of the long run equals a short run of the same inputs
    m = 3000
    short = wafer_loop.error(r[:m], f=f[:m], v=v[:m], d=d[:m])
    assert rel_err(e[:m], short) < 1e-12


def test_error_broadcasts_over_a_batch(wafer_loop):
    rng = np.random.default_rng(12)
    R = rng.standard_normal((3, 400))
    F = rng.standard_normal((3, 400))
    E = wafer_loop.error(R, f=F)
    for i in range(3):
        np.testing.assert_array_equal(E[i], wafer_loop.error(R[i], f=F[i]))


def test_pid_lead_lowpass_crossover_closed_form():
    """kp is set so that |C(j wc)| / (M wc^2) = 1 on the continuous design; the ZOH version is close."""
    Ts, fc, M = 1e-4, 20.0, 5.0
    C = plants.pid_lead_lowpass(fc, M, Ts)
    wc = 2 * np.pi * fc
    assert abs(complex(ct.evalfr(C, np.exp(1j * wc * Ts)))) / (M * wc**2) == pytest.approx(1.0, rel=0.02)
    with pytest.raises(ValueError):
        plants.pid_lead_lowpass(-1.0, M, Ts)
