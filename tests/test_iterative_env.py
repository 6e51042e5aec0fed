"""The iterative-tuning env (one episode = one task of K trials) and the loop that runs every learner in it."""

from __future__ import annotations

import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from learners_common import wrong_wafer_model
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

import learners
import ratff_gym
from learners.blackbox import BlackBoxAgent
from learners.iterative import compare, per_trial_table, run_episodes
from ratff_gym import FlexibleStageEnv, IterativeTuningEnv, Polynomial
from ratff_gym.iterative_env import log_cost_reward

ITERATIVE_ID = "ratff_gym/IterativeTuning-v0"
WAFER_ID = ratff_gym.ENV_ID


def make(trials: int = 4, **kwargs) -> gym.Env:
    return gym.make(ITERATIVE_ID, trials=trials, **kwargs)


def _rollout(env, seed, thetas):
    obs, info = env.reset(seed=seed)
    out = [obs]
    for theta in thetas:
        obs, reward, terminated, truncated, info = env.step(theta)
        out.append((obs, reward, terminated, truncated, info["cost"]))
    return out


# ---------------------------------------------------------------------------------------------- contract
@pytest.mark.parametrize("kwargs", [{}, {"basis": Polynomial(), "noise_std": 1e-8, "reference": "random"}],
                         ids=["default", "noisy-random"])
def test_gymnasium_and_sb3_checkers_are_clean(kwargs):
    env = make(**kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # advice only: the action Box holds physical parameter ranges; an RL wrapper normalises it later
        warnings.filterwarnings("ignore", message=".*symmetric and normalized space")
        check_env(env.unwrapped)
    sb3_check_env(make(**kwargs).unwrapped, warn=False)


def test_registered_and_observation_is_what_iv_knows_before_choosing():
    assert ITERATIVE_ID in gym.registry and ITERATIVE_ID in ratff_gym.ITERATIVE_ENV_IDS
    env = make(trials=3, basis=Polynomial(), noise_std=1e-8)
    obs, info = env.reset(seed=0)
    space = env.observation_space
    assert set(obs) == {"r", "e", "y", "theta", "trial"} and space.contains(obs)
    assert np.all(obs["e"] == 0) and np.all(obs["y"] == 0) and np.all(obs["theta"] == 0) and obs["trial"][0] == 0
    np.testing.assert_array_equal(obs["r"], env.unwrapped.reference)
    assert info["feedback_cost"] == env.unwrapped.feedback_cost and info["plant_seed"] is None
    thetas = [np.array([0.0, 15.0, 0, 0, 0]), np.array([0.0, 14.9, 0, 0, 0]), np.zeros(5)]
    for k, theta in enumerate(thetas):
        obs, reward, terminated, truncated, info = env.step(theta)
        assert space.contains(obs)
        assert obs["trial"][0] == k + 1 and info["trial"] == k
        np.testing.assert_array_equal(obs["theta"], theta)
        np.testing.assert_allclose(obs["e"], obs["r"] - obs["y"], rtol=0, atol=1e-12)
        assert info["cost"] == pytest.approx(float(np.sum(obs["e"] ** 2)), rel=1e-12)
        assert isinstance(reward, float) and reward == pytest.approx(-np.log10(info["normalized_cost"]), rel=1e-12)
        assert info["raw_reward"] == pytest.approx(-info["normalized_cost"], rel=1e-12)
        assert terminated is False and truncated is (k == 2)
    with pytest.raises(RuntimeError, match="reset"):
        env.unwrapped.step(np.zeros(5))
    env.reset()
    assert env.unwrapped.step(np.zeros(5))[1] == pytest.approx(0.0, abs=1e-6)  # feedback only (noise 1e-8): ~0


def test_reward_scale_is_clipped_and_diverged_trials_get_the_worst_reward():
    assert log_cost_reward(1.0) == 0.0
    assert log_cost_reward(1e-9) == pytest.approx(9.0)
    assert log_cost_reward(1e-30) == 12.0 and log_cost_reward(1e9) == -3.0
    assert log_cost_reward(np.inf) == -3.0 and log_cost_reward(1e-5, diverged=True) == -3.0


def test_bad_arguments_and_reset_options_are_refused_and_the_env_stays_usable():
    for bad in (0, 2.5, "3", True):
        with pytest.raises(ValueError, match="trials"):
            IterativeTuningEnv(trials=bad)
    for bad in (5, [], [1, -2], [1.5], range(-3, 2)):
        with pytest.raises(ValueError, match="plant_seed"):
            IterativeTuningEnv(plant_seeds=bad)
    env = IterativeTuningEnv(trials=2, basis=Polynomial())
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"seed": 3})
    with pytest.raises(ValueError, match="basis"):
        IterativeTuningEnv(basis="rational")
    env.reset(seed=0)
    assert np.isfinite(env.step(np.zeros(5))[1])


