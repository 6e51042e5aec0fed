"""Tests of ``learners.IVFeedforward``: data-driven (instrumental-variable) iterative feedforward tuning.

Convergence and cost relative to the oracle, the optimal variant, extrapolation to another task, exact
recovery of a plant inverse that lies in the basis, unbiasedness under measurement noise (and the bias of
plain least squares), and proof by construction that the learner never reads the true plant.
"""

from __future__ import annotations

import copy
import types

import gymnasium as gym
import numpy as np
import pytest
from learners_common import (
    EXACT_B,
    EXACT_D,
    EXACT_M,
    NOISE,
    SEED,
    TS,
    WAFER_ID,
    Poison,
    attributes_read_by,
    costs,
    exact_env,
    feedback_cost,
    iv_records,
    manual_run,
    oracle_result,
    reachable_private,
    wafer_env,
)

import learners
from ratff_gym import Polynomial, Rational, plants
from ratff_gym.tasks import TASKS

BASIS_NAMES = ["polynomial", "rational"]


def ratios(records, basis: str) -> np.ndarray:
    """Trial costs divided by the oracle cost of the basis."""
    return costs(records) / oracle_result(basis)[1]


# ---------------------------------------------------------------------- convergence (noise 1e-8)
@pytest.mark.parametrize("basis", BASIS_NAMES)
def test_iv_converges_in_one_trial(basis):
    """Measured cost/oracle for trials 1..5: polynomial 1.34 (constant), rational 3.40, 3.41, 3.25, 3.24, 3.25."""
    c = costs(iv_records(basis))
    assert c[1] <= 1.1 * np.min(c[1:6])
    assert np.max(c[1:6]) <= 1.1 * np.min(c[1:6])  # nothing left to learn after the first update
    assert c[1] / feedback_cost() < 1e-6  # from 6.7e-3 to ~1e-9 (about seven decades) in one trial


@pytest.mark.parametrize("basis, low, high", [("polynomial", 1.0, 1.5), ("rational", 1.0, 4.5)])
def test_plain_iv_relative_to_the_oracle(basis, low, high):
    """Plain IV is consistent but not optimal: its fixed point is not the basis optimum
    (the module doc of learners.iv)."""
    r = ratios(iv_records(basis), basis)[1:]
    assert np.all(r >= low * (1 - 1e-3)), r  # nobody beats the oracle (noise 1e-8 adds, it cannot subtract much)
    assert np.all(r <= high), r


def test_rational_iv_beats_polynomial_iv():
    """Measured cost ratio rational/polynomial ~0.12 on every trial after the first update."""
    poly, rat = costs(iv_records("polynomial")), costs(iv_records("rational"))
    np.testing.assert_array_less(rat[1:], 0.5 * poly[1:])


def test_first_update_starts_from_least_squares():
    """At theta = 0 the denominator instruments vanish: the first update starts with a least-squares step."""
    for basis in BASIS_NAMES:
        records = iv_records(basis)
        assert records[0]["ls_start"] is True
        assert records[0]["instruments"] == "eq. 14"
        assert all(r["status"] == "converged" for r in records), [r["status"] for r in records]
        assert not any(r["rejected"] for r in records)


@pytest.mark.parametrize("basis", BASIS_NAMES)
def test_optimal_iv_reaches_the_oracle(basis):
    """optimal=True polishes from the second trial of a task on; measured trial-3 cost/oracle ~1.001
    (polynomial) and ~1.01 (rational)."""
    r = ratios(iv_records(basis, optimal=True), basis)
    assert np.all(r[3:] <= 1.1), r
    assert np.all(r[1:] >= 1 - 1e-3), r
    np.testing.assert_allclose(r[1:3], ratios(iv_records(basis), basis)[1:3], rtol=1e-9)  # plain IV before that


