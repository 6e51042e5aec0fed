"""IV learner: constructor validation, diverged trials, and what data averaging does (issues 13, 16)."""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np
import pytest
from learners_common import WAFER_ID, oracle_result, wafer_env

import learners
from ratff_gym import Polynomial, Rational


@pytest.mark.parametrize("kwargs, word", [
    ({"max_iter": 0}, "max_iter"), ({"max_iter": -3}, "max_iter"), ({"max_iter": 2.5}, "max_iter"),
    ({"tol": float("nan")}, "tol"), ({"tol": 0.0}, "tol"), ({"tol": float("inf")}, "tol"),
    ({"reject_factor": 0.5}, "reject_factor"), ({"reject_factor": float("nan")}, "reject_factor"),
])
def test_bad_options_are_refused_with_their_name(kwargs, word):
    env = wafer_env("polynomial", 0.0)
    with pytest.raises(ValueError, match=word):
        learners.IVFeedforward.for_env(env, **kwargs)


def _replay(agent, trials):
    agent.reset()
    for obs, info in trials:
        agent.observe(obs, 0.0, True, False, info)
    return agent.theta.copy(), agent.last_update


def _trials(env, thetas, seed=3):
    out = []
    env.reset(seed=seed)
    for theta in thetas:
        obs, _, _, _, info = env.step(theta)
        out.append((obs, info))
    return out


def test_averaging_window_has_the_length_average_says():
    """With average=2 the update after four trials depends on the last two trials only: a learner that
    saw only those two gives the same theta, and one that saw other earlier trials gives the same too."""
    env = wafer_env("polynomial", 1e-7)
    theta_opt = oracle_result("polynomial")[0]
    thetas = [theta_opt * (1 + 0.02 * k) for k in (3, -2, 1, -1)]
    trials = _trials(env, thetas)
    make = lambda: learners.IVFeedforward.for_env(env, average=2)  # noqa: E731
    full, rec = _replay(make(), trials)
    last_two, _ = _replay(make(), trials[2:])
    other_first, _ = _replay(make(), _trials(env, thetas[:2], seed=11) + trials[2:])
    assert rec["averaged_trials"] == 2
    np.testing.assert_allclose(full, last_two, rtol=1e-12)
    np.testing.assert_allclose(full, other_first, rtol=1e-12)
    three, rec3 = _replay(learners.IVFeedforward.for_env(env, average=3), trials)
    assert rec3["averaged_trials"] == 3 and not np.allclose(three, full, rtol=1e-9)


def _estimates(average: int, make_env=lambda s: wafer_env("polynomial", s), noise: float = 1e-7, seeds=range(6),
               trials: int = 6) -> np.ndarray:
    """Procedure 2's estimate (``record["estimate"]``, before any safeguard) after ``trials`` trials
    all run at the same theta (the noise-free IV fixed point), one row per noise seed, relative to that
    theta. ``make_env(noise_std)`` builds the env (polynomial basis)."""
    env = make_env(0.0)
    env.reset(seed=0)
    fixed = learners.run(env, learners.IVFeedforward.for_env(env), 3, seed=0)[-1]["theta"]
    noisy = make_env(noise)
    rows = []
    for s in seeds:
        agent = learners.IVFeedforward.for_env(noisy, average=average)
        _replay(agent, _trials(noisy, [fixed] * trials, seed=100 + s))
        rows.append(agent.last_update["estimate"] / fixed)
    return np.array(rows)


def test_averaging_lowers_the_variance_of_the_estimate():
    """IV is unbiased, so what averaging can lower is the estimate's variance: averaging the data of
    six trials must give a clearly smaller spread over noise seeds than using each trial's data alone
    (about 1/6 of the variance in theory; at least a factor 2 asked)."""
    averaged, single = _estimates(10), _estimates(1)
    var_avg, var_single = averaged.var(axis=0, ddof=1), single.var(axis=0, ddof=1)
    assert np.sum(var_avg) < 0.5 * np.sum(var_single), (var_avg, var_single)


