"""Tests of the model-based learners ``learners.BasisILC``, ``ExtendedFIR`` and ``LiftedILC``.

Robust convergence with a 10 %-wrong model on the wafer stage, consistency with the oracle when the model
is exact, the Bolder et al. section V comparison (rational vs FIR vs extended FIR with extrapolation to a
second reference), lifted ILC, the non-collocated stage, and that ILC uses only its explicit model.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from learners_common import (
    BOLDER_ID,
    NOISE,
    NONCOLLOCATED_ID,
    SEED,
    TS,
    WAFER_ID,
    attributes_read_by,
    costs,
    feedback_cost,
    ilc_records,
    iv_records,
    manual_run,
    normalized,
    oracle_result,
    reachable_private,
    wafer_env,
    wrong_wafer_model,
)

import learners
from ratff_gym import FreeSignal, Polynomial, Rational, plants
from ratff_gym.tasks import TASKS

BASIS_NAMES = ["polynomial", "rational"]


def never_blows_up(c: np.ndarray, start: int = 3, factor: float = 2.0) -> bool:
    """No trial from ``start`` on costs more than ``factor`` times the best trial before it."""
    return all(c[k] <= factor * np.min(c[:k]) for k in range(start, c.size))


def max_rise(c: np.ndarray, start: int = 1) -> float:
    """Largest trial-to-trial cost ratio c[k+1]/c[k] for k >= start."""
    return float(np.max(c[start + 1 :] / c[start:-1]))


# ---------------------------------------------------------------------- wafer stage, 10 %-wrong model
@pytest.mark.parametrize("basis", BASIS_NAMES)
def test_ilc_with_a_wrong_model_never_blows_up(basis):
    c = costs(ilc_records(basis))
    assert never_blows_up(c), c / feedback_cost()
    assert not any(r["rejected"] for r in ilc_records(basis))  # measured: the safeguard is never needed


@pytest.mark.parametrize("basis", BASIS_NAMES)
def test_ilc_with_a_wrong_model_gains_four_decades_by_trial_10(basis):
    """Measured cost[10]/feedback: 1.27e-7 (polynomial), 9.2e-8 (rational; its update falls back to
    Levenberg-Marquardt from trial 5 on)."""
    c = costs(ilc_records(basis))
    assert c[10] / feedback_cost() <= 1e-4
    assert np.all(np.diff(c[:4]) < 0)  # the first trials improve monotonically


@pytest.mark.parametrize("basis", BASIS_NAMES)
def test_ilc_needs_more_trials_than_iv(basis):
    """IV converges in one trial from data; ILC with a wrong model needs several. Measured cost[1]: ILC
    3.9e-3 (polynomial) and 3.6e-3 (rational) x feedback, IV 1.2e-7 and 1.5e-8: ratios 3e4 and 2e5;
    cost[2] ratios 340 and 1450."""
    ilc, iv = costs(ilc_records(basis)), costs(iv_records(basis))
    assert ilc[1] >= 100 * iv[1]
    assert ilc[2] >= 10 * iv[2]


def test_polynomial_ilc_ends_where_iv_does():
    """Both learners reach a similar final performance with the polynomial basis (measured 1.27e-7 vs
    1.24e-7 normalised)."""
    assert costs(ilc_records("polynomial"))[-1] <= 2 * costs(iv_records("polynomial"))[-1]


@pytest.mark.parametrize("basis", BASIS_NAMES)
def test_basis_ilc_extrapolates_to_a_second_reference(basis):
    """theta learned on r1 with the wrong model, applied to r2: measured 2.6e-8 (polynomial), 3.9e-8
    (rational) normalised."""
    _, r2 = TASKS["wafer"].pair(TS)
    env = wafer_env(basis)
    env.reset(seed=SEED, options={"reference": r2})
    info = env.step(ilc_records(basis)[-1]["theta"])[4]
    assert info["normalized_cost"] <= 1e-3


def test_default_trust_region():
    """wdf defaults to 0 for a polynomial basis and to a positive trust region (``default_wdf()``, a
    multiple of weight max|SP_hat|^2) for a rational one."""
    model = wrong_wafer_model()
    poly = learners.BasisILC.for_env(wafer_env("polynomial"), model=model)
    rat = learners.BasisILC.for_env(wafer_env("rational"), model=model)
    assert poly.wdf == 0.0
    assert rat.wdf > 0 and rat.wdf == pytest.approx(rat.default_wdf())
    assert learners.BasisILC.for_env(wafer_env("rational"), model=model, wdf=0.0).wdf == 0.0


# ---------------------------------------------------------------------- exact model: ILC is the oracle
def test_polynomial_ilc_with_the_true_model_is_the_oracle_in_one_trial():
    """With SP_hat = SP the polynomial update is the oracle's linear least squares (measured 1.0003 x
    oracle at trial 1, noise 1e-8)."""
    env = wafer_env("polynomial")
    records = learners.run(env, learners.BasisILC.for_env(env, model=plants.WAFER.plant()), 3, seed=SEED)
    r = costs(records)[1:] / oracle_result("polynomial")[1]
    assert np.all(r <= 1.01) and np.all(r >= 1 - 1e-3), r


def test_rational_ilc_with_the_true_model_and_no_trust_region_reaches_the_oracle():
    """Rational, exact model, wdf = 0: measured 1.017, 1.010, 1.005 x oracle for trials 1-3. (With the
    paper's fixed default trust region, ``trust_region="fixed"``, the same run is slow: 540, 25, 21 x
    oracle; the adaptive one loosens it: 533, 1.04, 1.01, see ``test_ilc_trust_region``.)"""
    env = wafer_env("rational")
    agent = learners.BasisILC.for_env(env, model=plants.WAFER.plant(), wdf=0.0)
    r = costs(learners.run(env, agent, 3, seed=SEED))[1:] / oracle_result("rational")[1]
    assert np.all(r <= 1.1) and np.all(r >= 1 - 1e-3), r


# ---------------------------------------------------------------------- Bolder et al. section V
BOLDER_SWITCH = 48
BOLDER_TRIALS = 80


def _bolder_learners():
    model = plants.BOLDER.perturbed(1.1, 0.9, 1.1).plant()
    opts = {"weight": 1e3, "wf": 0.0, "wdf": 0.0}
    return {
        "FIR": (Polynomial([1, 2, 3, 4], tau=1.0), lambda env: learners.BasisILC.for_env(env, model=model, **opts)),
        "extended FIR": (Rational([1, 2], [1, 2], tau=1.0),
                         lambda env: learners.ExtendedFIR.for_env(env, model=model, **opts)),
        "rational": (Rational([1, 2], [1, 2], tau=1.0),
                     lambda env: learners.BasisILC.for_env(env, model=model, **opts)),
    }


@pytest.fixture(scope="module")
def bolder():
    """{learner: normalised costs} of Bolder's set-up: r1 for 48 trials, then r2 (80 trials, noise off;
    about 5 s in all)."""
    r1, r2 = TASKS["bolder"].pair(1e-3)
    refs = [r1] * BOLDER_SWITCH + [r2] * (BOLDER_TRIALS - BOLDER_SWITCH)
    out = {}
    for name, (basis, factory) in _bolder_learners().items():
        env = gym.make(BOLDER_ID, basis=basis, reference=r1)
        assert env.unwrapped.noise_std == 0.0
        records = learners.run(env, factory(env), BOLDER_TRIALS, seed=SEED, references=refs)
        out[name] = normalized(records)
        out[name + " records"] = records
    return out


def test_fir_and_extended_fir_are_one_least_squares_per_trial(bolder):
    assert bolder["FIR records"][0]["iterations"] == 1
    assert all(r["iterations"] == 1 for r in bolder["extended FIR records"])  # one least squares per trial


def test_bolder_rational_beats_fir_beats_extended_fir(bolder):
    """Normalised cost at trial 47 (last on r1), measured: rational 2.2e-4 < FIR 7.9e-3 < extended FIR 1.0e-2."""
    k = BOLDER_SWITCH - 1
    rat, fir, efir = bolder["rational"][k], bolder["FIR"][k], bolder["extended FIR"][k]
    assert rat <= 0.2 * fir, (rat, fir)
    assert fir <= 0.9 * efir, (fir, efir)
    assert rat <= 1e-3


def test_bolder_all_extrapolate_to_r2(bolder):
    """Right after the switch (trial 48), measured: FIR 9.5e-3, extended FIR 9.9e-3, rational 2.9e-4; all
    stay far below feedback only on r2."""
    for name in ("FIR", "extended FIR", "rational"):
        nc = bolder[name]
        assert nc[BOLDER_SWITCH] <= 5e-2, (name, nc[BOLDER_SWITCH])
        assert np.max(nc[BOLDER_SWITCH:]) <= 5e-2, name
    assert bolder["rational"][BOLDER_SWITCH] < min(bolder["FIR"][BOLDER_SWITCH], bolder["extended FIR"][BOLDER_SWITCH])


def test_bolder_learning_is_stable(bolder):
    for name in ("FIR", "extended FIR", "rational"):
        r1_part = bolder[name][:BOLDER_SWITCH]
        assert never_blows_up(r1_part), name
        assert r1_part[-1] <= 0.05 * r1_part[0], name


# ---------------------------------------------------------------------- lifted ILC
@pytest.fixture(scope="module")
def lifted():
    env = gym.make(WAFER_ID, basis=FreeSignal(), noise_std=NOISE)
    records = learners.run(env, learners.LiftedILC.for_env(env, model=wrong_wafer_model()), 9, seed=SEED)
    return env, records


def test_lifted_ilc_with_a_wrong_model_converges(lifted):
    """Measured normalised costs: 1, 5.2e-3, 1.2e-4, 1.8e-5, 8.7e-6, 5.7e-6, 4.3e-6, 3.4e-6, 2.9e-6."""
    env, records = lifted
    nc = normalized(records)
    assert nc[8] <= 1e-4  # four decades within 8 updates (measured 2.9e-6)
    assert nc[3] <= 1e-2  # two decades within 3 (measured 1.8e-5)
    assert np.all(np.diff(nc) < 0), nc
    assert records[1]["theta"].shape == (env.unwrapped.N,)  # theta is f itself


def test_lifted_ilc_does_not_extrapolate(lifted):
    """f learned for r1 is no feedforward for r2 (measured 1.02 x r2's feedback-only cost), unlike a basis."""
    env, records = lifted
    _, r2 = TASKS["wafer"].pair(TS)
    env.reset(seed=SEED, options={"reference": r2})
    info = env.step(records[-1]["theta"])[4]
    assert info["normalized_cost"] >= 0.1


# ---------------------------------------------------------------------- non-collocated stage
def _noncollocated_model():
    W = plants.WAFER
    return plants.TwoMass(W.m1 * 1.1, W.m2 * 1.1, W.k * 0.9, W.c * 1.1, sensor=1.3).plant()


#: Every deterministic learner on the non-collocated stage: name -> (basis, agent factory given env and model).
NONCOLLOCATED_LEARNERS = {
    ("IV", "polynomial"): (Polynomial, lambda env, model: learners.IVFeedforward.for_env(env)),
    ("IV", "rational"): (Rational, lambda env, model: learners.IVFeedforward.for_env(env)),
    ("IV-optimal", "polynomial"): (Polynomial, lambda env, model: learners.IVFeedforward.for_env(env, optimal=True)),
    ("IV-optimal", "rational"): (Rational, lambda env, model: learners.IVFeedforward.for_env(env, optimal=True)),
    ("ILC", "polynomial"): (Polynomial, lambda env, model: learners.BasisILC.for_env(env, model=model)),
    ("ILC", "rational"): (Rational, lambda env, model: learners.BasisILC.for_env(env, model=model)),
    ("extended FIR", "rational"): (Rational, lambda env, model: learners.ExtendedFIR.for_env(env, model=model)),
    ("lifted ILC", "free"): (FreeSignal, lambda env, model: learners.LiftedILC.for_env(env, model=model)),
}


@pytest.fixture(scope="module")
def noncollocated():
    """{(learner, basis): records} of 20 trials on the non-collocated stage (noise 1e-8, 10 %-wrong model)."""
    model = _noncollocated_model()
    out = {}
    for key, (basis, make_agent) in NONCOLLOCATED_LEARNERS.items():
        env = gym.make(NONCOLLOCATED_ID, basis=basis(), noise_std=NOISE)
        out[key] = learners.run(env, make_agent(env, model), 20, seed=SEED)
    return out


@pytest.mark.parametrize("key", list(NONCOLLOCATED_LEARNERS), ids=lambda k: " ".join(k))
def test_noncollocated_cost_never_grows_by_more_than_20_percent(noncollocated, key):
    """After the first update no trial costs more than 1.2 x the trial before. Measured max ratio (seed 1):
    IV polynomial 1.000, IV rational 1.059, IV-optimal 1.001 / 1.082, ILC polynomial 1.000, ILC rational
    0.97, extended FIR 1.000, lifted ILC 0.93 (seeds 2-4: IV rational at most 1.09)."""
    nc = normalized(noncollocated[key])
    assert max_rise(nc) <= 1.2, nc
    assert nc[-1] <= 1e-3, nc


def test_noncollocated_iv_refuses_steps_that_raise_the_predicted_cost(noncollocated):
    """What keeps rational IV from fluctuating at the noise floor: near the floor a new IV estimate can be
    worse than the theta just applied (plain IV's fixed point is no minimiser), and the step check refuses
    or shortens it. Without the check this run rose 1.67x from trial 4 to 5."""
    records = noncollocated["IV", "rational"]
    steps = [r["step"] for r in records[1:]]
    assert records[0].get("step") is None  # feedback-only data: no check (their noise is amplified)
    assert min(steps) < 1.0 and all(0.0 <= s <= 1.0 for s in steps), steps


@pytest.mark.parametrize("learner", ["IV", "IV-optimal", "ILC"])
def test_noncollocated_rational_no_worse_than_polynomial(noncollocated, learner):
    """After convergence (trial 19) rational is no worse. Measured normalised cost at trial 19: IV
    rational 8.1e-12 vs polynomial 8.7e-8; IV-optimal 5.7e-12 vs 6.2e-8; ILC polynomial 6.4e-8, which
    rational ILC reaches since its trust region judges each step by the model error measured at the
    step's size (holding the largest error of the task it ended at 1.5e-7)."""
    rational, polynomial = (normalized(noncollocated[learner, b]) for b in ("rational", "polynomial"))
    assert rational[-1] <= polynomial[-1]


# ---------------------------------------------------------------------- ILC uses only its explicit model
def test_ilc_holds_its_model_not_the_true_plant():
    env = wafer_env("rational")
    agent = learners.BasisILC.for_env(env, model=wrong_wafer_model())
    learners.run(env, agent, 2, seed=SEED)
    assert reachable_private(agent, env) == []
    assert agent.model_loop is not env.unwrapped._runner.loop
    z = np.exp(1j * 2 * np.pi * 200 * TS)  # near the flexible mode the 10 % errors are large
    true_sp, model_sp = env.unwrapped._runner.loop.SP.freqresp(z), agent.model_loop.SP.freqresp(z)
    assert abs(model_sp - true_sp) > 0.1 * abs(true_sp)


def test_for_env_reads_only_the_public_attributes():
    """BasisILC/ExtendedFIR.for_env read controller, Ts, basis and weight; LiftedILC.for_env also N."""
    model = wrong_wafer_model()
    public = {"controller", "Ts", "basis", "weight", "N"}
    for cls, env in ((learners.BasisILC, wafer_env("rational")), (learners.ExtendedFIR, wafer_env("rational")),
                     (learners.LiftedILC, gym.make(WAFER_ID, basis=FreeSignal()))):
        read = attributes_read_by(lambda e, cls=cls: cls.for_env(e, model=model), env)
        assert read <= public and {"controller", "Ts"} <= read, (cls.__name__, read)


@pytest.fixture(scope="module")
def ilc_theta_sequences():
    """theta sequences of polynomial BasisILC (wrong model) on the default env built three ways."""
    model = wrong_wafer_model()
    env = wafer_env("polynomial")
    other = gym.make(WAFER_ID, plant=plants.WAFER.perturbed(mass=1.3, stiffness=0.7, damping=2.0).plant(),
                     controller=plants.wafer_stage_controller(), basis=Polynomial(), noise_std=NOISE)
    agents = {"for_env": learners.BasisILC.for_env(env, model=model),
              "other_env": learners.BasisILC.for_env(other, model=model)}
    out = {name: [r["theta"] for r in learners.run(env, a, 5, seed=SEED)] for name, a in agents.items()}
    out["poisoned"] = manual_run(env, learners.BasisILC.for_env(env, model=model), 5, SEED)
    return out


@pytest.mark.parametrize("name", ["other_env", "poisoned"])
def test_ilc_sees_only_its_model_and_the_data(ilc_theta_sequences, name):
    ref = ilc_theta_sequences["for_env"]
    assert np.any(ref[1] != 0)
    for k, (a, b) in enumerate(zip(ilc_theta_sequences[name], ref, strict=True)):
        np.testing.assert_array_equal(a, b, err_msg=f"trial {k}")
