"""Contracts of the single env and its building blocks: stable loops are accepted and simulated
accurately, bad input gets a ValueError that says what is wrong, never a hang, and the env stays usable.

Random stable loops come from ``tests/stable_loops.py`` (rigid body + 1-3 modes, collocated and not,
PID + lead + low-pass); ``python3 tests/stable_loops.py 200`` prints the acceptance rate and accuracy.
"""

from __future__ import annotations

import signal as os_signal
from contextlib import contextmanager

import control as ct
import numpy as np
import pytest
import stable_loops
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ratff_gym import plants
from ratff_gym.basis import FreeSignal, Polynomial, Rational
from ratff_gym.env import FlexibleStageEnv
from ratff_gym.loop import UnstableLoopError, close_loop
from ratff_gym.tasks import TASKS


@contextmanager
def deadline(seconds: int):
    """Fail (instead of hanging) when the block runs longer than ``seconds``."""

    def _raise(*_):
        raise TimeoutError(f"hung for more than {seconds} s")

    old = os_signal.signal(os_signal.SIGALRM, _raise)
    os_signal.alarm(seconds)
    try:
        yield
    finally:
        os_signal.alarm(0)
        os_signal.signal(os_signal.SIGALRM, old)


def _rel(a, b) -> float:
    return float(np.max(np.abs(np.asarray(a) - b)) / np.max(np.abs(b)))


# ------------------------------------------------------------------ stable loops are accepted
PAIRS = stable_loops.stages(12, seed=3)


@pytest.mark.parametrize("index", range(len(PAIRS)))
def test_random_stable_state_space_loop_is_accepted_and_accurate(index):
    stage = PAIRS[index]
    loop = close_loop(*stage.systems("ss"))
    r, f = stable_loops.test_signals(stage, 300, seed=index)
    assert _rel(loop.error(r, f), stable_loops.reference_error(stage, r, f)) < 1e-9


@pytest.mark.parametrize("index", range(6))
def test_random_stable_transfer_function_loop_is_accepted_and_accurate(index):
    """Plant as one continuous transfer function, controller as a discrete one: checked against the exact
    loop of those coefficients (50-digit simulation) and against the modal plant they came from."""
    stage = PAIRS[index]
    systems = stage.systems("tf")
    loop = close_loop(*systems)
    r, f = stable_loops.test_signals(stage, 200, seed=index)
    exact = stable_loops.exact_error(*systems, r, f)
    assert _rel(loop.error(r, f), exact) < 1e-9
    assert _rel(exact, stable_loops.reference_error(stage, r, f)) < 1e-9  # the two forms are one system


def test_stable_loops_previously_refused_or_inaccurate_are_now_accurate():
    """Pairs of the generator's seed 0 that today's code refused ("roots are inaccurate") or simulated
    1e-5 off when given as transfer functions (found by ``python3 tests/stable_loops.py``)."""
    pairs = stable_loops.stages(52, seed=0)
    for i in (28, 43, 51):
        systems = pairs[i].systems("tf")
        r, f = stable_loops.test_signals(pairs[i], 200)
        assert _rel(close_loop(*systems).error(r, f), stable_loops.exact_error(*systems, r, f)) < 1e-9


def test_generator_covers_the_family():
    pairs = stable_loops.stages(40, seed=1)
    assert any(p.collocated for p in pairs) and not all(p.collocated for p in pairs)
    assert {len(p.mode_hz) for p in pairs} == {1, 2, 3}
    for p in pairs:
        assert 0.5 <= p.mass <= 200 and 1e-4 <= p.Ts <= 1e-3
        assert all(20 <= f <= 0.125 / p.Ts for f in p.mode_hz)
        assert p.crossover_hz < p.mode_hz[0]
        assert stable_loops.closed_loop_radius(p) < 1


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), form=st.sampled_from(["ss", "tf"]))
def test_property_random_stable_loops_are_accepted_and_accurate(seed, form):
    stage = stable_loops.draw_stage(np.random.default_rng(seed))
    systems = stage.systems(form)
    with deadline(60):
        loop = close_loop(*systems)
    r, f = stable_loops.test_signals(stage, 150, seed=seed % 1000)
    ref = stable_loops.reference_error(stage, r, f) if form == "ss" else stable_loops.exact_error(*systems, r, f)
    assert _rel(loop.error(r, f), ref) < 1e-8


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1))
def test_property_discrete_transfer_functions_accepted_iff_their_loop_is_stable(seed):
    """python-control's discrete transfer function of a sampled plant is a slightly different system
    (its rigid-body double pole splits, sometimes outside the circle): accepted and accurate when its own
    closed loop is stable, refused as unstable exactly when it is not."""
    stage = stable_loops.draw_stage(np.random.default_rng(seed))
    systems = stage.systems("tfd")
    radius = stable_loops.exact_closed_loop_radius(systems[0], systems[1])
    if radius > 1 + 1e-9:
        with pytest.raises(UnstableLoopError):
            close_loop(*systems)
        return
    if radius < 1 - 1e-7:  # clearly stable (closer to 1 either answer is within round-off)
        loop = close_loop(*systems)
        r, f = stable_loops.test_signals(stage, 150, seed=seed % 1000)
        assert _rel(loop.error(r, f), stable_loops.exact_error(*systems, r, f)) < 1e-8


