"""Tests of the shared agent interface of ``learners``: act/observe/reset/predict, the comparison loop
``learners.run``, the trial-level safeguard, input validation and the stable-baselines3 policy call."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from learners_common import (
    NOISE,
    SEED,
    TS,
    WAFER_ID,
    costs,
    feedback_cost,
    iv_records,
    wafer_env,
    wrong_wafer_model,
)
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv

import learners
from ratff_gym import FreeSignal, Polynomial, Rational, plants
from ratff_gym.tasks import TASKS

RECORD_KEYS = {"trial", "cost", "normalized_cost", "reward", "theta", "update_s"}


def _iv(env):
    return learners.IVFeedforward.for_env(env)


def _iv_optimal(env):
    return learners.IVFeedforward.for_env(env, optimal=True)


def _ls(env):
    return learners.IVFeedforward.for_env(env, method="ls")


def _ilc(env):
    return learners.BasisILC.for_env(env, model=wrong_wafer_model())


def _efir(env):
    return learners.ExtendedFIR.for_env(env, model=wrong_wafer_model())


def _lifted(env):
    return learners.LiftedILC.for_env(env, model=wrong_wafer_model())


#: name: (basis of the env, agent factory). Every learner class and its main variants.
AGENTS = {
    "IV polynomial": (Polynomial, _iv),
    "IV rational": (Rational, _iv),
    "IV-optimal polynomial": (Polynomial, _iv_optimal),
    "LS polynomial": (Polynomial, _ls),
    "ILC polynomial": (Polynomial, _ilc),
    "ILC rational": (Rational, _ilc),
    "extended FIR": (lambda: Rational([1, 2], [1, 2]), _efir),
    "lifted ILC": (FreeSignal, _lifted),
}


def make_agent(name: str, noise_std: float = 0.0):
    basis, factory = AGENTS[name]
    env = gym.make(WAFER_ID, basis=basis(), noise_std=noise_std)
    return env, factory(env)


@pytest.fixture(scope="module")
def short_runs():
    """{agent name: (env, agent, records)} of a 3-trial run of every agent (noise 1e-8)."""
    out = {}
    for name in AGENTS:
        env, agent = make_agent(name, NOISE)
        out[name] = (env, agent, learners.run(env, agent, 3, seed=SEED))
    return out


def _obs(env, theta=None):
    """A real post-trial observation and info of env (feedback only unless theta is given)."""
    env.reset(seed=0)
    theta = np.zeros(env.unwrapped.basis.n_params) if theta is None else theta
    obs, reward, terminated, truncated, info = env.step(theta)
    return obs, reward, terminated, truncated, info


# ---------------------------------------------------------------------- the interface
@pytest.mark.parametrize("name", list(AGENTS))
def test_every_agent_has_the_interface(name):
    env, agent = make_agent(name)
    for method in ("act", "observe", "reset", "predict"):
        assert callable(getattr(agent, method, None)), f"{name} lacks {method}()"
    assert isinstance(agent, learners.Agent)
    assert isinstance(agent.name, str) and agent.name


@pytest.mark.parametrize("name", list(AGENTS))
def test_predict_returns_theta_and_passes_state_through(name, short_runs):
    env, agent, _ = short_runs[name]
    obs, _ = env.reset()
    state = object()
    theta, out_state = agent.predict(obs, state=state, episode_start=np.array([True]), deterministic=True)
    assert out_state is state
    np.testing.assert_array_equal(theta, agent.act(obs))
    assert theta.shape == (env.unwrapped.basis.n_params,)
    assert np.all(np.isfinite(theta))
    theta[...] = 123.0  # the returned theta is a copy: changing it does not change the agent
    assert not np.any(agent.act(obs) == 123.0)
    assert agent.predict(obs)[1] is None


@pytest.mark.parametrize("name", list(AGENTS))
def test_run_records(name, short_runs):
    env, agent, records = short_runs[name]
    assert [r["trial"] for r in records] == [0, 1, 2]
    n = env.unwrapped.basis.n_params
    for k, rec in enumerate(records):
        assert RECORD_KEYS <= set(rec), f"trial {k} lacks {RECORD_KEYS - set(rec)}"
        assert isinstance(rec["cost"], float) and np.isfinite(rec["cost"]) and rec["cost"] > 0
        assert rec["reward"] == pytest.approx(-rec["normalized_cost"], rel=1e-12)
        assert rec["normalized_cost"] == pytest.approx(rec["cost"] / env.unwrapped.feedback_cost, rel=1e-12)
        assert rec["theta"].shape == (n,) and np.all(np.isfinite(rec["theta"]))
        assert np.isfinite(rec["update_s"]) and rec["update_s"] >= 0
    np.testing.assert_array_equal(records[0]["theta"], np.zeros(n))  # trial 0: feedback only
    assert records[0]["normalized_cost"] == pytest.approx(1.0, rel=1e-4)  # noise 1e-8 hardly changes it
    assert any(np.any(r["theta"] != 0) for r in records[1:])  # the agent did learn something


def test_update_times_are_recorded(short_runs):
    """Update time is only recorded (no timing assertions): print it for the report."""
    for name, (_, _, records) in short_runs.items():
        times = [r["update_s"] for r in records]
        print(f"{name}: update_s = {', '.join(f'{t:.3f}' for t in times)}")
        assert all(t >= 0 for t in times)


def test_trial_zero_is_feedback_only():
    records = iv_records("polynomial", False, 0.0)
    assert records[0]["cost"] == pytest.approx(feedback_cost(), rel=1e-12)
    assert records[0]["normalized_cost"] == pytest.approx(1.0, rel=1e-12)
    assert records[0]["reward"] == pytest.approx(-1.0, rel=1e-12)


@pytest.mark.parametrize("name", ["IV rational", "ILC polynomial"])
def test_run_is_reproducible(name):
    env, agent = make_agent(name, NOISE)
    a = learners.run(env, agent, 3, seed=7)
    env2, agent2 = make_agent(name, NOISE)
    b = learners.run(env2, agent2, 3, seed=7)
    c = learners.run(env, agent, 3, seed=7)  # the same env and agent again: run resets the agent, seed the env
    np.testing.assert_array_equal(costs(a), costs(b))
    np.testing.assert_array_equal(costs(a), costs(c))
    for ra, rb in zip(a, b, strict=True):
        np.testing.assert_array_equal(ra["theta"], rb["theta"])
    d = learners.run(env, agent, 3, seed=8)
    assert not np.array_equal(costs(a), costs(d))  # another noise seed gives other trials


def test_reset_restores_theta0():
    env = wafer_env("polynomial")
    theta0 = np.array([0.0, 10.0, 0.0, 0.0, 0.0])
    agent = learners.IVFeedforward.for_env(env, theta0=theta0)
    np.testing.assert_array_equal(agent.act(env.reset(seed=0)[0]), theta0)
    records = learners.run(env, agent, 3, seed=SEED)
    np.testing.assert_array_equal(records[0]["theta"], theta0)  # run resets the agent first
    assert not np.allclose(agent.theta, theta0)
    agent.reset()
    np.testing.assert_array_equal(agent.theta, theta0)
    np.testing.assert_array_equal(agent.act(env.reset()[0]), theta0)
    assert agent.last_update == {}
    theta0[1] = 99.0  # the agent keeps its own copy of theta0
    agent.reset()
    assert agent.theta[1] == 10.0


def test_run_argument_checks():
    env, agent = make_agent("IV polynomial")
    with pytest.raises(ValueError, match="trials"):
        learners.run(env, agent, 0)
    r1, _ = TASKS["wafer"].pair(TS)
    with pytest.raises(ValueError, match="references"):
        learners.run(env, agent, 3, references=[r1, r1])


def test_run_switches_references_without_reinitialising():
    env, agent = make_agent("IV polynomial")
    r1, r2 = TASKS["wafer"].pair(TS)
    records = learners.run(env, agent, 4, seed=SEED, references=[r1, r1, r2, r2])
    fb2 = env.reset(options={"reference": r2})[1]["feedback_cost"]
    assert fb2 != pytest.approx(feedback_cost(), rel=1e-3)
    # trial 2 is the first on r2: it still applies the theta learned on r1 (normalised by r2's feedback cost)
    assert not np.any(records[2]["theta"] == 0)
    assert records[2]["normalized_cost"] == pytest.approx(records[2]["cost"] / fb2, rel=1e-12)
    assert records[2]["normalized_cost"] < 1e-3


# ---------------------------------------------------------------------- the trial-level safeguard
class _Constant(learners.Agent):
    """A toy learner whose update always proposes ``target``."""

    name = "toy"

    def __init__(self, target, **kwargs):
        self.target = np.asarray(target, dtype=float)
        super().__init__(self.target.size, **kwargs)

    def _update(self, r, e, y, theta, info):
        return self.target.copy(), {"status": "toy"}


def _toy_obs(n=8, scale=1.0):
    r = np.linspace(0.0, 1.0, n)
    e = scale * np.ones(n)
    return {"r": r, "e": e, "y": r - e}


def test_learning_gain_scales_the_step():
    agent = _Constant([2.0, 4.0], gain=0.5)
    agent.observe(_toy_obs(), 0.0, True, False, {"theta": np.zeros(2), "cost": 1.0})
    np.testing.assert_allclose(agent.theta, [1.0, 2.0])
    assert agent.last_update["status"] == "toy" and agent.last_update["rejected"] is False


def test_safeguard_goes_back_to_the_best_theta_and_halves_the_gain():
    agent = _Constant([2.0, 4.0], gain=1.0, reject_factor=2.0)
    obs = _toy_obs()
    agent.observe(obs, 0.0, True, False, {"theta": np.zeros(2), "cost": 1.0})
    np.testing.assert_allclose(agent.theta, [2.0, 4.0])
    agent.observe(obs, 0.0, True, False, {"theta": np.array([2.0, 4.0]), "cost": 0.5})  # better: new best
    agent.observe(obs, 0.0, True, False, {"theta": np.array([7.0, 7.0]), "cost": 1.01})  # > 2 x best
    assert agent.last_update["rejected"] is True
    np.testing.assert_allclose(agent.theta, [2.0, 4.0])
    assert agent.gain == 0.5
    agent.observe(obs, 0.0, True, False, {"theta": np.array([7.0, 7.0]), "cost": 0.9})  # within 2 x best
    assert agent.last_update["rejected"] is False
    np.testing.assert_allclose(agent.theta, [7.0, 7.0] + 0.5 * (np.array([2.0, 4.0]) - 7.0))
    agent.reset()
    assert agent.gain == 1.0
    # costs of another task are not compared with the first task's best
    agent.observe(obs, 0.0, True, False, {"theta": np.zeros(2), "cost": 1.0})
    other = _toy_obs()
    other["r"] = other["r"] * 2
    agent.observe(other, 0.0, True, False, {"theta": np.zeros(2), "cost": 100.0})
    assert agent.last_update["rejected"] is False


# ---------------------------------------------------------------------- bad input
@pytest.mark.parametrize("name", ["IV polynomial", "IV rational", "ILC polynomial", "lifted ILC"])
@pytest.mark.parametrize("key", ["r", "e", "y"])
def test_nan_in_an_observation_is_refused(name, key):
    env, agent = make_agent(name)
    obs, reward, terminated, truncated, info = _obs(env)
    bad = {k: v.copy() for k, v in obs.items()}
    bad[key][5] = np.nan
    before = agent.theta.copy()
    with pytest.raises(ValueError, match="NaN"):
        agent.observe(bad, reward, terminated, truncated, info)
    with pytest.raises(ValueError, match="NaN"):
        agent.act(bad)
    bad[key][5] = np.inf
    with pytest.raises(ValueError):
        agent.observe(bad, reward, terminated, truncated, info)
    np.testing.assert_array_equal(agent.theta, before)  # the refused trial changed nothing
    agent.observe(obs, reward, terminated, truncated, info)  # the good one is still accepted


@pytest.mark.parametrize("name", ["IV polynomial", "ILC rational", "lifted ILC"])
def test_length_mismatch_is_refused(name):
    env, agent = make_agent(name)
    obs, reward, terminated, truncated, info = _obs(env)
    for key in ("e", "y"):
        bad = dict(obs)
        bad[key] = obs[key][:-1]
        with pytest.raises(ValueError, match="length"):
            agent.observe(bad, reward, terminated, truncated, info)
        with pytest.raises(ValueError, match="length"):
            agent.act(bad)


def test_malformed_observations_are_refused():
    env, agent = make_agent("IV polynomial")
    obs, *_ = _obs(env)
    with pytest.raises(ValueError, match="dict"):
        agent.act(np.zeros(env.unwrapped.N))
    with pytest.raises(ValueError, match="lacks"):
        agent.act({"r": obs["r"], "e": obs["e"]})
    with pytest.raises(ValueError, match="1-D"):
        agent.act({k: v[None, :] for k, v in obs.items()})
    with pytest.raises(ValueError, match="samples"):
        learners.check_observation(obs, n=obs["r"].size + 1)
    r, e, y = learners.check_observation(obs, n=obs["r"].size)
    np.testing.assert_array_equal(e, obs["e"])


@pytest.mark.parametrize("gain", [0.0, -0.5, 1.5, np.nan])
def test_bad_gain_is_refused(gain):
    env = wafer_env("polynomial")
    with pytest.raises(ValueError, match="gain"):
        learners.IVFeedforward.for_env(env, gain=gain)
    with pytest.raises(ValueError, match="gain"):
        learners.BasisILC.for_env(env, model=wrong_wafer_model(), gain=gain)
    free = gym.make(WAFER_ID, basis=FreeSignal())
    with pytest.raises(ValueError, match="gain"):
        learners.LiftedILC.for_env(free, model=wrong_wafer_model(), gain=gain)


@pytest.mark.parametrize("theta0", [np.zeros(4), np.zeros(6), np.array([0, 1, np.nan, 0, 0])])
def test_bad_theta0_is_refused(theta0):
    env = wafer_env("polynomial")
    with pytest.raises(ValueError, match="theta0"):
        learners.IVFeedforward.for_env(env, theta0=theta0)
    with pytest.raises(ValueError, match="theta0"):
        learners.BasisILC.for_env(env, model=wrong_wafer_model(), theta0=theta0)


def test_bad_constructor_arguments_are_refused():
    env = wafer_env("polynomial")
    with pytest.raises(ValueError, match="method"):
        learners.IVFeedforward.for_env(env, method="foo")
    with pytest.raises(ValueError, match="average"):
        learners.IVFeedforward.for_env(env, average=0)
    free = gym.make(WAFER_ID, basis=FreeSignal())
    u = free.unwrapped
    with pytest.raises(ValueError, match="basis"):
        learners.IVFeedforward(u.basis, u.controller, u.Ts)
    with pytest.raises(ValueError, match="LiftedILC"):
        learners.BasisILC(u.basis, u.controller, u.Ts, wrong_wafer_model())
    with pytest.raises(ValueError, match="rational"):
        learners.ExtendedFIR.for_env(env, model=wrong_wafer_model())  # a polynomial basis has no B


def test_lifted_ilc_needs_a_free_signal_env():
    for basis in ("polynomial", "rational"):
        with pytest.raises(ValueError, match="FreeSignal"):
            learners.LiftedILC.for_env(wafer_env(basis), model=wrong_wafer_model())


@pytest.mark.parametrize("cls", [learners.BasisILC, learners.LiftedILC])
def test_model_with_an_unstable_loop_is_refused(cls):
    """A model ten times too light puts the controller's crossover into the flexible mode: unstable loop."""
    light = plants.WAFER.perturbed(mass=0.1).plant()
    env = gym.make(WAFER_ID, basis=FreeSignal() if cls is learners.LiftedILC else Polynomial())
    with pytest.raises(ValueError, match="unstable"):
        cls.for_env(env, model=light)