def test_same_seed_gives_the_same_episode_and_pickle_round_trip_continues_it():
    thetas = [np.array([0.0, 15.0, 0, 0, 0]) * s for s in (1.0, 0.99, 1.01)]
    kwargs = {"basis": Polynomial(), "noise_std": 1e-7, "reference": "random"}
    a = _rollout(make(trials=3, **kwargs), 7, thetas)
    b = _rollout(make(trials=3, **kwargs), 7, thetas)
    for x, y in zip(a[1:], b[1:], strict=True):
        np.testing.assert_array_equal(x[0]["e"], y[0]["e"])
        assert x[1:] == y[1:]
    c = _rollout(make(trials=3, **kwargs), 8, thetas)
    assert c[1][4] != a[1][4]
    env = make(trials=3, **kwargs).unwrapped
    env.reset(seed=3)
    env.step(thetas[0])
    clone = pickle.loads(pickle.dumps(env))
    for theta in thetas[1:]:
        o1, r1, _, t1, i1 = env.step(theta)
        o2, r2, _, t2, i2 = clone.step(theta)
        np.testing.assert_array_equal(o1["e"], o2["e"])
        assert (r1, t1, i1["cost"]) == (r2, t2, i2["cost"])


def test_reference_option_and_random_tasks_keep_one_task_per_episode():
    env = make(trials=3, basis=Polynomial(), reference="random")
    obs, _ = env.reset(seed=1)
    r = obs["r"].copy()
    for _ in range(3):
        obs = env.step(np.zeros(5))[0]
        np.testing.assert_array_equal(obs["r"], r)  # the task stays for the whole episode
    assert not np.array_equal(env.reset()[0]["r"], r)  # the next episode is a new task
    obs, _ = env.reset(options={"reference": r})
    np.testing.assert_array_equal(obs["r"], r)


# ---------------------------------------------------------------------------------------------- plant seeds
def _stage_env_takes_plant_seeds() -> bool:
    try:
        FlexibleStageEnv(stage="random").reset(options={"plant_seed": 3})
    except ValueError:
        return False
    return True


def test_plant_seeds_that_the_stage_env_refuses_give_a_clear_error():
    inner = FlexibleStageEnv()
    try:
        inner.reset(options={"plant_seed": 3})
    except ValueError:
        pass
    else:
        pytest.skip("the default stage accepts plant_seed")
    env = IterativeTuningEnv(trials=2, plant_seeds=range(10))
    with pytest.raises(ValueError, match=r"plant_seed=\d.*stage='random'"):
        env.reset(seed=0)
    with pytest.raises(ValueError, match="plant_seed=4"):
        IterativeTuningEnv(trials=2).reset(options={"plant_seed": 4})


@pytest.mark.skipif(not _stage_env_takes_plant_seeds(), reason="FlexibleStageEnv has no random stage family yet")
def test_plant_seeds_draw_a_stage_of_the_random_family_at_each_reset():
    env = IterativeTuningEnv(trials=2, stage="random", plant_seeds=range(1000), basis=Polynomial())
    seeds, costs = [], []
    env.reset(seed=0)
    for _ in range(4):
        _, info = env.reset()
        seeds.append(info["plant_seed"])
        costs.append(info["feedback_cost"])
    assert all(0 <= k < 1000 for k in seeds) and len(set(seeds)) > 1
    for k, cost in zip(seeds, costs, strict=True):  # the stage is the one of its seed
        assert env.reset(options={"plant_seed": k})[1]["feedback_cost"] == cost
    again = IterativeTuningEnv(trials=2, stage="random", plant_seeds=range(1000), basis=Polynomial())
    again.reset(seed=0)
    assert [again.reset()[1]["plant_seed"] for _ in range(4)] == seeds


