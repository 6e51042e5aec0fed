"""Tests of ``learners.oracle``: the best theta the env's basis allows (true plant; evaluation only).

Its cost is what the env measures, the polynomial optimum matches an independent least squares built from
env trials only, both optima are local minima of the measured cost, the rational basis beats the polynomial
one, no learner beats the oracle, and an inverse that lies in the basis is found exactly.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from learners_common import (
    EXACT_B,
    EXACT_D,
    EXACT_M,
    TS,
    WAFER_ID,
    exact_env,
    feedback_cost,
    ilc_records,
    iv_records,
    oracle_result,
    wafer_env,
)

import learners
from ratff_gym import FreeSignal, Polynomial, Rational, plants
from ratff_gym.tasks import TASKS

BASIS_NAMES = ["polynomial", "rational"]


def measured_cost(env, theta) -> float:
    """Cost of one noise-free trial of env at theta."""
    env.reset()
    return float(env.step(np.asarray(theta, dtype=float))[4]["cost"])


@pytest.mark.parametrize("basis, expected, rel", [("polynomial", 6.17e-10, 0.01), ("rational", 2.94e-11, 0.05)])
def test_oracle_cost_of_the_default_task(basis, expected, rel):
    """Measured: polynomial 6.174e-10, rational 2.936e-11; feedback only 6.693e-3."""
    theta, cost = oracle_result(basis)
    assert cost == pytest.approx(expected, rel=rel)
    assert feedback_cost() == pytest.approx(6.69e-3, rel=0.01)
    assert theta.shape == (wafer_env(basis).unwrapped.basis.n_params,)
    assert theta[1] == pytest.approx(plants.WAFER.mass, rel=1e-3)  # a2 is the total (rigid-body) mass


@pytest.mark.parametrize("basis", BASIS_NAMES)
def test_oracle_cost_is_what_the_env_measures(basis):
    theta, cost = oracle_result(basis)
    assert measured_cost(wafer_env(basis, 0.0), theta) == pytest.approx(cost, rel=1e-9)


def test_polynomial_oracle_matches_least_squares_on_env_trials():
    """The polynomial cost is quadratic in theta: e(theta) = S r - G theta with the columns of G measured by
    one noise-free trial per parameter; its least squares is the oracle (measured agreement 5e-12)."""
    env = wafer_env("polynomial", 0.0)
    theta, cost = oracle_result("polynomial")
    env.reset()
    e0 = env.step(np.zeros(5))[0]["e"].copy()
    columns = []
    for i, scale in enumerate(np.abs(theta)):
        unit = np.zeros(5)
        unit[i] = scale
        env.reset()
        columns.append((e0 - env.step(unit)[0]["e"]) / scale)
    G = np.array(columns).T
    s = np.linalg.norm(G, axis=0)
    theta_ls = np.linalg.lstsq(G / s, e0, rcond=None)[0] / s
    np.testing.assert_allclose(theta_ls, theta, rtol=1e-8)
    assert measured_cost(env, theta_ls) == pytest.approx(cost, rel=1e-9)


@pytest.mark.parametrize("basis", BASIS_NAMES)
def test_oracle_is_a_local_minimum_of_the_measured_cost(basis):
    """Scaling any one parameter by 1 +- 1e-3 raises the measured cost (measured rises 1e-8 ... 11 x for
    the polynomial basis)."""
    env = wafer_env(basis, 0.0)
    theta, cost = oracle_result(basis)
    for i in range(theta.size):
        for sign in (1.0, -1.0):
            trial = theta.copy()
            trial[i] *= 1 + sign * 1e-3
            assert measured_cost(env, trial) >= cost * (1 - 1e-9), (env.unwrapped.basis.names[i], sign)


def test_rational_oracle_beats_the_polynomial_one():
    """Measured ratio 0.048 (the rational basis captures the flexible mode)."""
    assert oracle_result("rational")[1] <= 0.1 * oracle_result("polynomial")[1]


@pytest.mark.parametrize("basis", BASIS_NAMES)
def test_no_learner_beats_the_oracle(basis):
    """Noise-free IV, optimal IV and (noise 1e-8) ILC: every trial costs at least the oracle."""
    cost = oracle_result(basis)[1]
    runs = [iv_records(basis, False, 0.0), iv_records(basis, True, 0.0), ilc_records(basis)]
    for records in runs:
        assert min(r["cost"] for r in records) >= cost * (1 - 1e-6)


def test_oracle_is_deterministic_and_leaves_the_env_alone():
    """Two calls agree; the env's noise stream and task are untouched by the oracle."""
    env = wafer_env("polynomial", 1e-8)
    theta, cost = oracle_result("polynomial")
    env.reset(seed=3)
    t1, c1 = learners.oracle(env)
    t2, c2 = learners.oracle(env)
    np.testing.assert_array_equal(t1, t2)
    assert c1 == c2 and c1 == pytest.approx(cost, rel=1e-12)  # noise does not enter the oracle
    e_after = env.step(theta)[0]["e"]
    env2 = wafer_env("polynomial", 1e-8)
    env2.reset(seed=3)
    np.testing.assert_array_equal(e_after, env2.step(theta)[0]["e"])


def test_oracle_follows_the_current_task():
    """After a reset to r2 the oracle optimises r2, and its theta does at least as well there as r1's."""
    _, r2 = TASKS["wafer"].pair(TS)
    env = wafer_env("polynomial", 0.0)
    env.reset(options={"reference": r2})
    theta2, cost2 = learners.oracle(env)
    theta1, _ = oracle_result("polynomial")
    assert not np.allclose(theta2, theta1, rtol=1e-6)
    env.reset(options={"reference": r2})
    assert env.step(theta2)[4]["cost"] == pytest.approx(cost2, rel=1e-9)
    env.reset(options={"reference": r2})
    assert cost2 <= env.step(theta1)[4]["cost"]


