"""RL on the iterative-tuning env: the features of the last trial (from data and priors only), the SB3
wrapper, the agent in the shared loop, and a real training smoke test with evaluate_policy."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from learners_common import reachable_private
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

import learners
from learners.iterative import PlantSequence, compare, per_trial_table
from learners.rl_features import FEATURE_BOUND, FeatureOptions, TaskFeatures, feature_names, fit_rigid_body_mass
from learners.rl_iterative import FeaturePolicyAgent, IterativeFeatures
from learners.rl_train import train
from ratff_gym import Polynomial, plants

ITERATIVE_ID = "ratff_gym/IterativeTuning-v0"
#: Stages of the random family used here: light and heavy, collocated or not, several sample times.
STAGES = (0, 4, 6, 8, 13)


def stage_env(plant_seed: int, trials: int = 4, noise_std: float = 1e-8, **kwargs) -> gym.Env:
    return gym.make(ITERATIVE_ID, stage="random", plant_seed=plant_seed, trials=trials, noise_std=noise_std,
                    disable_env_checker=True, **kwargs)


def _feedback_trial(env, seed=0):
    obs, _ = env.reset(seed=seed)
    obs, *_ = env.step(np.zeros(env.unwrapped.basis.n_params))
    return obs


# ---------------------------------------------------------------------------------------------- features
@pytest.mark.parametrize("plant_seed", STAGES)
def test_rigid_body_mass_fitted_from_the_feedback_trial_across_the_family(plant_seed):
    """From 0.5 kg to 131 kg, with modes in phase or not and noise 1e-8 m: within 2 % of the true total
    mass (read here from the stage's description to check; the fit sees e, y and the controller only)."""
    env = stage_env(plant_seed)
    obs = _feedback_trial(env)
    u = env.unwrapped
    mass = fit_rigid_body_mass(u.controller, u.Ts, obs["e"], obs["y"])
    assert mass == pytest.approx(plants.random_stage(plant_seed).modal.mass, rel=0.02)


def test_mass_fit_refuses_data_without_motion():
    env = stage_env(0)
    u = env.unwrapped
    with pytest.raises(ValueError, match="positive rigid-body mass"):
        fit_rigid_body_mass(u.controller, u.Ts, np.zeros(u.N), np.zeros(u.N))


@pytest.mark.parametrize("plant_seed", STAGES)
def test_features_are_bounded_scale_free_and_the_gauss_newton_step_improves(plant_seed):
    """Stages whose feedback-only costs span five decades give features of the same size; the prior
    model's step (the ``gn`` features) lowers the cost below the fitted rigid body's within three steps."""
    env = stage_env(plant_seed, trials=5)
    obs = _feedback_trial(env)
    task = TaskFeatures.for_env(env)
    task.start(obs["r"], obs["e"], obs["y"])
    names = feature_names(task.n)
    costs = []
    for _ in range(4):
        f = task.features()
        assert f.dtype == np.float32 and f.shape == (len(names),) and np.all(np.abs(f) <= FEATURE_BOUND)
        assert np.all(np.abs(f[1 : 1 + task.n]) <= 1 + 1e-6)  # cosines
        obs, reward, *_ , info = env.step(task.theta_of(task.gauss_newton_action()))
        task.observe(obs["e"])
        costs.append(info["normalized_cost"])
    # the level feature is the measured cost ratio on the log scale of the docstring
    assert task.features()[0] == pytest.approx(np.log10(task.ratio) / 4, abs=1e-6)
    assert min(costs) < 1e-3


def test_scaling_the_error_scales_only_the_level():
    """The shape features are invariant to the size of e: only ``level`` (and the gn step, through the
    step size) sees it."""
    env = stage_env(6)
    obs = _feedback_trial(env)
    task = TaskFeatures.for_env(env)
    task.start(obs["r"], obs["e"], obs["y"])
    base = task.features().copy()
    task._set_error(task.e * 1e-3)
    scaled = task.features()
    names = feature_names(task.n)
    same = [i for i, n in enumerate(names) if n.split("_")[0] in ("cos", "window", "band", "u", "trial")]
    np.testing.assert_allclose(scaled[same], base[same], atol=1e-5)
    assert scaled[0] == pytest.approx(base[0] - 6 / 4, abs=1e-5)


def test_bad_feature_options_are_refused():
    with pytest.raises(ValueError, match="step_scale"):
        FeatureOptions(step_scale=0.0)
    with pytest.raises(ValueError, match="mass_factor"):
        FeatureOptions(mass_factor=0.5)
    with pytest.raises(ValueError, match="unknown iterative feature options"):
        FeatureOptions.from_dict({"mass_range": [1, 2]})
    with pytest.raises(ValueError, match="n_bands"):
        FeatureOptions(n_bands=0)


# ---------------------------------------------------------------------------------------------- wrapper
def test_wrapper_passes_sb3_check_env_and_hides_the_feedback_trial():
    env = IterativeFeatures(stage_env(8, trials=3))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env, warn=True)
    features, info = env.reset(seed=1)
    assert env.observation_space.contains(features) and "feedback_trial" in info
    assert info["feedback_trial"]["trial"] == 0 and info["feedback_trial"]["normalized_cost"] == pytest.approx(1, 1e-3)
    steps = 0
    truncated = False
    while not truncated:
        features, reward, terminated, truncated, info = env.step(np.zeros(7, dtype=np.float32))
        steps += 1
        assert reward == pytest.approx(-np.log10(info["normalized_cost"]), rel=1e-9)
    assert steps == 2 and not terminated


