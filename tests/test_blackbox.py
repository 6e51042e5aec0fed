"""Black-box baselines (CMA-ES, optuna) behind the shared agent interface."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import learners
import ratff_gym
from learners.blackbox import COORDINATES, BlackBoxAgent
from learners.coordinates import SearchCoordinates
from learners.rl import theta_map_for

ENV_ID = ratff_gym.ENV_ID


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


@pytest.mark.parametrize("coordinates", COORDINATES)
def test_candidates_are_in_the_prior_box_and_act_is_idempotent_until_observe(coordinates):
    env = gym.make(ENV_ID)
    agent = BlackBoxAgent.for_env(env, seed=0, coordinates=coordinates)
    m = theta_map_for(env)
    lower, upper = SearchCoordinates.for_env(env).bounds
    obs, _ = env.reset(seed=0)
    for _ in range(25):
        theta = agent.act(obs)
        np.testing.assert_array_equal(agent.act(obs), theta)
        if coordinates == "action":
            assert np.all(np.abs(theta) <= m.high * (1 + 1e-12))
        else:
            u = agent.theta_map.to_coordinates(theta)
            assert np.all(u >= lower - 1e-9) and np.all(u <= upper + 1e-9)
        next_obs, reward, term, trunc, info = env.step(theta)
        agent.observe(next_obs, reward, term, trunc, info)
        obs, _ = env.reset()
    assert agent.trials == 25
    theta, state = agent.predict(obs)
    assert state is None and theta.shape == (7,)
    assert np.all(np.isfinite(agent.mean_theta))


def test_cmaes_uses_the_physical_coordinates_or_the_rl_action_map_and_bad_options_are_refused():
    env = gym.make(ENV_ID)
    agent = BlackBoxAgent.for_env(env, mass_range=(2.0, 50.0), coordinates="action")
    np.testing.assert_array_equal(agent.theta_map.high, theta_map_for(env, mass_range=(2.0, 50.0)).high)
    physical = BlackBoxAgent.for_env(env, mass_range=(2.0, 50.0))
    assert isinstance(physical.theta_map, SearchCoordinates) and physical.theta_map.mass_range == (2.0, 50.0)
    np.testing.assert_allclose(physical.mean_theta[1], 10.0, rtol=1e-12)  # starts at the prior's geometric mean
    with pytest.raises(ValueError, match="method"):
        BlackBoxAgent.for_env(env, method="random")
    with pytest.raises(ValueError, match="sigma0"):
        BlackBoxAgent.for_env(env, sigma0=0.0)
    with pytest.raises(ValueError, match="sigma0"):
        BlackBoxAgent.for_env(env, sigma0=3.0, coordinates="action")
    with pytest.raises(ValueError, match="coordinates"):
        BlackBoxAgent.for_env(env, coordinates="raw")


def test_observe_refuses_a_theta_of_the_wrong_length_or_with_nan():
    """Issue 13: what the agent is told must be the theta of its own basis."""
    env = gym.make(ENV_ID)
    agent = BlackBoxAgent.for_env(env, seed=0)
    obs, _ = env.reset(seed=0)
    next_obs, reward, term, trunc, info = env.step(agent.act(obs))
    for bad, match in ((info["theta"][:5], "has 5 entries but this agent searches 7"),
                       (np.r_[info["theta"][:6], np.nan], "NaN or inf")):
        with pytest.raises(ValueError, match=match):
            agent.observe(next_obs, reward, term, trunc, {**info, "theta": bad})
    assert agent.trials == 0  # nothing was recorded
    with pytest.raises(ValueError, match="cost is NaN"):
        agent.observe(next_obs, reward, term, trunc, {**info, "cost": float("nan")})
    agent.observe(next_obs, reward, term, trunc, info)  # the agent is still usable
    assert agent.trials == 1 and agent.best_cost == info["cost"]


def test_optuna_option_runs_and_is_reproducible():
    pytest.importorskip("optuna")
    env = gym.make(ENV_ID, noise_std=1e-8)
    agent = BlackBoxAgent.for_env(env, method="optuna", seed=2)
    first = learners.run(env, agent, 25, seed=0)
    second = learners.run(env, agent, 25, seed=0)
    assert _costs(first) == _costs(second)
    # the first trial is the prior centre x = 0, as for CMA-ES' start
    np.testing.assert_allclose(first[0]["theta"], agent.theta_map.to_theta(np.zeros(7)))
    assert agent.best_cost < env.unwrapped.feedback_cost


def test_lq_cmaes_reaches_3x_iv_within_400_trials_on_the_default_stage():
    """Issue 11's target: the best of 400 trials (noise 1e-8 m) within 3x IV's converged cost, noise-free."""
    noisy = gym.make(ENV_ID, noise_std=1e-8)
    clean = gym.make(ENV_ID, noise_std=0.0)

    def clean_cost(theta):
        clean.reset(seed=0)
        return clean.step(theta)[4]["cost"]

    iv = learners.run(noisy, learners.IVFeedforward.for_env(noisy), 20, seed=0)
    agent = BlackBoxAgent.for_env(noisy, seed=0)
    records = learners.run(noisy, agent, 400, seed=0)
    best = records[int(np.argmin(_costs(records)))]["theta"]
    assert clean_cost(best) < 3.0 * clean_cost(iv[-1]["theta"])


def test_plain_cmaes_is_the_former_search_and_lq_cmaes_needs_fewer_trials():
    env = gym.make(ENV_ID, noise_std=1e-8)
    plain = BlackBoxAgent.for_env(env, seed=0, surrogate=False)
    lq = BlackBoxAgent.for_env(env, seed=0)
    learners.run(env, plain, 300, seed=0)
    learners.run(env, lq, 300, seed=0)
    assert plain.last_update["objective"] < 0  # log10 of the normalised cost
    assert lq.best_cost < 1e-2 * plain.best_cost


def test_the_search_thread_ends_on_reset_and_when_the_agent_is_dropped():
    import gc
    import threading
    import time

    def searching() -> set:  # by identity: a thread of an earlier test may end at any time meanwhile
        return {t for t in threading.enumerate() if t.name == "cma-es search" and t.is_alive()}

    env = gym.make(ENV_ID)
    before = searching()
    agent = BlackBoxAgent.for_env(env, seed=0)
    learners.run(env, agent, 3, seed=0)
    assert searching() - before  # the agent's search runs in a thread of its own, waiting for trials
    for _ in range(3):
        agent.reset()
    del agent
    gc.collect()
    deadline = time.monotonic() + 30.0  # they end as soon as they read the stop; a loaded machine may
    while searching() - before and time.monotonic() < deadline:  # take more than a second to run them
        time.sleep(0.01)
    assert not searching() - before


@pytest.mark.filterwarnings("ignore:float:UserWarning")  # cma on popsize 0, before it fails
def test_an_error_inside_the_search_reaches_the_caller():
    env = gym.make(ENV_ID)
    agent = BlackBoxAgent.for_env(env, seed=0, cma_options={"popsize": 0})
    obs, _ = env.reset(seed=0)
    with pytest.raises(RuntimeError, match="CMA-ES search failed"):
        agent.act(obs)


@pytest.mark.parametrize("surrogate", [True, False])
def test_a_pickled_agent_mid_search_continues_with_the_same_candidates(surrogate):
    import pickle

    env = gym.make(ENV_ID, noise_std=1e-8)
    agent = BlackBoxAgent.for_env(env, seed=2, surrogate=surrogate, popsize=4)

    def trials(agent, n, seed):
        thetas = []
        obs, _ = env.reset(seed=seed)
        for _ in range(n):
            theta = agent.act(obs)
            obs, reward, terminated, truncated, info = env.step(theta)
            agent.observe(obs, reward, terminated, truncated, info)
            thetas.append(theta)
            obs, _ = env.reset()
        return np.array(thetas)

    trials(agent, 23, seed=0)  # part-way through a generation of plain CMA-ES (4 candidates each)
    copy = pickle.loads(pickle.dumps(agent))
    assert copy.trials == agent.trials == 23 and copy.best_cost == agent.best_cost
    assert copy._search is not agent._search
    np.testing.assert_array_equal(copy.mean_theta, agent.mean_theta)
    np.testing.assert_array_equal(trials(copy, 12, seed=7), trials(agent, 12, seed=7))