def test_learning_gain_quarters_the_cost_per_trial():
    """Polynomial, noise-free, gain 0.5: theta closes half the gap to the fixed point per trial, so the excess
    cost falls by 4 per trial (measured 1.084e7, 2.710e6, 6.775e5, 1.694e5 x oracle)."""
    env = wafer_env("polynomial", 0.0)
    c = costs(learners.run(env, learners.IVFeedforward.for_env(env, gain=0.5), 5, seed=SEED))
    floor = costs(iv_records("polynomial", False, 0.0))[-1]
    np.testing.assert_allclose((c[1:] - floor) / (c[:-1] - floor), 0.25, rtol=1e-3)


def test_rational_iv_from_a_mass_guess():
    """A physically motivated start (the mass roughly known, B = 1) must converge like the start from 0."""
    env = wafer_env("rational", 0.0)
    theta0 = np.zeros(7)
    theta0[1] = 12.0
    c = costs(learners.run(env, learners.IVFeedforward.for_env(env, theta0=theta0), 3, seed=SEED))
    assert c[2] <= 5 * oracle_result("rational")[1]


def test_polynomial_iv_from_a_mass_guess():
    """The same start with the polynomial basis converges in one trial (measured 1.342 x oracle)."""
    env = wafer_env("polynomial", 0.0)
    theta0 = np.array([0.0, 12.0, 0.0, 0.0, 0.0])
    c = costs(learners.run(env, learners.IVFeedforward.for_env(env, theta0=theta0), 3, seed=SEED))
    assert np.all(c[1:] <= 1.5 * oracle_result("polynomial")[1])


