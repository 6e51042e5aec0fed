"""Tests of the Gymnasium environment ratff_gym.env.FlexibleStageEnv (through gym.make)."""

from __future__ import annotations

import pickle
import warnings

import control as ct
import gymnasium as gym
import numpy as np
import pytest
from conftest import b_coefficients, rel_err
from gymnasium.utils.env_checker import check_env

import ratff_gym
from ratff_gym import FreeSignal, Polynomial, Rational, UnitCircleRootError, UnstableLoopError, plants
from ratff_gym.env import PRIOR_LOW_HZ, PRIOR_MASS
from ratff_gym.trial import DIVERGED_VALUE

WAFER_ID = ratff_gym.ENV_ID
M = plants.WAFER.mass
TS = plants.WAFER_TS
INFO_KEYS = {"cost", "f", "theta", "n_pre_needed", "n_pre_available", "n_post_needed", "n_post_available",
             "needs_stable_inversion", "diverged"}

CONFIGS = {
    **{env_id.split("/")[1]: (env_id, {}) for env_id in ratff_gym.ENV_IDS},  # every registered id
    "polynomial": (WAFER_ID, {"basis": Polynomial()}),
    "random_reference": (WAFER_ID, {"reference": "random"}),
    "noise_disturbance": (WAFER_ID, {"noise_std": 1e-8, "disturbance": True}),
    "free_signal": (WAFER_ID, {"basis": FreeSignal()}),
}


def _pair(r, angle):
    return [r * np.exp(1j * angle), r * np.exp(-1j * angle)]


STABLE_POLES = [0.9, *_pair(0.6, 0.5)]
ANTISTABLE_POLE = 1.5
MIXED_POLES = [ANTISTABLE_POLE, *_pair(0.6, 0.5)]


def theta_rational(poles=STABLE_POLES, mass=M) -> np.ndarray:
    """theta of the default wafer basis (numerator 1, 2, 4, 5; denominator 1, 2, 3): mass in a2 and B with the
    given poles."""
    return np.array([0.0, mass, 0.0, 0.0, *b_coefficients(poles, TS)])


THETA_POLY = np.array([0.0, M, 0.0, 0.0, 0.0])


def make(**kwargs) -> gym.Env:
    return gym.make(WAFER_ID, **kwargs)


def first_move_index(r: np.ndarray) -> int:
    return int(np.flatnonzero(r != r[0])[0])


# ---------------------------------------------------------------------------------------------- env checker
@pytest.mark.parametrize("name", CONFIGS)
def test_check_env_without_warnings(name):
    env_id, kwargs = CONFIGS[name]
    env = gym.make(env_id, **kwargs)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            # advice only: the action Box holds physical parameter ranges; an RL wrapper normalises it later
            warnings.filterwarnings("ignore", message=".*symmetric and normalized space")
            check_env(env.unwrapped)
    finally:
        env.close()


def test_registered_ids():
    assert {WAFER_ID, "ratff_gym/BolderMotion-v0", "ratff_gym/NoncollocatedStage-v0"} <= set(ratff_gym.ENV_IDS)
    for env_id in ratff_gym.ENV_IDS:
        assert env_id in gym.registry
    assert gym.make("ratff_gym/BolderMotion-v0").unwrapped.Ts == plants.BOLDER_TS


# ---------------------------------------------------------------------------------------------- determinism
@pytest.mark.parametrize("basis", [None, Polynomial()], ids=["rational", "polynomial"])
@pytest.mark.parametrize("kwargs", [{}, {"noise_std": 1e-8, "disturbance": True}], ids=["plain", "noisy"])
def test_same_seed_and_theta_give_bit_identical_trials(kwargs, basis):
    theta = theta_rational() if basis is None else THETA_POLY
    runs = []
    for _ in range(2):
        env = make(basis=basis, **kwargs)
        env.reset(seed=123)
        runs.append([env.step(theta), env.step(theta)])  # the second trial continues the same rng stream
    for (obs_a, rew_a, *_, info_a), (obs_b, rew_b, *_, info_b) in zip(*runs, strict=True):
        for key in ("r", "e", "y"):
            np.testing.assert_array_equal(obs_a[key], obs_b[key])
        assert rew_a == rew_b
        np.testing.assert_array_equal(info_a["f"], info_b["f"])
        assert info_a["cost"] == info_b["cost"]