@pytest.mark.parametrize("stage", [0, 1])
def test_averaging_lowers_the_variance_on_random_stages_where_steps_are_accepted(stage):
    """As above on stages of the random family, at a noise floor (N sigma^2 = 1e-8 x the feedback-only
    cost) where a real run's step check accepts steps after trial 2, so the estimate's variance reaches
    the applied theta. Measured variance ratios (averaged / single): stage 0: 0.37, stage 1: 0.079
    (the same at a floor of 1e-10)."""
    from experiments.robustness import noise_std

    def make_env(sigma):
        return gym.make(WAFER_ID, stage="random", plant_seed=stage, basis=Polynomial(), noise_std=sigma)

    clean = make_env(0.0)
    clean.reset(seed=0)
    noise = noise_std(clean, 1e-8)
    noisy = make_env(noise)
    steps = [r.get("step", 0.0) for r in learners.run(noisy, learners.IVFeedforward.for_env(noisy), 5, seed=0)[2:]]
    assert max(steps) > 0, steps  # the step check lets the estimate through
    averaged, single = _estimates(10, make_env, noise), _estimates(1, make_env, noise)
    var_avg, var_single = averaged.var(axis=0, ddof=1), single.var(axis=0, ddof=1)
    assert np.sum(var_avg) < 0.5 * np.sum(var_single), (var_avg, var_single)


def test_a_diverged_trial_neither_poisons_nor_slows_the_next_update():
    """An env without stable inversion, started at the rational optimum (whose B^-1 is unstable):
    every such trial blows up. The learner ignores that trial, falls back to feedback only, and then
    learns in small causal steps: never another blow-up, each update fast."""
    theta_opt = oracle_result("rational")[0]
    for optimal in (False, True):
        env = gym.make(WAFER_ID, basis=Rational(), noise_std=1e-8, stable_inversion=False)
        agent = learners.IVFeedforward.for_env(env, optimal=optimal, theta0=theta_opt)
        start = time.process_time()  # CPU time: a loaded machine's share of the cores does not count
        records = learners.run(env, agent, 4, seed=0)
        cpu = time.process_time() - start
        cost = [r["normalized_cost"] for r in records]
        assert cost[0] > 1e6  # the start diverged
        assert "diverged" in records[0]["status"]
        assert all(c <= 1.001 for c in cost[1:]), cost  # never (noticeably) worse than feedback-only again
        assert cost[-1] < cost[1]  # and it learns
        assert cpu < 30, cpu  # 0.6 s (IV) and 2.4 s (IV-optimal) of CPU; a poisoned update took 11.5 s


def test_polynomial_env_with_diverged_start_recovers():
    env = gym.make(WAFER_ID, basis=Polynomial(), noise_std=0.0)
    agent = learners.IVFeedforward.for_env(env, theta0=np.full(5, 1e12))
    records = learners.run(env, agent, 3, seed=0)
    assert records[0]["normalized_cost"] > 1e6 and records[2]["normalized_cost"] < 1e-3


def test_step_check_with_one_feedforward_trial_estimates_from_the_feedback_only_trial():
    """Stage 11 of the random family at a noise floor of 1e-8 x the feedback-only cost: after the first
    update (from feedback-only data) only one trial has feedforward. Its check estimates the cost with the
    feedback-only trial as the earlier one (``latest_trial_cost``): measured change of the estimated cost
    from theta_j to the next estimate +0.79 noise floors for a true +0.67 (the first update at 496 oracle
    costs, the estimate at 1110; the whitened cost, used before, weights the error by |C_j / C(theta)|^2
    and is no estimate of the cost far from theta_j)."""
    from experiments import robustness as R

    clean, env = R._envs(11, "rational", 1e-8)
    agent = R.LEARNERS["IV rational"][2](env, None)
    records = learners.run(env, agent, 2, seed=0)
    true = lambda theta: float(clean.step(theta)[4]["cost"])  # noqa: E731
    floor = clean.N * env.unwrapped.noise_std**2
    first, estimate = records[1]["theta"], records[1]["estimate"]
    assert true(agent.theta) <= 1.2 * true(first)  # measured 1.09: a step of 1/16 towards the estimate
    data = agent._data
    assert data[-2].feedback_only and not data[-1].feedback_only
    theta_j, n = data[-1].theta, data[-1].e.size
    valid = n - agent._unpredicted_end([theta_j, data[-2].theta, estimate], n)
    cost = agent.latest_trial_cost(theta_j, data[-1], data[-2], valid)
    change, true_change = (cost(estimate) - cost(theta_j)) / floor, (true(estimate) - true(theta_j)) / floor
    assert true_change > 0.3 and abs(change - true_change) < 0.25, (change, true_change)
