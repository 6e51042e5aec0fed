"""Black-box baselines (CMA-ES, optuna) behind the shared agent interface."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import learners
from learners.blackbox import BlackBoxAgent
from learners.rl import theta_map_for

ENV_ID = "ratff_gym/FlexibleStage-v0"


def _costs(records):
    return [r["cost"] for r in records]


def test_cmaes_lowers_the_cost_below_feedback_only_within_200_trials():
    env = gym.make(ENV_ID, noise_std=1e-8)
    agent = BlackBoxAgent.for_env(env, seed=1)
    records = learners.run(env, agent, 200, seed=0)
    feedback = env.unwrapped.feedback_cost
    # well below feedback only and below the prior centre (a = 0: 10 kg rigid body, about 0.11 x feedback)
    assert agent.best_cost < 0.01 * feedback
    assert min(_costs(records)) == agent.best_cost
    # the best theta replays to (about) its cost: noise 1e-8 m is small against this error
    env.reset(seed=5)
    assert env.step(agent.best_theta)[4]["cost"] == pytest.approx(agent.best_cost, rel=0.05)
    assert records[-1]["generation"] > 10 and records[-1]["sigma"] > 0


def test_cmaes_is_reproducible_with_a_seed_and_reset_restarts():
    env = gym.make(ENV_ID, noise_std=1e-8)
    agent = BlackBoxAgent.for_env(env, seed=3)
    first = learners.run(env, agent, 40, seed=0)
    second = learners.run(env, agent, 40, seed=0)  # learners.run resets the agent
    assert _costs(first) == _costs(second)
    np.testing.assert_array_equal(first[17]["theta"], second[17]["theta"])
    other = learners.run(env, BlackBoxAgent.for_env(env, seed=4), 40, seed=0)
    assert _costs(other) != _costs(first)


def test_cmaes_leaves_the_global_numpy_random_state_alone():
    env = gym.make(ENV_ID)
    state = np.random.get_state()[1].copy()  # noqa: NPY002  (checking that nobody uses the legacy global)
    learners.run(env, BlackBoxAgent.for_env(env, seed=0), 20, seed=0)
    assert np.array_equal(np.random.get_state()[1], state)  # noqa: NPY002


def test_candidates_are_in_the_prior_box_and_act_is_idempotent_until_observe():
    env = gym.make(ENV_ID)
    agent = BlackBoxAgent.for_env(env, seed=0)
    m = theta_map_for(env)
    obs, _ = env.reset(seed=0)
    for _ in range(25):
        theta = agent.act(obs)
        np.testing.assert_array_equal(agent.act(obs), theta)
        assert np.all(np.abs(theta) <= m.high * (1 + 1e-12))
        next_obs, reward, term, trunc, info = env.step(theta)
        agent.observe(next_obs, reward, term, trunc, info)
        obs, _ = env.reset()
    assert agent.trials == 25
    theta, state = agent.predict(obs)
    assert state is None and theta.shape == (7,)
    assert np.all(np.isfinite(agent.mean_theta))


def test_cmaes_uses_the_rl_action_map_and_bad_options_are_refused():
    env = gym.make(ENV_ID)
    agent = BlackBoxAgent.for_env(env, mass_range=(2.0, 50.0))
    np.testing.assert_array_equal(agent.theta_map.high, theta_map_for(env, mass_range=(2.0, 50.0)).high)
    with pytest.raises(ValueError, match="method"):
        BlackBoxAgent.for_env(env, method="random")
    with pytest.raises(ValueError, match="sigma0"):
        BlackBoxAgent.for_env(env, sigma0=0.0)


def test_optuna_option_runs_and_is_reproducible():
    pytest.importorskip("optuna")
    env = gym.make(ENV_ID, noise_std=1e-8)
    agent = BlackBoxAgent.for_env(env, method="optuna", seed=2)
    first = learners.run(env, agent, 25, seed=0)
    second = learners.run(env, agent, 25, seed=0)
    assert _costs(first) == _costs(second)
    # the first trial is the prior centre a = 0, as for CMA-ES' start
    np.testing.assert_allclose(first[0]["theta"], theta_map_for(env).to_theta(np.zeros(7)))
    assert agent.best_cost < env.unwrapped.feedback_cost
