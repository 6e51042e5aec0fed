"""A small robustness sweep on fixed stages of the random family: each learner must keep what the full
sweep (``ratff experiment robustness``, docs/robustness.md) shows for it, so a regression fails here."""

from __future__ import annotations

import numpy as np
import pytest

import learners
from experiments import robustness as R

#: Stages with short trials (N < 1000): 1 (non-collocated, one mode), 10 (collocated, three modes),
#: 18 (non-collocated, one mode, Ts = 0.5 ms).
STAGES = (1, 10, 18)


def _check(name: str, stage: int, noise: float, within: float) -> dict:
    run = R.run_learner(name, stage, noise, seed=0)
    m = R.learner_metrics(run, R.LEARNERS[name][1])
    assert m["ratio_judged"] <= within, (name, stage, noise, m)
    assert m["max_rise"] <= 1.2, (name, stage, noise, m)
    assert not m["worse_than_feedback"], (name, stage, noise, m)
    assert m["beats_oracle_by"] >= 0.99, (name, stage, noise, m)  # nobody beats the oracle by > 1 %
    return m


@pytest.mark.parametrize("stage", STAGES)
@pytest.mark.parametrize("noise", [0.0, 1e-10])
def test_polynomial_iv_holds_on_random_stages(stage, noise):
    _check("IV-optimal polynomial", stage, noise, 1.1)
    _check("IV polynomial", stage, noise, 1.2)


def test_rational_iv_holds_on_a_random_stage():
    _check("IV-optimal rational", 10, 0.0, 1.1)
    _check("IV rational", 10, 0.0, 20.0)


def test_model_based_learners_never_get_worse_than_feedback():
    for name in ("ILC polynomial", "lifted ILC"):
        run = R.run_learner(name, 18, 1e-10, seed=0)
        m = R.learner_metrics(run, True)
        assert not m["worse_than_feedback"] and m["max_rise"] <= 1.2, (name, m)
    assert R.learner_metrics(run, True)["ratio_judged"] < 1e-3  # lifted ILC: far below feedback-only


@pytest.mark.slow
@pytest.mark.parametrize("stage", STAGES)
def test_rational_iv_holds_on_random_stages_slow(stage):
    _check("IV rational", stage, 0.0, 20.0)
    _check("IV-optimal rational", stage, 0.0, 1.1)


def test_step_check_refuses_noise_driven_rises():
    """Stage 1 at a floor 4x the rational oracle: the step check's former estimate (cross product of
    halves of the averaged trials) accepted a step 1.65 -> 48x at trial 5 (estimated -1339x)."""
    _check("IV rational", 1, 1e-10, 2.0)


def test_step_check_cost_tracks_the_noise_free_cost_along_a_step():
    """The estimate the step check compares (``IVFeedforward.latest_trial_cost``) against the noise-free
    cost of the same samples, along the step of plain rational IV's third update on stage 1 at a floor
    4x the oracle: its changes from theta_j follow the true ones to within the noise floor N sigma^2
    (measured: at most 0.56 of it, where |C(theta)/C_j| reaches 3.4; the former estimate was off by about
    100 floors there)."""
    clean, env = R._envs(1, "rational", 1e-10)
    agent = R.LEARNERS["IV rational"][2](env, None)
    learners.run(env, agent, 3, seed=0)
    data = [d for d in agent._data if not d.feedback_only]
    theta_j, theta_next = data[-1].theta, agent.theta
    candidates = [theta_j + 0.5**i * (theta_next - theta_j) for i in range(5)]
    n = data[-1].e.size
    valid = n - agent._unpredicted_end([theta_j, data[-2].theta, *candidates], n)
    assert valid >= n // 2
    estimate = agent.latest_trial_cost(theta_j, data[-1], data[-2], valid)
    true = lambda theta: float(np.sum(np.asarray(clean.step(theta)[0]["e"])[:valid] ** 2))  # noqa: E731
    floor = n * env.unwrapped.noise_std**2
    oracle = R.stage_oracle(1, "rational")
    assert floor > 2 * oracle  # the regime where the former estimate failed
    for theta in candidates:
        error = (estimate(theta) - estimate(theta_j)) - (true(theta) - true(theta_j))
        assert abs(error) <= floor, (error / oracle, floor / oracle)


@pytest.mark.slow
def test_iv_optimal_rational_does_not_rise_at_a_noise_floor_above_the_oracle():
    _check("IV-optimal rational", 1, 1e-10, 2.0)


def test_metrics_see_rises_and_feedback_crossings():
    run = {"costs": [10.0, 2.0, 1.5, 3.0, 1.2, 1.0, 1.0], "oracle": 1.0, "feedback_cost": 10.0}
    m = R.learner_metrics(run, model_based=False, judge=5)
    assert m["ratio_judged"] == 1.0 and m["trials_to_2x"] == 1 and m["max_rise"] == 2.0
    assert not m["worse_than_feedback"]
    run["costs"][3] = 11.0
    assert R.learner_metrics(run, model_based=False)["worse_than_feedback"]


def test_noise_level_is_relative_to_the_feedback_cost():
    clean, _ = R._envs(18, "polynomial", 0.0)
    sigma = R.noise_std(clean, 1e-10)
    assert clean.N * sigma**2 == pytest.approx(1e-10 * clean.feedback_cost)


def test_summary_counts_exceptions_and_runs():
    rows = [{"stage": 0, "seed": 0, "info": {}, "noise": 0.0,
             "learners": {"IV polynomial": {"exception": "ValueError: x"},
                          "IV rational": {"costs": [1.0, 0.5], "oracle": 0.5, "feedback_cost": 1.0}}}]
    summary = {s["learner"]: s for s in R.summarise(rows)}
    assert summary["IV polynomial"]["exceptions"] == 1 and summary["IV rational"]["within_1.1x"] == 1.0
    assert np.isfinite(summary["IV rational"]["median"])