def test_rescaled_default_loops_are_the_default_loop():
    """1e300 P with 1e-300 C and 1e-300 P with 1e300 C have the default loop's S: accepted, same feedback
    cost; 1e300 P with the default C is a loop gain of 1e300: refused as unstable, with a hint on units."""
    P, C, Ts = plants.wafer_stage()
    reference = FlexibleStageEnv()
    for p_scale, c_scale in ((1e300, 1e-300), (1e-300, 1e300)):
        env = FlexibleStageEnv(plant=p_scale * P, controller=c_scale * C)
        assert env.feedback_cost == pytest.approx(reference.feedback_cost, rel=1e-9)
        env.reset(seed=0)
        assert env.step(np.zeros(env.action_space.shape))[1] == pytest.approx(-1.0)
    with pytest.raises(UnstableLoopError, match="units"):
        FlexibleStageEnv(plant=1e300 * P, controller=C)


# ------------------------------------------------------------------ bad input
_P, _C, _TS = plants.wafer_stage()
_R = TASKS["wafer"].reference(TASKS["wafer"].first, _TS)
_ONLY_EARLY = np.where(np.arange(_R.size) < 300, 1.0, 0.0)

BAD_CONSTRUCTION = {
    "huge power (hang before)": (lambda: FlexibleStageEnv(basis=Polynomial(powers=(2, 10**9))), "<= 40"),
    "power 400 overflows": (lambda: FlexibleStageEnv(basis=Polynomial(powers=(2, 400))), "powers must be"),
    "rational power 300": (lambda: FlexibleStageEnv(basis=Rational(numerator=(2, 300), denominator=(1,))),
                           "powers must be"),
    "power 30 overflows on r": (lambda: FlexibleStageEnv(basis=Polynomial(powers=(2, 30))), "overflow"),
    "powers None": (lambda: Polynomial(powers=None), "sequence"),
    "powers str": (lambda: Polynomial(powers="12"), "sequence"),
    "powers float": (lambda: Polynomial(powers=(1, 2.5)), "integers"),
    "powers nan": (lambda: Polynomial(powers=(1, float("nan"))), "finite"),
    "noise 1e300": (lambda: FlexibleStageEnv(noise_std=1e300), "noise_std"),
    "noise str": (lambda: FlexibleStageEnv(noise_std="1e-8"), "noise_std"),
    "noise None": (lambda: FlexibleStageEnv(noise_std=None), "noise_std"),
    "noise array": (lambda: FlexibleStageEnv(noise_std=np.ones(3)), "noise_std"),
    "noise negative": (lambda: FlexibleStageEnv(noise_std=-1.0), "noise_std"),
    "reference 1e31": (lambda: FlexibleStageEnv(reference=1e31 * _R), "reference r reaches"),
    "reference 1e200": (lambda: FlexibleStageEnv(reference=1e200 * _R), "reference r reaches"),
    "reference complex": (lambda: FlexibleStageEnv(reference=_R + 1j * _R), "real"),
    "reference str": (lambda: FlexibleStageEnv(reference="wafer"), "reference"),
    "stable_inversion str": (lambda: FlexibleStageEnv(stable_inversion="no"), "stable_inversion"),
    "stable_inversion int": (lambda: FlexibleStageEnv(stable_inversion=0), "stable_inversion"),
    "Ts 1e300": (lambda: FlexibleStageEnv(plant=_P, controller=ct.tf([1e6, 1e7], [1, 100]), Ts=1e300),
                 "Ts = 1e\\+300"),
    "Ts str": (lambda: FlexibleStageEnv(plant=_P, controller=_C, Ts="1e-3"), "Ts must be"),
    "Ts negative": (lambda: FlexibleStageEnv(plant=_P, controller=_C, Ts=-1.0), "Ts must be"),
    "plant 1e300": (lambda: FlexibleStageEnv(plant=1e300 * _P, controller=_C), "unstable"),
    "stage list": (lambda: FlexibleStageEnv(stage=["wafer"]), "stage must be a string"),
    "stage unknown": (lambda: FlexibleStageEnv(stage="foo"), "unknown stage"),
    "weight zero on the move": (lambda: FlexibleStageEnv(weight=_ONLY_EARLY), "weight is zero"),
    "weight negative": (lambda: FlexibleStageEnv(weight=-1.0), "weight"),
    "plant zero tf": (lambda: FlexibleStageEnv(plant=ct.tf([0.0], [1.0, 0, 0]), controller=_C), "zero"),
    "plant improper": (lambda: FlexibleStageEnv(plant=ct.tf([1.0, 0, 0, 0], [1.0, 0, 0]), controller=_C),
                       "improper"),
    "tau str": (lambda: Rational(tau="1"), "tau"),
    "weight complex": (lambda: FlexibleStageEnv(weight=1j), "weight"),
    "weight dict": (lambda: FlexibleStageEnv(weight={}), "weight"),
    "action_bounds complex": (lambda: FlexibleStageEnv(action_bounds=np.ones(7) * 1j), "action_bounds"),
    "action_bounds str": (lambda: FlexibleStageEnv(action_bounds="big"), "action_bounds"),
    "render mode": (lambda: FlexibleStageEnv(render_mode="ansi"), "render_mode"),
    "render mode array": (lambda: FlexibleStageEnv(render_mode=np.ones(3)), "render_mode must be one of"),
    "stage array": (lambda: FlexibleStageEnv(stage=np.ones(3)), "stage must be a string"),
    "weight str": (lambda: FlexibleStageEnv(weight="1e-8"), "weight must be a real number"),
    "weight bool": (lambda: FlexibleStageEnv(weight=True), "weight must be a real number"),
    "action_bounds bool": (lambda: FlexibleStageEnv(action_bounds=[True] * 7), "action_bounds must be a real"),
    "tau overflows the parameter ranges": (lambda: FlexibleStageEnv(basis=Rational(tau=1e300)), "tau = 1e\\+300"),
    "polynomial tau overflows": (lambda: FlexibleStageEnv(basis=Polynomial(tau=1e100)), "tau = 1e\\+100"),
}