def test_different_seeds_with_noise_give_different_errors():
    env = make(noise_std=1e-8)
    env.reset(seed=1)
    e1 = env.step(theta_rational())[0]["e"]
    env.reset(seed=2)
    e2 = env.step(theta_rational())[0]["e"]
    assert np.max(np.abs(e1 - e2)) > 1e-10
    # and a new trial without reset draws new noise, while re-seeding repeats the first trial exactly
    e3 = env.step(theta_rational())[0]["e"]
    assert np.max(np.abs(e3 - e2)) > 1e-10
    env.reset(seed=1)
    np.testing.assert_array_equal(env.step(theta_rational())[0]["e"], e1)


def test_without_noise_the_trial_does_not_depend_on_the_seed():
    env = make()
    env.reset(seed=1)
    a = env.step(theta_rational())
    env.reset(seed=99)
    b = env.step(theta_rational())
    np.testing.assert_array_equal(a[0]["e"], b[0]["e"])
    assert a[1] == b[1]


def test_disturbance_changes_the_error_and_the_noise_level():
    quiet = make()
    quiet.reset(seed=0)
    e0 = quiet.step(theta_rational())[0]["e"]
    noisy = make(noise_std=1e-6)
    noisy.reset(seed=0)
    e_noise = noisy.step(theta_rational())[0]["e"]
    # the measured error contains S v: about noise_std in size for broadband noise (|S| -> 1 at high frequency)
    assert 0.3e-6 < np.std(np.diff(e_noise - e0)) / np.sqrt(2) < 3e-6
    disturbed = make(disturbance=True)
    disturbed.reset(seed=0)
    assert np.max(np.abs(disturbed.step(theta_rational())[0]["e"] - e0)) > 0


@pytest.mark.parametrize("unwrapped", [False, True], ids=["wrapped", "unwrapped"])
def test_pickle_round_trip(unwrapped):
    env = make(noise_std=1e-8, disturbance=True)
    env.reset(seed=7)
    target = env.unwrapped if unwrapped else env
    clone = pickle.loads(pickle.dumps(target))
    for _ in range(2):  # the clone continues the same rng stream
        obs_a, rew_a, *_, info_a = target.step(theta_rational())
        obs_b, rew_b, *_, info_b = clone.step(theta_rational())
        np.testing.assert_array_equal(obs_a["e"], obs_b["e"])
        np.testing.assert_array_equal(info_a["f"], info_b["f"])
        assert rew_a == rew_b
    clone.reset(seed=7)
    target.reset(seed=7)
    np.testing.assert_array_equal(clone.step(theta_rational())[0]["e"], target.step(theta_rational())[0]["e"])


# ---------------------------------------------------------------------------------------------- API contract
@pytest.mark.parametrize("name", CONFIGS)
def test_observations_reward_and_flags(name):
    env_id, kwargs = CONFIGS[name]
    env = gym.make(env_id, **kwargs)
    n = env.unwrapped.N
    obs, info = env.reset(seed=0)
    assert set(obs) == {"r", "e", "y"}
    for key in ("r", "e", "y"):
        assert obs[key].dtype == np.float64 and obs[key].shape == (n,)
        assert env.observation_space[key].shape == (n,)
    np.testing.assert_array_equal(obs["e"], 0.0)
    np.testing.assert_array_equal(obs["y"], 0.0)
    assert obs in env.observation_space
    assert info["feedback_cost"] > 0
    theta = np.zeros(env.action_space.shape)
    obs, reward, terminated, truncated, info = env.step(theta)
    assert type(reward) is float
    assert type(terminated) is bool and terminated is True
    assert type(truncated) is bool and truncated is False
    assert INFO_KEYS <= set(info)
    for key in ("r", "e", "y"):
        assert obs[key].dtype == np.float64 and obs[key].shape == (n,)
    np.testing.assert_array_equal(obs["y"], obs["r"] - obs["e"])
    assert obs in env.observation_space
    assert env.action_space.dtype == np.float64
    assert env.action_space.shape == (env.unwrapped.basis.n_params,)


