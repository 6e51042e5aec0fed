"""The RL baseline: SB3 wrappers, the physical-prior action map, training (smoke, reproducibility, resume),
RLAgent in the comparison loop, and the train-rl command."""

from __future__ import annotations

import argparse
import csv
import shutil
import tempfile
import warnings

import gymnasium as gym
import numpy as np
import pytest

import learners
import ratff_gym
from learners.rl import (
    LogCostReward,
    ObservationFeatures,
    RLAgent,
    ThetaMap,
    detect_algo,
    theta_map_for,
    wrap_for_sb3,
)
from learners.rl_train import add_arguments, default_args, latest_checkpoint, load_hyperparams, read_csv, run, train
from ratff_gym import FreeSignal, Polynomial

ENV_ID = ratff_gym.ENV_ID
#: The packaged SAC hyperparameters with fewer random trials at the start, so a few hundred trials learn.
SMOKE = {"learning_starts": 100}


def _trial_costs(path):
    return [r["cost"] for r in read_csv(path)]


@pytest.fixture(scope="module")
def sac_run(tmp_path_factory):
    """300 SAC trials (seed 0) with checkpoints every 150 trials, shared by several tests."""
    out = tmp_path_factory.mktemp("sac")
    result = train("sac", 300, out, seed=0, overrides=SMOKE, checkpoint_every=150, eval_every=100, progress=False,
                   tensorboard=False)
    return result


# ---------------------------------------------------------------------------------------------- wrappers
def test_wrapped_env_passes_sb3_check_env_with_warnings_as_errors():
    from stable_baselines3.common.env_checker import check_env

    env = gym.make(ENV_ID)
    wrapped = wrap_for_sb3(env)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(wrapped, warn=True)
    assert wrapped.action_space.dtype == np.float32
    assert np.all(wrapped.action_space.low == -1) and np.all(wrapped.action_space.high == 1)
    assert wrapped.observation_space.dtype == np.float32


def test_raw_env_unchanged_and_still_passes_gymnasium_check_env():
    from gymnasium.utils.env_checker import check_env

    env = gym.make(ENV_ID)
    spaces_before = (env.action_space, env.observation_space)
    wrapped = wrap_for_sb3(env)
    wrapped.reset(seed=0)
    wrapped.step(wrapped.action_space.sample())
    assert (env.action_space, env.observation_space) == spaces_before
    assert env.action_space.dtype == np.float64
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the env's own checker warnings are tested in test_env.py
        check_env(env.unwrapped, skip_render_check=True)


def test_reward_is_minus_log10_normalized_cost_and_raw_cost_is_kept():
    env = gym.make(ENV_ID)
    wrapped = wrap_for_sb3(env)
    wrapped.reset(seed=0)
    a = np.zeros(wrapped.action_space.shape, dtype=np.float32)
    _, reward, terminated, truncated, info = wrapped.step(a)
    assert type(reward) is float and terminated is True and truncated is False
    assert reward == pytest.approx(-np.log10(info["normalized_cost"]))
    assert info["raw_reward"] == pytest.approx(-info["normalized_cost"])
    # the same theta on the raw env gives the same raw cost
    env2 = gym.make(ENV_ID)
    env2.reset(seed=0)
    theta = theta_map_for(env2).to_theta(a)
    assert env2.step(theta)[4]["cost"] == pytest.approx(info["cost"], rel=1e-12)
    # bounded: divergence and extreme ratios are clipped
    transform = LogCostReward(env).transform
    assert transform({"normalized_cost": np.inf, "diverged": True}) == -3.0
    assert transform({"normalized_cost": 1e-30}) == 12.0


def test_features_describe_the_task_at_reset_and_the_outcome_after_the_step():
    env = gym.make(ENV_ID)
    wrapped = wrap_for_sb3(env)
    obs0, _ = wrapped.reset(seed=0)
    assert obs0.dtype == np.float32 and obs0.shape == wrapped.observation_space.shape
    assert wrapped.observation_space.contains(obs0)
    feats = ObservationFeatures(env.unwrapped.Ts)
    assert np.all(obs0[5:-1] == -3.0) and obs0[-1] == 0.0  # nothing measured yet
    obs1, *_ = wrapped.step(np.zeros(7, dtype=np.float32))
    assert np.array_equal(obs1[:5], obs0[:5]) and obs1[-1] == 1.0
    assert np.any(obs1[5:-1] > -3.0)
    raw, _ = env.reset(seed=0)
    np.testing.assert_array_equal(feats(raw), obs0)