def test_oracle_uses_the_env_weight():
    """A per-sample weight (error counted only from the middle of the trial on) changes the optimum and
    the oracle's cost is the env's weighted cost."""
    N = wafer_env("polynomial").unwrapped.N
    weight = np.where(np.arange(N) >= N // 2, 1.0, 0.0)
    env = gym.make(WAFER_ID, basis=Polynomial(), weight=weight)
    theta, cost = learners.oracle(env)
    assert measured_cost(env, theta) == pytest.approx(cost, rel=1e-9)
    assert cost < measured_cost(env, oracle_result("polynomial")[0])


def test_oracle_refuses_a_free_signal_basis():
    with pytest.raises(ValueError, match="Polynomial or Rational"):
        learners.oracle(gym.make(WAFER_ID, basis=FreeSignal()))


@pytest.mark.parametrize("basis, b, expected", [
    (Polynomial([1, 2]), 0.0, [EXACT_D, EXACT_M]),
    (Rational([1, 2], [1]), EXACT_B, [EXACT_D, EXACT_M, EXACT_B]),
    (Rational([1, 2], [1]), 0.0, [EXACT_D, EXACT_M, 0.0]),
], ids=["polynomial", "rational", "rational-superfluous-denominator"])
def test_oracle_finds_an_inverse_in_the_basis(basis, b, expected):
    """P = (1 + b xi)/(m xi^2 + d xi) with C_ff(theta*) = P^-1 in the basis: oracle cost at round-off
    (measured 2.7e-23 ... 2.9e-23 x feedback only) and theta = theta*."""
    env = exact_env(basis, b)
    theta, cost = learners.oracle(env)
    assert cost < 1e-10 * env.unwrapped.feedback_cost
    np.testing.assert_allclose(theta, expected, rtol=1e-6, atol=1e-12)


def _two_resonance_task(resonances=((5.0, 5.0), (1.0, 50.0))):
    """A task whose cost over the rational basis xi^2 / (1 + b xi^2) has several local minima: the target
    is a sum of undamped resonances (amplitude, Hz), G = 1. Returns the oracle module, the task's
    prediction and its global minimum (J, theta), found by a dense scan of b (the numerator is then
    linear) and a Levenberg-Marquardt polish."""
    import importlib

    from learners.iv import IDENTITY
    from learners.nls import Prediction
    from ratff_gym.references import Move, fourth_order_reference

    oracle_module = importlib.import_module("learners.oracle")
    basis = Rational(numerator=(2,), denominator=(2,)).bind(1e-3)
    r = fourth_order_reference(Move(0.1, 0.5, 10, 500, 5e4), 1e-3, pre=200, post=400)
    target = sum(basis.apply(np.array([a, 1 / (2 * np.pi * hz) ** 2]), r) for a, hz in resonances)
    pred = Prediction(basis, IDENTITY, r, target, np.zeros_like(r))
    grid = np.geomspace(1 / (2 * np.pi * 300) ** 2, 1 / (2 * np.pi * 0.5) ** 2, 600)
    scan = min((pred.cost(oracle_module._numerator_fit(pred, np.array([g]))), g) for g in grid)
    best_scan, _ = learners.nls.levenberg_marquardt(pred, oracle_module._numerator_fit(pred, np.array([scan[1]])))
    return oracle_module, pred, (pred.cost(best_scan), best_scan)


def _hz(theta) -> float:
    """The resonance frequency (Hz) of the denominator 1 + b xi^2 of theta = [a, b], b > 0."""
    return float(np.sqrt(1 / theta[1]) / (2 * np.pi))


def test_oracle_restarts_leave_a_worse_local_minimum():
    """A strong 5 Hz and a weak 50 Hz resonance: the fixed starts (SM, extended FIR, polynomial) end in a
    basin near b < 0; the global minimum lies at 5 Hz, and the oracle finds it."""
    oracle_module, pred, (J_global, _) = _two_resonance_task()
    fixed_only = oracle_module.best_theta(pred, starts=0, grid_starts=0, denominator_starts=0)[1]
    assert fixed_only > 10 * J_global  # the trap is real: the fixed starts alone miss the better basin
    theta, J = oracle_module.best_theta(pred)
    assert J <= (1 + 1e-6) * J_global
    assert _hz(theta) == pytest.approx(5.0, rel=0.02)


def test_oracle_random_restarts_alone_leave_a_worse_local_minimum():
    """The restarts around the best result (steps 3 and 4 of ``learners.oracle``), the denominator grid
    switched off: a 5 Hz and a 1.3x stronger 2.5 Hz resonance, whose fixed starts end near b < 0 at 4.5x
    the global minimum (2.5 Hz). The restarts reach the global minimum (measured with seeds 0-7: every
    one; the perturbed restarts alone: 2 of seeds 0-3, the denominator restarts alone: 4 of 4)."""
    oracle_module, pred, (J_global, theta_global) = _two_resonance_task(((1.0, 5.0), (1.3, 2.5)))
    assert _hz(theta_global) == pytest.approx(2.5, rel=0.02)
    fixed_only = oracle_module.best_theta(pred, starts=0, grid_starts=0, denominator_starts=0)[1]
    assert fixed_only > 2 * J_global
    theta, J = oracle_module.best_theta(pred, grid_starts=0)
    assert J <= (1 + 1e-6) * J_global
    assert _hz(theta) == pytest.approx(2.5, rel=0.02)