def test_wrapper_refuses_the_one_trial_env_and_single_trial_tasks():
    with pytest.raises(ValueError, match="IterativeTuning"):
        IterativeFeatures(gym.make("ratff_gym/FlexibleStage-v0"))
    with pytest.raises(ValueError, match="at least 2 trials"):
        IterativeFeatures(stage_env(0, trials=1))


# ---------------------------------------------------------------------------------------------- agent
def test_agent_in_the_loop_matches_the_wrapper_and_holds_no_private_object():
    """The same deterministic rule through the wrapper and as an agent on the raw env gives the same
    trials; the agent keeps no reference to the env's simulator."""
    env = stage_env(4, trials=4)
    agent = FeaturePolicyAgent.gauss_newton(env)
    records = learners.iterative.run_episodes(env, agent, episodes=1, seed=3)
    assert reachable_private(agent, env.unwrapped.stage_env) == []  # the simulator lives in the stage env
    wrapped = IterativeFeatures(stage_env(4, trials=4))
    wrapped.reset(seed=3)
    costs = [records[0]["cost"]]
    done = False
    while not done:
        _, _, terminated, truncated, info = wrapped.step(wrapped.task.gauss_newton_action())
        costs.append(info["cost"])
        done = terminated or truncated
    np.testing.assert_allclose(costs, [r["cost"] for r in records], rtol=1e-9)


def test_agent_needs_the_first_trial_and_the_iterative_env():
    env = stage_env(0, trials=3)
    agent = FeaturePolicyAgent.rigid_body(env)
    obs, _ = env.reset(seed=0)
    with pytest.raises(ValueError, match="first trial"):
        agent.predict({**obs, "trial": np.array([2.0])})
    with pytest.raises(ValueError, match="IterativeTuning"):
        FeaturePolicyAgent.rigid_body(gym.make("ratff_gym/FlexibleStage-v0"))


def test_plant_sequence_and_compare_rebuild_agents_per_stage():
    """Each task a new stage, visited in order, the agents rebuilt for it: IV and the feature rule both
    improve on feedback only on every stage."""
    def make_env():
        return PlantSequence(gym.make(ITERATIVE_ID, stage="random", trials=2, noise_std=1e-8,
                                      disable_env_checker=True), [6, 0])

    agents = {"IV": learners.IVFeedforward.for_env, "GN": FeaturePolicyAgent.gauss_newton}
    results = compare(make_env, agents, episodes=2, seed=0, rebuild=True)
    for records in results.values():
        assert [r["plant_seed"] for r in records] == [6, 6, 0, 0]
        assert all(r["normalized_cost"] < 1e-2 for r in records if r["trial"] == 1)
    rows = per_trial_table(results)
    assert {r["learner"] for r in rows} == {"IV", "GN"}


# ---------------------------------------------------------------------------------------------- training
def test_sac_smoke_training_on_the_iterative_env_then_evaluate_policy(tmp_path):
    """A real SAC run of 60 trials through train-rl's --env iterative (one stage, to keep it short), then
    SB3's evaluate_policy of the model on the wrapped env and of the agent on the raw env, with and without
    a Monitor: the log reward survives the Monitor's rounding."""
    one_stage = {"plant_seeds": None, "plant_seed": 8, "trials": 4}
    result = train("sac", 60, tmp_path / "sac", env_id="iterative", env_kwargs=one_stage,
                   overrides={"learning_starts": 30, "batch_size": 32, "policy_kwargs": {"net_arch": [32, 32]}},
                   eval_every=60, checkpoint_every=30, progress=False, tensorboard=False)
    assert result.trials == 60 and (tmp_path / "sac" / "model.zip").exists()
    model = result.model
    assert model.ratff_wrapper == FeatureOptions().to_dict()

    def wrapped():
        return IterativeFeatures(stage_env(8, trials=4))

    for monitor in (False, True):
        vec = DummyVecEnv([lambda m=monitor: Monitor(wrapped()) if m else wrapped()])
        mean, _ = evaluate_policy(model, vec, n_eval_episodes=1, warn=False)
        assert np.isfinite(mean) and mean != 0.0
        raw = DummyVecEnv([lambda m=monitor: Monitor(stage_env(8, trials=4)) if m else stage_env(8, trials=4)])
        agent = FeaturePolicyAgent.load(tmp_path / "sac" / "model.zip", raw.envs[0])
        mean_raw, _ = evaluate_policy(agent, raw, n_eval_episodes=1, warn=False)
        assert np.isfinite(mean_raw) and mean_raw > 0.5  # above feedback only (return 0): 1 + 3 trials
    with pytest.raises(ValueError, match="--env iterative"):
        FeaturePolicyAgent.from_model(model, gym.make(ITERATIVE_ID, basis=Polynomial(),
                                                      disable_env_checker=True))