# ---------------------------------------------------------------------------------------------- action map
def test_theta_map_round_trips_and_respects_the_prior_bounds():
    env = gym.make(ENV_ID)
    m = theta_map_for(env)
    rng = np.random.default_rng(0)
    for _ in range(200):
        a = rng.uniform(-1, 1, m.n_params)
        theta = m.to_theta(a)
        np.testing.assert_allclose(m.to_action(theta), a, atol=1e-12)
        assert np.all(np.abs(theta) <= m.high * (1 + 1e-12))
    mass = m.names.index("a2")
    assert m.positive[mass] and m.positive.sum() == 1
    assert m.to_theta(-np.ones(7))[mass] == pytest.approx(1.0)  # lightest prior mass (kg)
    assert m.to_theta(np.ones(7))[mass] == pytest.approx(100.0)
    centre = m.to_theta(np.zeros(7))
    assert centre[mass] == pytest.approx(10.0) and np.all(np.delete(centre, mass) == 0)
    # out-of-range actions are clipped; theta outside the priors maps to the boundary
    np.testing.assert_array_equal(m.to_theta(5 * np.ones(7)), m.to_theta(np.ones(7)))
    np.testing.assert_array_equal(m.to_action(-10 * m.high), -np.ones(7))
    # monotone in every coordinate
    grid = np.linspace(-1, 1, 101)
    for i in range(7):
        vals = [m.to_theta(np.eye(7)[i] * g)[i] for g in grid]
        assert np.all(np.diff(vals) > 0)


def test_theta_map_comes_from_priors_only():
    """Same basis and Ts, different plants (and wider priors): the map depends on the priors, not the plant."""
    wafer = theta_map_for(gym.make(ENV_ID))
    noncollocated = theta_map_for(gym.make("ratff_gym/NoncollocatedStage-v0"))
    np.testing.assert_array_equal(wafer.low, noncollocated.low)
    np.testing.assert_array_equal(wafer.high, noncollocated.high)
    wide = theta_map_for(gym.make(ENV_ID), mass_range=(1.0, 1000.0), resonance_range_hz=(10.0, 1000.0))
    assert np.all(wide.high >= wafer.high)
    symmetric = theta_map_for(gym.make(ENV_ID), positive_mass=False)
    np.testing.assert_array_equal(symmetric.to_theta(np.zeros(7)), np.zeros(7))  # a = 0 is feedback only


def test_theta_map_for_polynomial_basis_and_refuses_free_signal():
    env = gym.make(ENV_ID, basis=Polynomial())
    m = theta_map_for(env)
    assert m.n_params == 5 and m.names[1] == "a2" and m.positive[1]
    free = gym.make(ENV_ID, basis=FreeSignal())
    with pytest.raises(ValueError, match="Rational or Polynomial"):
        ThetaMap.for_basis(free.unwrapped.basis)


# ---------------------------------------------------------------------------------------------- training
def test_smoke_train_save_load_and_run_through_the_comparison_loop(sac_run):
    out = sac_run.out
    assert sac_run.trials == 300
    assert len(read_csv(out / "trials.csv")) == 300
    assert (out / "model.zip").exists() and (out / "best_model.zip").exists()
    assert read_csv(out / "eval.csv")[-1]["trials"] == 300
    assert detect_algo(out / "model.zip") == "sac"
    env = gym.make(ENV_ID)
    agent = RLAgent.load(out / "model.zip", env)
    records = learners.run(env, agent, 3, seed=1)
    feedback = env.unwrapped.feedback_cost
    assert all(r["cost"] < feedback for r in records), [r["normalized_cost"] for r in records]
    # the theta is the policy's mean through the training map; deterministic from trial to trial
    np.testing.assert_array_equal(records[0]["theta"], records[1]["theta"])
    theta, _ = agent.predict(env.reset(seed=0)[0])
    np.testing.assert_array_equal(theta, records[0]["theta"])


def test_same_seed_gives_the_same_training_trials(sac_run, tmp_path):
    again = train("sac", 200, tmp_path, seed=0, overrides=SMOKE, checkpoint_every=150, eval_every=100,
                  progress=False, tensorboard=False)
    first = _trial_costs(sac_run.out / "trials.csv")[:200]
    assert _trial_costs(again.trials_csv) == first  # bit-identical on the same machine