@pytest.mark.parametrize("name", sorted(BAD_CONSTRUCTION))
def test_bad_construction_gets_a_clear_value_error(name):
    make, match = BAD_CONSTRUCTION[name]
    with deadline(30), pytest.raises(ValueError, match=match):
        make()


@pytest.fixture(scope="module")
def env():
    return FlexibleStageEnv()


BAD_ACTIONS = {
    "complex": (np.zeros(7) + 1j, "real"),
    "strings": (["a"] * 7, "numeric"),
    "short": (np.zeros(3), "shape"),
    "nan": (np.full(7, np.nan), "non-finite"),
    "none": (None, "theta"),
}


@pytest.mark.parametrize("name", sorted(BAD_ACTIONS))
def test_bad_action_is_refused_and_the_env_stays_usable(env, name):
    action, match = BAD_ACTIONS[name]
    env.reset(seed=1)
    with pytest.raises(ValueError, match=match):
        env.step(action)
    _, reward, terminated, _, info = env.step(np.zeros(7))
    assert reward == pytest.approx(-1.0) and terminated and not info["diverged"]


def test_bad_reset_reference_is_refused_and_the_env_stays_usable(env):
    for bad in (_R + 1j, 1e40 * _R, _R[:10], "x"):
        with pytest.raises(ValueError):
            env.reset(options={"reference": bad})
        env.reset()
        assert env.step(np.zeros(7))[1] == pytest.approx(-1.0)


def test_reset_options_that_are_not_a_dict_are_refused(env):
    for bad in (["reference"], "reference", 3):
        with pytest.raises(ValueError, match="reset options must be a dict or None"):
            env.reset(options=bad)
    env.reset(options=None)
    assert env.step(np.zeros(7))[1] == pytest.approx(-1.0)