def test_reward_is_minus_cost_over_feedback_cost(wafer_loop):
    env = make()
    obs, reset_info = env.reset(seed=0)
    r = obs["r"]
    feedback_cost = float(np.sum(wafer_loop.S.apply(r) ** 2))
    assert reset_info["feedback_cost"] == pytest.approx(feedback_cost, rel=1e-12)
    obs0, reward0, *_, info0 = env.step(np.zeros(7))
    assert reward0 == pytest.approx(-1.0, rel=1e-14)  # no feedforward: exactly feedback alone
    obs, reward, *_, info = env.step(theta_rational())
    cost = float(np.sum(obs["e"] ** 2))
    assert info["cost"] == pytest.approx(cost, rel=1e-12)
    assert reward == pytest.approx(-cost / feedback_cost, rel=1e-12)
    assert info["feedback_cost"] == pytest.approx(feedback_cost, rel=1e-12)
    assert -1.0 < reward < 0.0  # mass feedforward beats feedback alone
    np.testing.assert_array_equal(info["theta"], theta_rational())


@pytest.mark.parametrize("basis", [None, Polynomial()], ids=["rational", "polynomial"])
def test_error_is_the_loop_response_to_r_and_f(basis, wafer_loop):
    """e = S r - SP f for the returned f (the polynomial basis uses cached loop responses of the regressors)."""
    theta = theta_rational() if basis is None else np.array([0.3, M, 2e-6, 1e-9, 1e-13])
    env = make(basis=basis)
    env.reset(seed=0)
    obs, *_, info = env.step(theta)
    expected = wafer_loop.error(obs["r"], f=info["f"])
    assert rel_err(obs["e"], expected) < 1e-9
    # and f = C_ff(theta) r
    assert rel_err(info["f"], env.unwrapped.basis.apply(theta, obs["r"])) < 1e-12


def test_free_signal_applies_theta_as_the_feedforward(wafer_loop):
    env = make(basis=FreeSignal())
    n = env.unwrapped.N
    assert env.action_space.shape == (n,)
    obs, _ = env.reset(seed=0)
    f = 50.0 * np.sin(np.linspace(0, 20, n))
    obs, reward, *_, info = env.step(f)
    np.testing.assert_array_equal(info["f"], f)
    assert rel_err(obs["e"], wafer_loop.error(obs["r"], f=f)) < 1e-12
    assert reward == pytest.approx(-np.sum(obs["e"] ** 2) / info["feedback_cost"], rel=1e-12)
    with pytest.raises(ValueError, match="N = "):
        make(basis=FreeSignal(n_samples=10))


def test_antistable_denominator_preacts_and_diverges_without_stable_inversion():
    theta = theta_rational(MIXED_POLES)
    env = make()
    obs, _ = env.reset(seed=0)
    start = first_move_index(obs["r"])
    obs, reward, *_, info = env.step(theta)
    assert info["needs_stable_inversion"] is True
    assert info["diverged"] is False
    f = info["f"]
    assert np.max(np.abs(f[:start])) > 1e-6 * np.max(np.abs(f))  # pre-actuation before the move
    assert f[start - 1] != 0.0
    n_pre = int(np.ceil(np.log(1e-10) / np.log(1.0 / ANTISTABLE_POLE)))
    assert info["n_pre_needed"] == n_pre
    assert info["n_pre_needed"] <= info["n_pre_available"] < start
    assert info["n_post_needed"] == int(np.ceil(np.log(1e-10) / np.log(0.6)))
    assert np.isfinite(reward) and reward > -1.0
    # the stable counterpart does not pre-act
    _, _, *_, info_stable = env.step(theta_rational(STABLE_POLES))
    assert not info_stable["needs_stable_inversion"]
    assert info_stable["n_pre_needed"] == 0
    np.testing.assert_array_equal(info_stable["f"][:start], 0.0)
    # without stable inversion the anti-stable pole is filtered forward: divergence, reported finitely
    forward = make(stable_inversion=False)
    forward.reset(seed=0)
    obs, reward, terminated, truncated, info = forward.step(theta)
    assert info["diverged"] is True
    assert type(reward) is float and reward == -DIVERGED_VALUE and np.isfinite(reward)
    for key in ("e", "y"):
        assert np.all(np.isfinite(obs[key]))
    assert np.all(np.isfinite(info["f"]))
    assert terminated is True and truncated is False


