"""The IV learner never proposes a theta whose stable inversion needs more pre-actuation than the window has
before the move (``IVFeedforward._within_lead_in``): the env would cut that tail, and the trial's data
would break eq. (12) for every later update."""

from __future__ import annotations

import numpy as np
import pytest

import learners
from experiments import robustness as R
from learners.iv import PREACTUATION_TAIL, _denominator_of_poles, _lead_in
from ratff_gym import Rational


def _learner(stage: int = 1) -> learners.IVFeedforward:
    _, env = R._envs(stage, "rational", 0.0)
    env.reset(seed=0)
    return learners.IVFeedforward.for_env(env)


def test_denominator_of_poles_inverts_the_pole_map():
    basis = Rational().bind(1e-3)
    theta = np.array([1e-3, 2e-5, 3e-11, 1e-14, 4e-4, 1e-7, 2e-11])
    poles = basis.inverse_denominator(theta).poles
    theta_b = _denominator_of_poles(basis, poles)
    np.testing.assert_allclose(theta_b, theta[basis.n_a :], rtol=1e-8)
    # a basis without xi^2 cannot hold a generic cubic B
    assert _denominator_of_poles(Rational(denominator=(1, 3)).bind(1e-3), poles) is None


def test_lead_in_is_read_from_the_env_or_counted_from_r():
    r = np.concatenate([np.zeros(37), np.linspace(0.1, 1, 10)])
    assert _lead_in(r, {}) == 37
    assert _lead_in(r, {"n_pre_available": 12}) == 12
    assert _lead_in(np.ones(5), {}) is None


def _slow_anti_stable_theta(basis) -> np.ndarray:
    """A rational theta whose B(xi) = (1 - xi/x1)(1 + 2 zeta xi/w + xi^2/w^2) has 1 - tau xi1 = 1/1.0001:
    B^-1 has a pole at |z| = 1.0001 (anti-stable, ~2.3e5 samples of pre-actuation)."""
    xi1 = (1 - 1 / 1.0001) / basis.time_scale
    w0 = 2 * np.pi * 50.0
    poly = np.convolve([1.0, -1 / xi1], [1.0, 2 * 0.3 / w0, 1 / w0**2])  # ascending powers
    return np.concatenate([[0.01, 1.0, 1e-6, 1e-9], poly[1:]])


def test_a_slow_anti_stable_pole_is_moved_out_and_the_numerator_refitted():
    agent = _learner()
    b = agent.basis
    lead_in = 100
    theta = _slow_anti_stable_theta(b)
    assert b.inverse_denominator(theta).n_pre > lead_in
    rng = np.random.default_rng(0)
    w = np.cumsum(rng.standard_normal(600)) * 1e-3
    e_tilde = b.apply(theta, w) + 1e-6 * rng.standard_normal(600)
    projected, changed = agent._within_lead_in(theta, w, e_tilde, lead_in)
    assert changed
    inv_b = b.inverse_denominator(projected)
    outside = np.abs(inv_b.poles[np.abs(inv_b.poles) > 1])
    assert np.isclose(np.min(outside), (1 / PREACTUATION_TAIL) ** (1 / lead_in), rtol=1e-6)
    assert np.min(outside) ** -lead_in <= PREACTUATION_TAIL * (1 + 1e-6)
    # the numerator is the least-squares fit for that denominator: no other numerator predicts better
    J = agent.predicted_cost(projected, w, e_tilde)
    for k in range(b.n_a):
        for factor in (0.99, 1.01):
            other = projected.copy()
            other[k] *= factor
            assert agent.predicted_cost(other, w, e_tilde) >= J
    # a theta that already fits, and a polynomial basis, are left alone
    assert agent._within_lead_in(projected, w, e_tilde, lead_in) == (projected, False)
    assert not agent._within_lead_in(theta, w, e_tilde, None)[1]
    _, poly_env = R._envs(1, "polynomial", 0.0)
    poly_agent = learners.IVFeedforward.for_env(poly_env)
    assert not poly_agent._within_lead_in(np.ones(5), w, e_tilde, lead_in)[1]


@pytest.mark.slow
def test_no_trial_cuts_its_preactuation_on_a_stage_whose_first_estimate_would():
    """Stage 174: the first IV estimate from feedback-only data puts a pole of B^-1 at |z| ~ 1.0002 (35930
    samples of pre-actuation, 120 available); with the safeguard no trial is cut and IV-optimal reaches
    the oracle noise-free (before: 24x at trial 5, rising)."""
    run = R.run_learner("IV-optimal rational", 174, 0.0, seed=0)
    m = R.learner_metrics(run, False)
    assert m["ratio_judged"] <= 1.1 and m["max_rise"] <= 1.2, m
    clean, env = R._envs(174, "rational", 0.0)
    records = learners.run(env, learners.IVFeedforward.for_env(env, optimal=True), 4, seed=0)
    tails = [env.unwrapped.basis.inverse_denominator(rec["theta"]).poles for rec in records[1:]]
    assert all(float(np.min(np.abs(p[np.abs(p) > 1]), initial=np.inf)) ** -120 <= PREACTUATION_TAIL * 1.001
               for p in tails)


def test_the_polish_searches_within_the_lead_in():
    """The projected Levenberg-Marquardt of the polish stays in the set whose pre-actuation fits and finds
    a lower cost there than the projection of the unconstrained optimum (theta itself here)."""
    from learners import nls
    from learners.iv import _cut_tail

    agent = _learner()
    b = agent.basis
    lead_in = 100
    theta = _slow_anti_stable_theta(b)
    rng = np.random.default_rng(0)
    w = np.cumsum(rng.standard_normal(600)) * 1e-3
    e_tilde = b.apply(theta, w) + 1e-6 * rng.standard_normal(600)
    project = agent._polish_projection(w, e_tilde, lead_in)
    start = project(theta)
    assert start is not None and start is not theta
    assert project(start) is start  # a theta in the set is its own projection
    polished, _ = nls.levenberg_marquardt(agent._prediction(w, e_tilde), start, project=project)
    assert _cut_tail(b.inverse_denominator(polished).poles, lead_in) <= PREACTUATION_TAIL * (1 + 1e-6)
    assert agent.predicted_cost(polished, w, e_tilde) < 0.9 * agent.predicted_cost(start, w, e_tilde)
    assert agent._polish_projection(w, e_tilde, None) is None