# ---------------------------------------------------------------------- stable-baselines3
@pytest.fixture(scope="module")
def trained_iv():
    """An IV agent after two trials on the polynomial wafer env, and the noise-free reward of its theta."""
    env = wafer_env("polynomial", 0.0)
    agent = learners.IVFeedforward.for_env(env)
    learners.run(env, agent, 2, seed=SEED)
    env.reset()
    _, reward, *_ = env.step(agent.theta)
    return agent, float(reward)


def _vec_env():
    return DummyVecEnv([lambda: wafer_env("polynomial", 0.0)])


def test_sb3_vec_env_accepts_the_dict_observation_and_box_action(trained_iv):
    agent, reward = trained_iv
    venv = _vec_env()
    obs = venv.reset()
    assert set(obs) == {"r", "e", "y"} and obs["r"].shape == (1, wafer_env().unwrapped.N)
    _, rewards, dones, _ = venv.step(agent.theta[None, :])
    assert dones[0]
    assert rewards[0] == pytest.approx(reward, rel=1e-6)  # SB3 keeps rewards in float32


def test_evaluate_policy_accepts_an_agent(trained_iv):
    agent, reward = trained_iv
    mean, std = evaluate_policy(agent, _vec_env(), n_eval_episodes=2, warn=False)
    assert mean == pytest.approx(reward, rel=1e-6)
    assert std == pytest.approx(0.0, abs=1e-12)


class _RowWise:
    """A predict that acts row by row through the single-observation call (what Agent.predict does itself)."""

    def __init__(self, agent):
        self.agent = agent

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        n = len(observation["r"])
        rows = [self.agent.predict({k: v[i] for k, v in observation.items()})[0] for i in range(n)]
        return np.stack(rows), state


def test_evaluate_policy_works_with_a_row_wise_predict(trained_iv):
    """The Dict observation and the action Box are accepted by SB3: only the batching is missing."""
    agent, reward = trained_iv
    rewards, lengths = evaluate_policy(_RowWise(agent), _vec_env(), n_eval_episodes=2, warn=False,
                                       return_episode_rewards=True)
    assert list(lengths) == [1, 1]
    np.testing.assert_allclose(rewards, reward, rtol=1e-6)
    assert reward < -1e-8 and reward > -1e-6  # the IV theta is ~7 decades below feedback only