def test_stable_inversion_flag_does_not_change_stable_denominators():
    a = make()
    b = make(stable_inversion=False)
    a.reset(seed=0)
    b.reset(seed=0)
    ra = a.step(theta_rational(STABLE_POLES))
    rb = b.step(theta_rational(STABLE_POLES))
    assert ra[1] == rb[1]
    np.testing.assert_array_equal(ra[0]["e"], rb[0]["e"])


# ---------------------------------------------------------------------------------------------- references
def _user_reference(n=1500, height=0.01):
    r = np.zeros(n)
    move = np.arange(600)
    r[300:900] = height * (move / 600 - np.sin(2 * np.pi * move / 600) / (2 * np.pi))
    r[900:] = height
    return r


def test_user_reference_is_used_as_is(wafer_loop):
    r = _user_reference()
    env = make(reference=r)
    assert env.unwrapped.N == r.size
    assert env.observation_space["r"].shape == (r.size,)
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs["r"], r)
    obs, *_ = env.step(np.zeros(7))
    np.testing.assert_array_equal(obs["r"], r)
    assert rel_err(obs["e"], wafer_loop.S.apply(r)) < 1e-12
    # the env keeps its own copy: the caller's array stays writeable and later edits do not leak in
    assert r.flags.writeable
    r[:] = 0.0
    np.testing.assert_array_equal(env.reset(seed=0)[0]["r"], _user_reference())


def test_reset_option_switches_the_task(wafer_loop):
    r = _user_reference()
    r2 = _user_reference(height=-0.02)
    env = make(reference=r)
    env.reset(seed=0)
    obs, _ = env.reset(options={"reference": r2})
    np.testing.assert_array_equal(obs["r"], r2)
    obs, reward, *_ = env.step(np.zeros(7))
    np.testing.assert_array_equal(obs["r"], r2)
    assert rel_err(obs["e"], wafer_loop.S.apply(r2)) < 1e-12
    assert reward == pytest.approx(-1.0, rel=1e-14)
    for bad in (r2[:-1], np.r_[r2, 0.0], np.full(r2.size, np.nan), r2.reshape(30, 50)):
        with pytest.raises(ValueError):
            env.reset(options={"reference": bad})
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"referenc": r2})
    obs, *_ = env.step(np.zeros(7))  # still on r2 after the refused resets
    np.testing.assert_array_equal(obs["r"], r2)


def test_random_reference_family():
    env = make(reference="random")
    n = env.unwrapped.N
    refs = []
    for seed in range(4):
        obs, _ = env.reset(seed=seed)
        assert obs["r"].shape == (n,)
        refs.append(obs["r"])
    assert all(np.max(np.abs(a - b)) > 0 for i, a in enumerate(refs) for b in refs[i + 1 :])
    np.testing.assert_array_equal(env.reset(seed=2)[0]["r"], refs[2])
    default = make().reset(seed=0)[0]["r"]
    assert default.size == n


def test_stage_reference_is_padded_for_preactuation():
    for env_id in ratff_gym.ENV_IDS:
        r = gym.make(env_id).reset(seed=0)[0]["r"]
        assert r[0] == 0.0 and first_move_index(r) > 10
        assert r[-1] != 0.0 and np.all(r[-10:] == r[-1])


# ---------------------------------------------------------------------------------------------- bad inputs
@pytest.mark.parametrize(
    "action",
    [np.zeros(6), np.zeros(8), np.zeros((7, 1)), np.r_[np.nan, np.zeros(6)], np.r_[np.zeros(6), np.inf],
     np.r_[np.zeros(4), -TS / 2, 0.0, 0.0]],
    ids=["short", "long", "column", "nan", "inf", "unit_circle_root"],
)
def test_bad_action_raises_and_leaves_the_env_usable(action):
    env = make(noise_std=1e-8)
    env.reset(seed=3)
    with pytest.raises(ValueError):
        env.step(action)
    obs, reward, *_ = env.step(theta_rational())
    reference = make(noise_std=1e-8)
    reference.reset(seed=3)
    # the failed step drew no noise: the valid step is exactly the first trial of a fresh env
    obs_ref, reward_ref, *_ = reference.step(theta_rational())
    assert reward == reward_ref
    np.testing.assert_array_equal(obs["e"], obs_ref["e"])