# ---------------------------------------------------------------------------------------------- vector envs
def test_make_vec_rows_reproduce_the_single_env_with_seed_plus_row():
    kwargs = {"trials": 2, "basis": Polynomial(), "noise_std": 1e-7, "reference": "random"}
    venv = gym.make_vec(ITERATIVE_ID, num_envs=3, **kwargs)
    obs, _ = venv.reset(seed=10)
    theta = np.array([0.0, 15.0, 0, 0, 0])
    out = [venv.step(np.tile(theta * s, (3, 1))) for s in (1.0, 0.99)]
    assert out[1][3].all() and not out[0][3].any()
    for i in range(3):
        single = make(**kwargs)
        o, _ = single.reset(seed=10 + i)
        np.testing.assert_array_equal(obs["r"][i], o["r"])
        for s, (vobs, vrew, _, _, _) in zip((1.0, 0.99), out, strict=True):
            o, rew, *_ = single.step(theta * s)
            np.testing.assert_array_equal(vobs["e"][i], o["e"])
            assert vrew[i] == rew
    venv.close()


# ---------------------------------------------------------------------------------------------- every learner
def test_iv_in_the_iterative_env_gives_the_per_trial_costs_of_learners_run():
    trials, seed = 5, 3
    single = gym.make(WAFER_ID, basis=Polynomial(), noise_std=1e-8)
    reference = learners.run(single, learners.IVFeedforward.for_env(single), trials, seed=seed)
    env = make(trials=trials, basis=Polynomial(), noise_std=1e-8)
    records = run_episodes(env, learners.IVFeedforward.for_env(env), 1, seed=seed)
    assert [r["trial"] for r in records] == list(range(trials))
    assert [r["cost"] for r in records] == [r["cost"] for r in reference]
    for a, b in zip(records, reference, strict=True):
        np.testing.assert_array_equal(a["theta"], b["theta"])
    assert records[-1]["normalized_cost"] < 1e-5  # IV learned
    assert records[-1]["reward"] == pytest.approx(-np.log10(records[-1]["normalized_cost"]))


def test_compare_runs_every_learner_on_the_same_tasks_and_tabulates_per_trial():
    def make_env():
        return make(trials=3, basis=Polynomial(), noise_std=1e-8, reference="random")

    agents = {
        "IV": learners.IVFeedforward.for_env,
        "ILC": lambda env: learners.BasisILC.for_env(env, model=wrong_wafer_model()),
        "CMA-ES": lambda env: BlackBoxAgent.for_env(env, seed=0),
    }
    results = compare(make_env, agents, episodes=2, seed=5, oracle=True)
    theta0 = {name: [r["theta"] for r in recs if r["trial"] == 0] for name, recs in results.items()}
    np.testing.assert_array_equal(theta0["IV"][0], np.zeros(5))
    costs = {name: [r["cost"] for r in recs] for name, recs in results.items()}
    assert costs["IV"][0] == costs["ILC"][0] and costs["IV"][3] == costs["ILC"][3]  # same task and noise
    assert results["IV"][0]["oracle_cost"] != results["IV"][3]["oracle_cost"]  # two different tasks
    table = per_trial_table(results)
    assert len(table) == 3 * 3
    iv_last = next(row for row in table if row["learner"] == "IV" and row["trial"] == 2)
    assert iv_last["episodes"] == 2 and 1.0 <= iv_last["median_vs_oracle"] <= iv_last["worst_vs_oracle"] < 10
    assert iv_last["worst_normalized_cost"] < 1e-5


def test_evaluate_policy_with_a_monitor_keeps_the_iterative_return_visible():
    """A trained IV theta evaluated through SB3: the -log10 reward survives the Monitor's rounding."""
    single = gym.make(WAFER_ID, basis=Polynomial())
    agent = learners.IVFeedforward.for_env(single)
    learners.run(single, agent, 3, seed=0)
    venv = DummyVecEnv([lambda: Monitor(make(trials=2, basis=Polynomial()))] * 2)
    returns, lengths = evaluate_policy(agent, venv, n_eval_episodes=2, warn=False, return_episode_rewards=True)
    assert list(lengths) == [2, 2]
    assert all(ret > 2 * 6.0 for ret in returns)  # two trials of ~8 decades below feedback only


def test_any_plant_and_controller_the_stage_env_accepts_work_here():
    plant = ratff_gym.plants.WAFER.perturbed(mass=1.2, stiffness=0.8).plant()
    env = IterativeTuningEnv(trials=2, plant=plant, controller=ratff_gym.plants.wafer_stage_controller(),
                             basis=Polynomial())
    default = IterativeTuningEnv(trials=2, basis=Polynomial())
    _, info = env.reset(seed=0)
    assert info["feedback_cost"] != default.reset(seed=0)[1]["feedback_cost"]
    assert env.unwrapped.stage_env.stage == "custom" and env.controller is env.stage_env.controller
    assert np.isfinite(env.step(np.array([0.0, 18.0, 0, 0, 0]))[1])