def test_a_theta_whose_inverse_has_a_unit_circle_pole_is_refused_naming_the_action(env):
    """theta = 1e300 everywhere puts a pole of 1/B(theta) at z = 1 (numpy's own message named nothing)."""
    env.reset(seed=0)
    with np.errstate(over="ignore"), pytest.raises(ValueError, match=r"action \(theta\) cannot be applied: pole"):
        env.step(np.full(7, 1e300))  # B's coefficients overflow on the way: that is the point
    assert env.step(np.zeros(7))[1] == pytest.approx(-1.0)


def test_free_signal_refuses_complex_theta():
    env = FlexibleStageEnv(basis=FreeSignal())
    env.reset()
    with pytest.raises(ValueError, match="real"):
        env.step(np.zeros(env.N, dtype=complex))


_bad_scalars = st.one_of(st.none(), st.text(max_size=5), st.complex_numbers(allow_nan=False),
                         st.floats(max_value=-1e-30), st.just(float("nan")), st.just(float("inf")),
                         st.floats(min_value=1e10, max_value=1e308), st.lists(st.floats(), min_size=2, max_size=3))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(argument=st.sampled_from(["noise_std", "Ts", "stable_inversion", "stage"]), value=_bad_scalars)
def test_property_bad_scalar_arguments_raise_value_error(argument, value):
    kwargs = {argument: value}
    if argument == "Ts":
        kwargs.update(plant=_P, controller=ct.tf([1e6, 1e7], [1.0, 100.0]))
    with deadline(30), pytest.raises(ValueError, match=argument if argument != "Ts" else "Ts"):
        FlexibleStageEnv(**kwargs)


@settings(max_examples=40, deadline=None)
@given(powers=st.one_of(st.lists(st.integers(41, 10**12), min_size=1, max_size=3),
                        st.lists(st.integers(-10**6, -1), min_size=1, max_size=3),
                        st.lists(st.floats(allow_nan=True).filter(lambda x: x != int(x) if np.isfinite(x) else True),
                                 min_size=1, max_size=3),
                        st.none(), st.text(max_size=4)))
def test_property_bad_powers_raise_quickly(powers):
    with deadline(10), pytest.raises(ValueError, match="powers"):
        Polynomial(powers=powers)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(theta=st.lists(st.one_of(st.floats(), st.complex_numbers(), st.text(max_size=2)), min_size=0, max_size=9))
def test_property_bad_or_odd_actions_never_break_the_env(env, theta):
    env.reset(seed=0)
    try:
        _, reward, _, _, info = env.step(theta)
    except ValueError:
        pass
    else:  # a valid (finite, right-sized) theta: a finite reward, never NaN
        assert np.isfinite(reward) and np.all(np.isfinite(info["f"]))
    assert env.step(np.zeros(7))[1] == pytest.approx(-1.0)


@pytest.mark.slow
def test_acceptance_rate_of_random_stable_loops():
    """All of 100 random stable pairs accepted as state space and as (continuous or discrete) transfer
    functions, except discrete transfer functions whose own closed loop is unstable."""
    result = stable_loops.measure(100, seed=11, n_samples=200)
    for form in ("ss", "tf"):
        assert result[form]["accepted"] == 100, result[form]["reasons"]
        assert result[form]["max_rel_err"] < 1e-9
    assert result["tfd"]["max_rel_err"] < 1e-8
    assert all("unstable" in reason for reason in result["tfd"]["reasons"])


@pytest.mark.parametrize("stage", sorted(plants.STAGES))
def test_builtin_stages_given_as_python_control_transfer_functions(stage):
    """ct.tf() of a built-in plant is a slightly different system (its rigid-body poles split to +-1e-5
    rad/s, a spurious zero near -1e12 rad/s): it must be accepted, and its loop must agree with the
    stage's to what those coefficients allow (refused before: "sensitivity S ... roots are inaccurate")."""
    P, C, Ts = plants.STAGES[stage]()
    env = FlexibleStageEnv(plant=ct.tf(P), controller=ct.tf(C), Ts=Ts, reference=FlexibleStageEnv(stage).reference)
    assert env.feedback_cost == pytest.approx(FlexibleStageEnv(stage).feedback_cost, rel=1e-5)
    r, f = stable_loops.test_signals(stable_loops.RandomStage(1.0, (), (), (), Ts, 1.0), 150)
    systems = (ct.tf(P), ct.tf(C), Ts)
    # the sampled counterpart of the spurious zero at -1e12 rad/s limits the pencil: 1e-8..1.1e-7, by stage and
    # by the LAPACK kernels the CPU selects
    assert _rel(close_loop(*systems).error(r, f), stable_loops.exact_error(*systems, r, f)) < 3e-7