def test_unit_circle_root_error_through_the_env():
    env = make()
    env.reset(seed=0)
    with pytest.raises(UnitCircleRootError):
        env.step(np.r_[np.zeros(4), -TS / 2, 0.0, 0.0])


def _mimo():
    return ct.ss(-np.eye(2), np.eye(2), np.eye(2), np.zeros((2, 2)))


BAD_CONSTRUCTIONS = {
    "plant_without_controller": (dict(plant=plants.WAFER.plant()), "both plant and controller"),
    "controller_without_plant": (dict(controller=plants.wafer_stage_controller()), "both plant and controller"),
    "unknown_stage": (dict(stage="granite"), "unknown stage"),
    "stage_ts_mismatch": (dict(Ts=1e-3), "mismatch"),
    "controller_ts_mismatch": (dict(plant=plants.WAFER.plant(), controller=plants.pid_lead_lowpass(20.0, M, 1e-3),
                                    Ts=TS), "mismatch"),
    "plant_ts_mismatch": (dict(plant=ct.sample_system(plants.WAFER.plant(), 1e-3),
                               controller=plants.wafer_stage_controller()), "mismatch"),
    "unstable_loop": (dict(plant=plants.WAFER.plant(), controller=plants.pid_lead_lowpass(60.0, M, TS)),
                      "unstable"),
    "improper_plant": (dict(plant=ct.tf([1.0, 0.0, 0.0, 1.0], [1.0, 1.0, 0.0]),
                            controller=plants.wafer_stage_controller()), "improper"),
    "mimo_plant": (dict(plant=_mimo(), controller=plants.wafer_stage_controller()), "SISO"),
    "mimo_controller": (dict(plant=plants.WAFER.plant(), controller=_mimo(), Ts=TS), "SISO"),
    "no_sample_time": (dict(plant=plants.WAFER.plant(), controller=ct.ss(ct.tf([1.0, 2.0], [1.0, 3.0]))),
                       "Ts is needed"),
    "basis_bound_elsewhere": (dict(basis=Rational().bind(1e-3)), "bound"),
    "not_a_basis": (dict(basis="rational"), "basis"),
    "weight_wrong_shape": (dict(weight=np.ones(10)), "weight"),
    "weight_matrix": (dict(weight=np.eye(3)), "weight"),
    "weight_negative": (dict(weight=-1.0), "weight"),
    "noise_negative": (dict(noise_std=-1e-9), "noise_std"),
    "noise_nan": (dict(noise_std=np.nan), "noise_std"),
    "reference_name": (dict(reference="sine"), "reference"),
    "reference_2d": (dict(reference=np.ones((3, 3))), "1-D"),
    "reference_still": (dict(reference=np.zeros(100)), "zero feedback-only error"),
    "action_bounds": (dict(action_bounds=np.ones(3)), "action_bounds"),
    "disturbance": (dict(disturbance="cable"), "disturbance"),
}


@pytest.mark.parametrize("name", BAD_CONSTRUCTIONS)
def test_bad_construction_raises_value_error(name):
    kwargs, match = BAD_CONSTRUCTIONS[name]
    with pytest.raises(ValueError, match=match):
        make(**kwargs)


def test_unstable_loop_is_reported_as_such():
    with pytest.raises(UnstableLoopError):
        make(plant=plants.WAFER.plant(), controller=plants.pid_lead_lowpass(60.0, M, TS))


def test_custom_plant_and_controller_reproduce_the_builtin_stage():
    builtin = make()
    custom = make(plant=plants.WAFER.plant(), controller=plants.wafer_stage_controller())
    assert custom.unwrapped.Ts == TS  # taken from the discrete controller
    assert custom.unwrapped.N == builtin.unwrapped.N
    for env in (builtin, custom):
        env.reset(seed=0)
    a = builtin.step(theta_rational())
    b = custom.step(theta_rational())
    assert a[1] == pytest.approx(b[1], rel=1e-12)
    # a discrete plant at the same Ts also works
    discrete = make(plant=ct.sample_system(plants.WAFER.plant(), TS), controller=plants.wafer_stage_controller())
    discrete.reset(seed=0)
    assert discrete.step(theta_rational())[1] == pytest.approx(a[1], rel=1e-6)