def test_iv_uses_the_env_weight():
    """A weight vector of ones gives exactly the scalar-weight run; a ramp weight (0.1 -> 2) converges to
    1.38 x its weighted oracle in one trial; with a weight that only counts the settling after the move,
    plain IV is far from that oracle (measured 8.7e5 x) but optimal IV reaches it (measured 1.0000)."""
    N = wafer_env().unwrapped.N
    ones = gym.make(WAFER_ID, basis=Polynomial(), weight=np.ones(N))
    records = learners.run(ones, learners.IVFeedforward.for_env(ones), 3, seed=SEED)
    for a, b in zip(records, iv_records("polynomial", False, 0.0)[:3], strict=True):
        np.testing.assert_array_equal(a["theta"], b["theta"])
    ramp = gym.make(WAFER_ID, basis=Polynomial(), weight=np.linspace(0.1, 2.0, N))
    best = learners.oracle(ramp)[1]
    c = costs(learners.run(ramp, learners.IVFeedforward.for_env(ramp), 3, seed=SEED))
    assert np.all(c[1:] <= 1.5 * best) and np.all(c[1:] >= best * (1 - 1e-9))
    tail = gym.make(WAFER_ID, basis=Polynomial(), weight=np.where(np.arange(N) >= N // 2, 1.0, 0.0))
    best = learners.oracle(tail)[1]
    c = costs(learners.run(tail, learners.IVFeedforward.for_env(tail, optimal=True), 4, seed=SEED))
    assert c[3] <= 1.01 * best


# ---------------------------------------------------------------------- noise-free
@pytest.mark.parametrize("basis, expected", [("polynomial", 1.342), ("rational", 3.25)])
def test_noise_free_plain_iv_is_a_fixed_point_above_the_oracle(basis, expected):
    """Noise-free: plain IV sits at 1.342 x (polynomial) and 3.25 x (rational) the oracle from trial 1 on."""
    r = ratios(iv_records(basis, noise_std=0.0), basis)[1:]
    assert np.ptp(r) <= 1e-5 * r[0]
    assert r[0] == pytest.approx(expected, rel=0.03)


@pytest.mark.parametrize("basis", BASIS_NAMES)
def test_noise_free_optimal_iv_equals_the_oracle(basis):
    """Noise-free optimal IV: cost/oracle 1.0000 from trial 3 (measured 1 + 6e-7 at worst)."""
    r = ratios(iv_records(basis, optimal=True, noise_std=0.0), basis)
    assert np.all(np.abs(r[3:] - 1) <= 1e-4), r


# ---------------------------------------------------------------------- extrapolation
@pytest.mark.parametrize("basis", BASIS_NAMES)
def test_theta_learned_on_r1_extrapolates_to_r2(basis):
    """Measured normalised cost on r2 with theta learned on r1: 2.6e-8 (polynomial), 5.8e-9 (rational)."""
    theta = iv_records(basis)[-1]["theta"]
    _, r2 = TASKS["wafer"].pair(TS)
    env = wafer_env(basis)
    _, info = env.reset(seed=SEED, options={"reference": r2})
    fb2 = info["feedback_cost"]
    np.testing.assert_array_equal(env.unwrapped.reference, r2)
    assert fb2 == pytest.approx(3.13e-3, rel=0.01)  # another task: about half the feedback-only cost of r1
    _, reward, _, _, info = env.step(theta)
    assert info["cost"] <= 1e-3 * fb2
    assert info["normalized_cost"] == pytest.approx(info["cost"] / fb2)


def test_run_switches_task_and_keeps_theta():
    """learners.run(references=[r1]*3 + [r2]*3): the first trial on r2 applies the theta learned from the
    three trials on r1, exactly as a run that stays on r1 does (no re-initialisation)."""
    r1, r2 = TASKS["wafer"].pair(TS)
    env = wafer_env("rational")
    records = learners.run(env, learners.IVFeedforward.for_env(env), 6, seed=SEED, references=[r1] * 3 + [r2] * 3)
    np.testing.assert_array_equal(records[3]["theta"], iv_records("rational")[3]["theta"])
    assert np.all(records[3]["theta"] != 0)
    nc = np.array([r["normalized_cost"] for r in records])
    assert nc[3] <= 1e-3  # already three decades below r2's feedback-only cost
    assert np.max(nc[4:]) <= 1.5 * nc[3]  # and re-learning on r2 does not make it worse


# ---------------------------------------------------------------------- exactness
def test_exact_polynomial_inverse_is_recovered():
    """P = 1/(m xi^2 + d xi): IV recovers theta* = [d, m] in one trial and the cost falls to round-off."""
    env = exact_env(Polynomial([1, 2]))
    fb = env.unwrapped.feedback_cost
    records = learners.run(env, learners.IVFeedforward.for_env(env), 3, seed=SEED)
    c = costs(records)
    assert np.all(c[1:] < 1e-10 * fb), c / fb  # measured 2.7e-23 x feedback-only
    np.testing.assert_allclose(records[1]["theta"], [EXACT_D, EXACT_M], rtol=1e-6)


def test_exact_rational_inverse_is_recovered():
    """P = (1 + b xi)/(m xi^2 + d xi): IV with Rational([1, 2], [1]) recovers [d, m, b] in one trial."""
    env = exact_env(Rational([1, 2], [1]), b=EXACT_B)
    fb = env.unwrapped.feedback_cost
    records = learners.run(env, learners.IVFeedforward.for_env(env), 3, seed=SEED)
    c = costs(records)
    assert np.all(c[1:] < 1e-10 * fb), c / fb  # measured 3.2e-23 x feedback-only
    np.testing.assert_allclose(records[1]["theta"], [EXACT_D, EXACT_M, EXACT_B], rtol=1e-6)


def test_exact_inverse_with_a_superfluous_denominator_is_recovered():
    """The same P = 1/(m xi^2 + d xi) learned with Rational([1, 2], [1]) (true b1 = 0, oracle 2.7e-23)."""
    env = exact_env(Rational([1, 2], [1]))
    fb = env.unwrapped.feedback_cost
    records = learners.run(env, learners.IVFeedforward.for_env(env), 3, seed=SEED)
    assert np.all(costs(records)[1:] < 1e-10 * fb)
    np.testing.assert_allclose(records[-1]["theta"][:2], [EXACT_D, EXACT_M], rtol=1e-6)


# ---------------------------------------------------------------------- noise: IV unbiased, LS biased
#: Measurement noise of the bias study (m): large enough for the errors-in-variables bias of LS to show.
BIAS_NOISE = 1e-7


def _first_update(env, method: str, seed: int) -> np.ndarray:
    """theta after one update from theta = 0 (the theta applied in trial 1)."""
    agent = learners.IVFeedforward.for_env(env, method=method)
    return learners.run(env, agent, 2, seed=seed)[1]["theta"]


def _bias_z(method: str, n_seeds: int) -> np.ndarray:
    """(mean over noise seeds - noise-free value) / standard error, per parameter of Polynomial()."""
    reference = _first_update(wafer_env("polynomial", 0.0), method, 0)
    env = wafer_env("polynomial", BIAS_NOISE)
    thetas = np.array([_first_update(env, method, 100 + s) for s in range(n_seeds)])
    se = thetas.std(axis=0, ddof=1) / np.sqrt(n_seeds)
    return (thetas.mean(axis=0) - reference) / se


def _looks_unbiased(z: np.ndarray) -> bool:
    """Every parameter within 2 standard errors of its noise-free value, and mean z^2 (chi-square per
    degree of freedom, ~1 for an unbiased estimator) at most 2."""
    return bool(np.max(np.abs(z)) <= 2.0 and np.mean(z**2) <= 2.0)


@pytest.fixture(scope="module")
def bias_8():
    return {m: _bias_z(m, 8) for m in ("iv", "ls")}


def test_iv_is_unbiased_under_noise(bias_8):
    """8 seeds at 1e-7 m: measured z = [-1.13, -0.22, -0.90, -0.55, -0.40], mean z^2 0.52."""
    z = bias_8["iv"]
    assert _looks_unbiased(z), z


def test_least_squares_is_biased_under_noise(bias_8):
    """The same check fails for plain LS (method='ls'): measured z = [100, -4.6, 133, -7.3, 2250]."""
    z = bias_8["ls"]
    assert not _looks_unbiased(z), z
    assert np.max(np.abs(z)) >= 20, z
    assert abs(z[1]) >= 3, z  # even the mass a2 is off (by ~1.2e-6 relative)


@pytest.mark.slow
def test_iv_unbiased_and_ls_biased_over_20_seeds():
    """20 seeds: measured IV z = [-0.07, 0.43, -0.31, 0.56, 0.53]; LS z = [176, -7.9, 234, -11.6, 1679]."""
    z_iv, z_ls = _bias_z("iv", 20), _bias_z("ls", 20)
    assert _looks_unbiased(z_iv), z_iv
    assert np.max(np.abs(z_iv)) <= 1.5, z_iv
    assert not _looks_unbiased(z_ls), z_ls
    assert np.max(np.abs(z_ls)) >= 50 and abs(z_ls[1]) >= 4, z_ls


# ---------------------------------------------------------------------- IV never touches the true plant
def test_poison_catches_a_reader():
    """The Poison really fails on access (so the tests below mean something)."""
    env = wafer_env("polynomial")
    env.unwrapped._runner = Poison("env._runner")
    with pytest.raises(AssertionError, match="_runner.loop"):
        env.unwrapped.controller  # noqa: B018
    with pytest.raises(AssertionError, match="env._runner"):
        learners.IVFeedforward.for_env(env)


@pytest.mark.parametrize("basis", BASIS_NAMES)
def test_iv_holds_no_reference_to_the_true_plant(basis):
    env = wafer_env(basis)
    agent = learners.IVFeedforward.for_env(env)
    learners.run(env, agent, 2, seed=SEED)
    assert reachable_private(agent, env) == []
    # the walk does find what it looks for, however deeply it is held
    u = env.unwrapped
    task = u._task
    holder = types.SimpleNamespace(a=[{"k": (u._runner.loop.SP,)}], f=lambda: task)
    assert sorted(reachable_private(holder, env)) == ["loop.SP", "task"]


@pytest.mark.parametrize("basis", BASIS_NAMES)
def test_for_env_reads_only_the_public_attributes(basis):
    """IVFeedforward.for_env reads controller, Ts, basis, weight and the trial length N from the env,
    nothing else."""
    read = attributes_read_by(learners.IVFeedforward.for_env, wafer_env(basis))
    assert read == {"controller", "Ts", "basis", "weight", "N"}


@pytest.fixture(scope="module")
def iv_theta_sequences():
    """theta sequences of rational IV on the default env (noise 1e-8, 4 trials) built four ways."""
    env = wafer_env("rational")
    u = env.unwrapped
    basis, controller, Ts, weight = copy.deepcopy(u.basis), copy.deepcopy(u.controller), float(u.Ts), u.weight
    # an env with another true plant but the same controller, Ts and basis: an honest learner cannot tell
    other_plant = plants.WAFER.perturbed(mass=1.3, stiffness=0.7, damping=2.0).plant()
    other = gym.make(WAFER_ID, plant=other_plant, controller=plants.wafer_stage_controller(), basis=Rational(),
                     noise_std=NOISE)
    agents = {
        "for_env": learners.IVFeedforward.for_env(env),
        "copies": learners.IVFeedforward(basis, controller, Ts, weight=weight),
        "other_env": learners.IVFeedforward.for_env(other),
    }
    out = {name: [r["theta"] for r in learners.run(env, a, 4, seed=SEED)] for name, a in agents.items()}
    out["poisoned"] = manual_run(env, learners.IVFeedforward.for_env(env), 4, SEED)
    return out


@pytest.mark.parametrize("name", ["copies", "other_env", "poisoned"])
def test_iv_sees_only_controller_basis_and_data(iv_theta_sequences, name):
    """Built from copies of the public attributes, from an env with another plant, or run with the
    simulator poisoned during act/observe: identical theta sequences."""
    ref = iv_theta_sequences["for_env"]
    assert np.any(ref[1] != 0)
    for k, (a, b) in enumerate(zip(iv_theta_sequences[name], ref, strict=True)):
        np.testing.assert_array_equal(a, b, err_msg=f"trial {k}")


# ---------------------------------------------------------------------- cross-fitted cost estimates
def test_cross_cost_removes_the_noise_energy():
    """At noise 1e-7 the squared predicted error of one trial's data carries ||(C(theta)/C_j) S v||^2
    (measured 1.6e-8 m^2 at the oracle theta, whose true cost is 2.9e-11); the cross product of two
    trials' data is unbiased (measured -2.1e-10): at least 20x closer to the true cost at every theta
    (measured 66x, 47x and 5700x; the margin depends on the thetas the two trials were taken at, which
    the learner chose)."""
    from learners import nls
    from learners.iv import IDENTITY

    env = wafer_env("rational", 1e-7)
    clean = wafer_env("rational", 0.0)
    theta_o, _ = oracle_result("rational")
    agent = learners.IVFeedforward.for_env(env)
    learners.run(env, agent, 3, seed=SEED)
    (w1, e1), (w2, e2) = [(d.w, d.e_tilde) for d in agent._data if not d.feedback_only][:2]
    p1, p2 = (nls.Prediction(agent.basis, IDENTITY, w, e, np.zeros_like(e)) for w, e in ((w1, e1), (w2, e2)))
    for theta in (theta_o, 1.01 * theta_o, agent.theta):
        clean.reset(seed=SEED)
        true = clean.step(theta)[4]["cost"]
        assert abs(nls.cross_cost(p1, p2, theta) - true) <= abs(p1.cost(theta) - true) / 20


def test_cross_levenberg_marquardt_on_one_data_set_is_levenberg_marquardt():
    """With the same data twice the cross cost is the sum of squares: both solvers reach the noise-free
    rational optimum from plain IV's fixed point (3.25 x oracle)."""
    from learners import nls
    from learners.iv import IDENTITY

    env = wafer_env("rational", 0.0)
    agent = learners.IVFeedforward.for_env(env)
    learners.run(env, agent, 2, seed=SEED)
    w, e = agent._data[-1].w, agent._data[-1].e_tilde
    pred = nls.Prediction(agent.basis, IDENTITY, w, e, np.zeros_like(e))
    _, rec_lm = nls.levenberg_marquardt(pred, agent.theta)
    _, rec_x = nls.cross_levenberg_marquardt(pred, pred, agent.theta)
    best = oracle_result("rational")[1]
    assert rec_x["predicted_cost"] == pytest.approx(rec_lm["predicted_cost"], rel=1e-3)
    assert rec_x["predicted_cost"] <= 1.01 * best