def test_resume_continues_the_trial_count_without_losing_trials(sac_run, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(sac_run.out, out)
    # a crash after the last checkpoint: trials logged beyond it are cut on resume and run again
    with open(out / "trials.csv", "a", newline="") as fh:
        csv.writer(fh).writerows([[300 + k, 0, 1.0, 1.0, 0.0, 99.0] for k in range(7)])
    assert latest_checkpoint(out / "checkpoints")[0] == 300
    result = train("sac", 450, out, seed=0, overrides=SMOKE, checkpoint_every=150, eval_every=100, resume=True,
                   progress=False, tensorboard=False)
    assert result.trials == 450 and result.model.num_timesteps == 450
    rows = read_csv(out / "trials.csv")
    assert [int(r["trial"]) for r in rows] == list(range(450))
    assert [r["cost"] for r in rows[:300]] == _trial_costs(sac_run.out / "trials.csv")
    walls = [r["wall_s"] for r in rows]
    assert all(b >= a for a, b in zip(walls, walls[1:], strict=False))
    assert latest_checkpoint(out / "checkpoints")[0] == 450
    assert len(list((out / "checkpoints").glob("*replay_buffer*"))) == 1  # only the newest buffer is kept
    # resuming a finished run does nothing; starting over in a used folder is refused
    assert train("sac", 450, out, seed=0, overrides=SMOKE, resume=True, progress=False).trials == 450
    with pytest.raises(FileExistsError):
        train("sac", 450, out, seed=0, overrides=SMOKE, progress=False)


def test_train_rl_command_with_ppo_and_td3(tmp_path):
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(["--algo", "ppo", "--trials", "64", "--seed", "3", "--n-envs", "2", "--out",
                              str(tmp_path / "ppo"), "-p", "n_steps=16", "-p", "batch_size=32", "--eval-every", "32",
                              "--no-progress", "--no-tensorboard"])
    assert run(args) == 0
    rows = read_csv(tmp_path / "ppo" / "trials.csv")
    assert [int(r["trial"]) for r in rows] == list(range(64))
    assert detect_algo(tmp_path / "ppo" / "model.zip") == "ppo"  # saved by train-rl with the model
    env = gym.make(ENV_ID)
    agent = RLAgent.load(tmp_path / "ppo" / "model.zip", env)
    assert learners.run(env, agent, 1, seed=0)[0]["cost"] > 0
    args = parser.parse_args(["--algo", "td3", "--trials", "40", "--out", str(tmp_path / "td3"), "-p",
                              "learning_starts=20", "--no-progress", "--no-tensorboard", "--noise-std", "1e-8"])
    assert run(args) == 0
    assert len(read_csv(tmp_path / "td3" / "trials.csv")) == 40
    assert RLAgent.load(tmp_path / "td3" / "model.zip", env).name == "rl-td3"
    # errors are reported as an exit status, not a traceback
    assert run(parser.parse_args(["--out", str(tmp_path / "td3"), "--trials", "10", "--no-progress"])) == 1
    # the same from code: default_args(...) is what the parser would give
    args = default_args(algo="td3", trials=50, out=str(tmp_path / "td3"), resume=True, no_progress=True,
                        hyperparam=[("learning_starts", 20)])
    assert args.eval_every == 500 and run(args) == 0
    assert len(read_csv(tmp_path / "td3" / "trials.csv")) == 50
    with pytest.raises(TypeError):
        default_args(out="x", trails=3)


def test_hyperparameters_yaml_is_packaged_and_complete():
    for algo in ("sac", "td3", "ppo"):
        hp = load_hyperparams(algo)
        assert hp["policy"] == "MlpPolicy" and hp["n_timesteps"] > 0
        assert hp["wrapper_kwargs"]["mass_range"] == [1.0, 100.0]


@pytest.mark.slow
def test_same_seed_gives_the_same_first_1000_trials(tmp_path):
    a = train("sac", 1000, tmp_path / "a", seed=5, progress=False, tensorboard=False)
    b = train("sac", 1000, tmp_path / "b", seed=5, progress=False, tensorboard=False)
    assert _trial_costs(a.trials_csv) == _trial_costs(b.trials_csv)
    c = train("sac", 600, tmp_path / "c", seed=6, progress=False, tensorboard=False)
    assert _trial_costs(c.trials_csv)[:600] != _trial_costs(a.trials_csv)[:600]


def test_resume_without_a_checkpoint_starts_over_cleanly(tmp_path):
    fast = {"learning_starts": 10_000}  # random actions only: no gradient steps, fast
    train("sac", 30, tmp_path, seed=0, overrides=fast, progress=False, tensorboard=False)
    shutil.rmtree(tmp_path / "checkpoints")  # as if it crashed before its first checkpoint
    result = train("sac", 20, tmp_path, seed=0, overrides=fast, resume=True, progress=False, tensorboard=False)
    assert result.trials == 20
    assert [int(r["trial"]) for r in read_csv(tmp_path / "trials.csv")] == list(range(20))


def test_training_without_tensorboard_creates_no_sb3_folder(tmp_path, monkeypatch):
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))  # where SB3's default logger makes its folders
    train("sac", 20, tmp_path / "run", seed=0, overrides={"learning_starts": 10_000}, progress=False,
          tensorboard=False)
    assert [p.name for p in scratch.glob("SB3-*")] == []
