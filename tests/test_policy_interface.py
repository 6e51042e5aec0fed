"""The stable-baselines3 policy interface of every agent: ``predict`` on single and batched (VecEnv)
observations, and ``evaluate_policy`` with and without a ``Monitor``."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.wrappers import TransformReward
from learners_common import WAFER_ID, wrong_wafer_model
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

import learners
from learners.blackbox import BlackBoxAgent
from learners.rl import RLAgent, wrap_for_sb3
from ratff_gym import FreeSignal, Polynomial, Rational


def _untrained_sac(env):
    from stable_baselines3 import SAC

    model = SAC("MlpPolicy", wrap_for_sb3(gym.make(WAFER_ID, basis=env.unwrapped.basis)), seed=0, device="cpu",
                policy_kwargs={"net_arch": [8]})
    return RLAgent(model, env)


#: name: (basis, agent factory, trials of learning before the evaluation).
AGENTS = {
    "IV": (Polynomial, lambda env: learners.IVFeedforward.for_env(env), 2),
    "IV-optimal": (Polynomial, lambda env: learners.IVFeedforward.for_env(env, optimal=True), 2),
    "ILC": (Polynomial, lambda env: learners.BasisILC.for_env(env, model=wrong_wafer_model()), 2),
    "extended FIR": (lambda: Rational([1, 2], [1, 2]),
                     lambda env: learners.ExtendedFIR.for_env(env, model=wrong_wafer_model()), 2),
    "lifted ILC": (FreeSignal, lambda env: learners.LiftedILC.for_env(env, model=wrong_wafer_model()), 2),
    "CMA-ES": (Rational, lambda env: BlackBoxAgent.for_env(env, seed=0), 5),
    "optuna": (Rational, lambda env: BlackBoxAgent.for_env(env, method="optuna", seed=0), 3),
    "RL (SAC)": (Rational, _untrained_sac, 0),
}


@pytest.fixture(scope="module", params=list(AGENTS))
def agent_case(request):
    """(basis factory, agent after a few learning trials, the reward its current theta gets noise-free)."""
    if request.param == "optuna":
        pytest.importorskip("optuna")
    basis, factory, trials = AGENTS[request.param]
    env = gym.make(WAFER_ID, basis=basis(), noise_std=0.0)
    agent = factory(env)
    if trials:
        learners.run(env, agent, trials, seed=0)
    obs, _ = env.reset(seed=0)
    theta = np.asarray(agent.act(obs), dtype=float)
    reward = env.step(theta)[1]
    return basis, agent, theta, float(reward)


def _decades(reward: float) -> float:
    """The reward scale the env's docstring gives for a Monitor: -log10 of the normalised cost."""
    return -math.log10(max(-float(reward), 1e-300))


def _vec_env(basis, n_envs: int, monitor: str) -> DummyVecEnv:
    def make():
        env = gym.make(WAFER_ID, basis=basis(), noise_std=0.0)
        if monitor == "scaled monitor":
            return Monitor(TransformReward(env, _decades))
        return Monitor(env) if monitor == "monitor" else env

    return DummyVecEnv([make] * n_envs)


def test_predict_splits_a_batch_into_one_theta_per_row(agent_case):
    basis, agent, theta, _ = agent_case
    venv = _vec_env(basis, 3, monitor="plain")
    obs = venv.reset()
    assert obs["r"].shape[0] == 3
    state = object()
    actions, out_state = agent.predict(obs, state=state, episode_start=np.ones(3, bool))
    assert out_state is state
    assert actions.shape == (3, theta.size)
    for row in actions:
        np.testing.assert_array_equal(row, theta)
    single, _ = agent.predict({k: v[0] for k, v in obs.items()})
    assert single.shape == theta.shape
    np.testing.assert_array_equal(single, theta)


@pytest.mark.parametrize("monitor", ["plain", "monitor", "scaled monitor"])
def test_evaluate_policy_accepts_every_agent(agent_case, monitor):
    basis, agent, _, reward = agent_case
    rewards, lengths = evaluate_policy(agent, _vec_env(basis, 2, monitor), n_eval_episodes=4, warn=False,
                                       return_episode_rewards=True)
    assert list(lengths) == [1, 1, 1, 1]
    assert np.isfinite(reward) and reward < 0.0
    if monitor == "plain":  # SB3 keeps rewards in float32
        np.testing.assert_allclose(rewards, reward, rtol=1e-6, atol=1e-12)
    elif monitor == "monitor":  # a Monitor rounds episode returns to 6 decimals: a good learner reads -0.0
        np.testing.assert_allclose(rewards, round(reward, 6), rtol=1e-6, atol=1e-12)
    else:  # -log10 of the normalised cost survives the rounding
        np.testing.assert_allclose(rewards, round(_decades(reward), 6), rtol=1e-6, atol=1e-6)


def test_a_monitor_rounds_a_good_learners_reward_to_zero_unless_it_is_rescaled():
    """Why the env's docstring asks for a reward scale: IV after two trials reads -0.0 through a Monitor."""
    basis, factory, trials = AGENTS["IV"]
    env = gym.make(WAFER_ID, basis=basis(), noise_std=0.0)
    agent = factory(env)
    learners.run(env, agent, trials, seed=0)
    plain, _ = evaluate_policy(agent, _vec_env(basis, 1, "monitor"), n_eval_episodes=2, warn=False)
    scaled, _ = evaluate_policy(agent, _vec_env(basis, 1, "scaled monitor"), n_eval_episodes=2, warn=False)
    assert plain == 0.0
    assert scaled > 5.0  # more than five decades below the feedback-only cost