# ---------------------------------------------------------------------------------------------- attributes
def test_public_attributes():
    env = make().unwrapped
    assert env.Ts == TS
    assert isinstance(env.controller, ct.StateSpace) and env.controller.dt == TS
    ref = plants.wafer_stage_controller()
    z = np.exp(0.1j)
    assert abs(complex(ct.evalfr(env.controller, z)) - complex(ct.evalfr(ref, z))) < 1e-12 * abs(
        complex(ct.evalfr(ref, z)))
    assert isinstance(env.basis, Rational) and env.basis.Ts == TS
    assert env.basis.numerator == (1, 2, 4, 5) and env.basis.denominator == (1, 2, 3)
    assert isinstance(make(basis=Polynomial()).unwrapped.basis, Polynomial)


def test_action_space_bounds_from_physical_priors():
    env = make()
    expected = env.unwrapped.basis.parameter_scale(PRIOR_MASS, 2 * np.pi * PRIOR_LOW_HZ, np.pi / TS)
    np.testing.assert_array_equal(env.action_space.high, expected)
    np.testing.assert_array_equal(env.action_space.low, -expected)
    assert env.action_space.contains(theta_rational())  # the stage's physical mass is inside
    custom = make(action_bounds=np.arange(1.0, 8.0))
    np.testing.assert_array_equal(custom.action_space.high, np.arange(1.0, 8.0))
    # theta outside the bounds is applied as given
    custom.reset(seed=0)
    assert np.isfinite(custom.step(theta_rational())[1])


def test_render_rgb_array():
    env = make(render_mode="rgb_array")
    try:
        env.reset(seed=0)
        env.step(theta_rational())
        img = env.render()
        assert isinstance(img, np.ndarray) and img.dtype == np.uint8
        assert img.ndim == 3 and img.shape[2] == 3 and img.shape[0] > 100 and img.shape[1] > 100
        assert np.unique(img.reshape(-1, 3), axis=0).shape[0] > 2  # something was drawn
    finally:
        env.close()


def test_weight_vector_gives_the_weighted_cost(wafer_loop):
    n = make().unwrapped.N
    w = np.random.default_rng(0).uniform(0.0, 2.0, n)
    env = make(weight=w)
    obs, reset_info = env.reset(seed=0)
    feedback_cost = float(np.sum(w * wafer_loop.S.apply(obs["r"]) ** 2))
    assert reset_info["feedback_cost"] == pytest.approx(feedback_cost, rel=1e-12)
    obs, reward, *_, info = env.step(theta_rational())
    cost = float(np.sum(w * obs["e"] ** 2))
    assert info["cost"] == pytest.approx(cost, rel=1e-12)
    assert reward == pytest.approx(-cost / feedback_cost, rel=1e-12)
    # a scalar weight scales both costs and leaves the reward unchanged
    scaled = make(weight=3.0)
    scaled.reset(seed=0)
    plain = make()
    plain.reset(seed=0)
    s_obs, s_reward, *_, s_info = scaled.step(theta_rational())
    p_obs, p_reward, *_, p_info = plain.step(theta_rational())
    assert s_info["cost"] == pytest.approx(3.0 * p_info["cost"], rel=1e-12)
    assert s_reward == pytest.approx(p_reward, rel=1e-12)


def test_bolder_with_the_unscaled_differentiator():
    """tau = 1 (Bolder's xi = 1 - z^-1): the same feedforward as the physical basis with theta scaled by Ts^p."""
    ts = plants.BOLDER_TS
    physical = gym.make("ratff_gym/BolderMotion-v0")
    unscaled = gym.make("ratff_gym/BolderMotion-v0", basis=Rational(tau=1.0))
    assert unscaled.unwrapped.basis.time_scale == 1.0
    theta = np.array([0.0, plants.BOLDER.mass, 0.0, 0.0, *b_coefficients([0.99, *_pair(0.9, 0.05)], ts)])
    powers = np.array((1, 2, 4, 5, 1, 2, 3))
    physical.reset(seed=0)
    unscaled.reset(seed=0)
    a = physical.step(theta)
    b = unscaled.step(theta / ts**powers)
    assert b[1] == pytest.approx(a[1], rel=1e-8)
    assert rel_err(b[0]["e"], a[0]["e"]) < 1e-8
