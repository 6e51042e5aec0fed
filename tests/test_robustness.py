"""A small robustness sweep on fixed stages of the random family: each learner must keep what the full
sweep (``ratff experiment robustness``, docs/robustness.md) shows for it, so a regression fails here."""

from __future__ import annotations

import functools
import json

import gymnasium as gym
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


@pytest.mark.parametrize("stage", [57, 60])
def test_iv_optimal_polynomial_leaves_ivs_fixed_point_under_noise(stage):
    # Every trial with feedforward has a w that depends on y beyond the window here; replacing it by the
    # feedback-only trial's far noisier w held the polish at IV's fixed point (8.56x, 8.91x on main).
    _check("IV-optimal polynomial", stage, 1e-12, 1.1)


def test_iv_optimal_rational_shortens_a_polished_step_it_cannot_form():
    # The polish reaches the oracle's cost where C_fb + C_ff cannot be formed accurately; falling back to
    # the IV solution kept the learner at 6.8x (main), its half steps reach 1.10x by trial 5.
    _check("IV-optimal rational", 138, 0.0, 1.2)


@pytest.mark.parametrize("stage", [22, 123])
def test_iv_optimal_rational_polishes_within_the_lead_in(stage):
    # The polished optimum needs more pre-actuation than the lead-in has; projecting it afterwards
    # (poles moved out, numerator refitted) landed far from the best theta that fits: 78x and 27.5x by
    # trial 5 before the polish searched the set itself (1.12x and 6.0x after).
    _check("IV-optimal rational", stage, 0.0, 10.0)


@pytest.mark.parametrize("stage", [66, 185])
def test_iv_optimal_rational_polishes_only_the_predicted_samples(stage):
    # The last samples of the window, where B^-1's backward pass needs w beyond it, held the polish at
    # 2.18x and 1.19x by trial 5 while it fitted them (1.00x after).
    _check("IV-optimal rational", stage, 0.0, 1.1)


def test_the_step_check_refuses_a_step_it_cannot_estimate():
    # At a floor of 1e-8 on stage 14 the last update's eighth of a step toward the projected IV estimate
    # was estimated at -1.2e4 oracle costs (its noise estimate above twice the predicted error's energy)
    # and taken: trial 5 cost 5.5e3 x the oracle after 4.16 x at trial 4. Refused, trial 5 is trial 4.
    costs = R.run_learner("IV-optimal rational", 14, 1e-8, seed=0, oracle=1.0)["costs"]
    assert costs[5] <= 1.2 * costs[4], costs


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


class _PerturbedError(gym.ObservationWrapper):
    """The env's measured error times 1 + rel * (a fixed pattern of signs): a change of the size rounding
    makes (a filter formed another way, equal to 1e-15, moves e by ~1e-15 relative; 1e-13 leaves a margin)."""

    def __init__(self, env, rel: float):
        super().__init__(env)
        self.rel = rel

    def observation(self, obs):
        e = np.asarray(obs["e"], dtype=float)
        signs = np.random.default_rng(7).choice([-1.0, 1.0], e.size)
        return {**obs, "e": e * (1.0 + self.rel * signs)}


def _same_path_under_rounding(stage: int, within: float) -> None:
    """IV-optimal rational's run on ``stage`` without noise, with the measured error as measured and
    perturbed by 1e-13 (relative): every update takes the same proposal and step, and the feedforward
    force C_ff(theta) r of every applied theta agrees to ``within`` (relative; theta's own components span
    10 decades, and the smallest are determined only through the others)."""
    _, env = R._envs(stage, "rational", 0.0)
    r = np.asarray(env.reset(seed=0)[0]["r"], dtype=float)
    basis = env.unwrapped.basis
    runs = [learners.run(_PerturbedError(env, rel), R.LEARNERS["IV-optimal rational"][2](env, None), 6, seed=0)
            for rel in (0.0, 1e-13)]
    for a, b in zip(*runs, strict=True):
        assert (a.get("accepted"), a.get("step")) == (b.get("accepted"), b.get("step")), (stage, a["trial"])
        f_a, f_b = basis.apply(a["theta"], r), basis.apply(b["theta"], r)
        assert np.linalg.norm(f_a - f_b) <= within * np.linalg.norm(f_a), (stage, a["trial"], a["theta"], b["theta"])


def test_rounding_does_not_decide_on_stage_18():
    """Random stage 18 without noise: the first update's IV iteration does not converge (its iterates
    wander between 2 and 5 oracle costs), and its last iterate moved with a change of ``zpk_response``
    equal to 1e-15 (trial 5 at 1.00 or 1.97 oracle costs). Rounding must not choose the path (measured
    agreement of the feedforward 4e-10)."""
    _same_path_under_rounding(18, 2e-8)


@pytest.mark.slow
@pytest.mark.parametrize("stage", [1, 3, 5])
def test_rounding_does_not_decide_on_random_stages(stage):
    """As above; here the step check's decision at the second update went either way with a 1e-13 change
    (stages 1 and 3: a converged estimate 1e-6 of the cost from theta_j; stage 5: the first update's
    iteration does not converge). The first update's theta itself moves by up to 4e-7 (measured 7e-9,
    1e-7, 4e-7): the IV fixed point is that ill-conditioned; the decisions after it do not move."""
    _same_path_under_rounding(stage, 1e-6)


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


# ---------------------------------------------------------------------- model-based ILC at several model errors
#: Stages with short trials (N < 1000) for the model-based targets of issue 15 (``R.target``): 0, 1
#: (non-collocated, one mode) and 7 (non-collocated).
ILC_STAGES = (0, 1, 7)
#: (stage, model error) where rational ILC met its target in the model-based sweep (docs/robustness.md):
#: measured trial 3 at 1.013 (stage 2) and 1.002 (3) with an exact model, trial 10 at 1.001 (2) and 1.000
#: (6) with a 2 % model, largest rise 0.99 (2) and 0.93 (7) with a 10 % model.
RATIONAL_CASES = ((2, 0.0), (3, 0.0), (2, 0.02), (6, 0.02), (2, 0.1), (7, 0.1))


@functools.cache
def _model_based(name: str, stage: int, size: float) -> dict:
    run = R.run_learner(name, stage, 1e-10, seed=0, trials=R.MODEL_BASED_TRIALS, model_error_size=size)
    return R.model_based_metrics(run, size)


@pytest.mark.parametrize("stage", ILC_STAGES)
@pytest.mark.parametrize("size", R.MODEL_ERRORS)
def test_polynomial_ilc_meets_the_model_error_targets_on_random_stages(stage, size):
    m = _model_based("ILC polynomial", stage, size)
    assert m["meets"] and not m["worse_than_feedback"] and m["max_rise"] <= 1.2, (stage, size, m)


@pytest.mark.slow
@pytest.mark.parametrize(("stage", "size"), RATIONAL_CASES)
def test_rational_ilc_meets_the_model_error_targets_on_random_stages(stage, size):
    m = _model_based("ILC rational", stage, size)
    assert m["meets"] and not m["worse_than_feedback"] and m["max_rise"] <= 1.2, (stage, size, m)


#: (stage, model error) cells where a rule without the loosening to the model-error floor, the other starts and
#: the averaging of repeated trials misses its target (measured in the model-based sweep at 1e-10) and the
#: present rule meets it: exact model trial 3 at 1.20 (stage 45, a second basin), 2 % model trial 10 at 2.20
#: (stage 28), 10 % model a rise of 1.61x (stage 15). The exact and 2 % cases need the rational oracle (about a minute).
FIXED_CASES = (pytest.param(45, 0.0, marks=pytest.mark.slow), pytest.param(28, 0.02, marks=pytest.mark.slow),
               (15, 0.1))


@pytest.mark.parametrize(("stage", "size"), FIXED_CASES)
def test_rational_ilc_meets_the_targets_on_cells_a_simpler_rule_misses(stage, size):
    """Measured with the present rule: stage 45 trial 3 at 1.00, stage 28 trial 10 at 1.23, stage 15 largest
    rise 0.92 (trial 10 at 1.09 x the oracle; 732 without those parts). The 10 % target is a ratio of consecutive
    trials, so that case runs without the oracle."""
    if R.target(size) == "no rise > 1.2x":
        run = R.run_learner("ILC rational", stage, 1e-10, seed=0, trials=R.MODEL_BASED_TRIALS, oracle=1.0,
                            model_error_size=size)
        m = R.model_based_metrics(run, size)
    else:
        m = _model_based("ILC rational", stage, size)
    assert m["meets"] and not m["worse_than_feedback"] and m["max_rise"] <= 1.2, (stage, size, m)


#: Stages where rational ILC with a 2 % model stops in a basin when the grid of denominators is searched only once
#: per task and its starts are ranked by a worst case at the largest gain of SP_hat: trial 3 -> trial 10 at 10.2 ->
#: 9.34 x the oracle (stage 48, noise 1e-10). With the grid searched again where the step from a new base is
#: stalled, and those starts ranked by the worst case of their response: 10.2 -> 1.05.
STALLED_CASES = (48,)


@pytest.mark.parametrize("stage", STALLED_CASES)
def test_rational_ilc_with_a_two_percent_model_leaves_a_basin_where_it_stalls(stage):
    """Without the oracle: a run stopped in a basin above the oracle changes little after trial 3, so the cost
    of trial 10 must be at least 5x below that of trial 3 (0.91 when it stalls, 0.10 now) and no trial more
    than 1.2x above the one before."""
    run = R.run_learner("ILC rational", stage, 1e-10, seed=0, trials=R.MODEL_BASED_TRIALS, oracle=1.0,
                        model_error_size=0.02)
    costs = run["costs"]
    assert costs[-1] <= 0.2 * costs[3], costs
    assert R.model_based_metrics(run, 0.02)["max_rise"] <= 1.2, costs


def test_model_error_size_sets_the_model_and_zero_is_exact():
    exact = R.model_error(3, 0, 0.0)
    assert exact == {"mass": 1.0, "stiffness": 1.0, "damping": 1.0}
    two, ten = R.model_error(3, 0, 0.02), R.model_error(3, 0, 0.1)
    assert {k: np.sign(v - 1) for k, v in two.items()} == {k: np.sign(v - 1) for k, v in ten.items()}
    assert R.model_error(3, 0) == ten  # the sweep's default is 10 %
    with pytest.raises(ValueError, match="size"):
        R.model_error(3, 0, 1.5)


def test_model_based_targets_and_metrics():
    assert [R.target(e) for e in (0.0, 0.02, 0.1)] == ["1.05x by trial 3", "2x by trial 10", "no rise > 1.2x"]
    run = {"costs": [100.0, 3.0, 1.5, 1.04, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.9], "oracle": 1.0, "feedback_cost": 100.0}
    assert R.model_based_metrics(run, 0.0)["meets"]
    assert R.model_based_metrics(run, 0.02)["meets"] and not R.model_based_metrics(run, 0.1)["meets"]  # 1.9x rise
    run["costs"][10] = 2.1
    assert not R.model_based_metrics(run, 0.02)["meets"]
    lifted = {"costs": [100.0, 3.0, 1.5, 0.9], "oracle": np.nan, "rational_oracle": 1.0, "feedback_cost": 100.0}
    assert R.model_based_metrics(lifted, 0.0)["meets"]  # below the rational oracle by trial 3
    rows = [{"stage": 0, "seed": 0, "noise": 1e-10, "model_error": 0.02,
             "learners": {"ILC rational": run, "ILC polynomial": {"exception": "ValueError: x"}}}]
    summary, failures = R.model_based_summary(rows)
    by = {s["learner"]: s for s in summary}
    assert by["ILC rational"]["meets"] == 0.0 and by["ILC polynomial"]["exceptions"] == 1
    assert {f["learner"] for f in failures} == {"ILC rational", "ILC polynomial"}


def test_model_based_targets_per_learner_and_miss_causes():
    """Extended FIR is held to no rise at every size, lifted ILC below the rational oracle with an exact model and
    to no rise otherwise; a miss is noise-bound where n_params sigma^2 from one trial exceeds the target's margin,
    and a rise is within the noise where the trial comparison's tolerance exceeds it."""
    assert [R.target(e, "extended FIR") for e in R.MODEL_ERRORS] == ["no rise > 1.2x"] * 3
    assert [R.target(e, "lifted ILC") for e in R.MODEL_ERRORS] == ["below rational by trial 3"] + ["no rise > 1.2x"] * 2
    assert [R.target(e, "ILC rational") for e in R.MODEL_ERRORS] == [R.target(e) for e in R.MODEL_ERRORS]
    # noise 1e-10 of a feedback cost 1e6 x the oracle over N = 1000: sigma^2 = 1e-7 oracle, 10 parameters -> 1e-6
    run = {"costs": [1e6, 30.0, 20.0, 10.0, 9.0, 8.0, 7.0, 6.0, 5.0, 4.0, 3.0], "oracle": 1.0, "feedback_cost": 1e6,
           "N": 1000, "n_params": 10}
    assert R.model_based_metrics(run, 0.02, "extended FIR")["meets"]  # no rise: met
    assert not R.model_based_metrics(run, 0.02, "ILC rational")["meets"]
    assert R.miss_cause(run, 0.02, 1e-10, "ILC rational") == ("still falling", pytest.approx(1e-6))
    assert R.miss_cause(run, 0.02, 1e-4, "ILC rational")[0] == "still falling"  # bound 1.0: not above 2x
    assert R.miss_cause(run, 0.0, 1e-4, "ILC rational")[0] == "noise-bound"  # 1.0 > 0.05
    flat = {**run, "costs": [1e6, 30.0, 20.0, 10.0, 9.0, 8.0, 7.0, 6.0, 5.0, 5.0, 5.0]}
    assert R.miss_cause(flat, 0.02, 1e-10, "ILC rational")[0] == "stuck"
    risen = {**run, "costs": [1e6, 30.0, 20.0, 10.0, 9.0, 8.0, 7.0, 6.0, 5.0, 9.0, 3.0]}
    assert R.miss_cause(risen, 0.02, 1e-10, "ILC rational")[0] == "rise"
    # at sigma^2 = 0.1 oracle per sample the rise 5 -> 9 is below five standard deviations of two trials' noise (33)
    assert R.miss_cause(risen, 0.02, 1e-4, "ILC rational")[0] == "rise within the noise"
    late = {**run, "costs": [1e6, 30.0, 20.0, 10.0, 9.0, 8.0, 7.0, 6.0, 5.0, 2.0, 1.01]}
    assert R.miss_cause(late, 0.0, 1e-10, "ILC rational")[0] == "by trial 10"
    # lifted ILC estimates all N samples: the bound is the noise floor over the rational oracle
    lifted = {**run, "oracle": np.nan, "rational_oracle": 1.0, "n_params": 1000}
    assert R.miss_cause(lifted, 0.0, 1e-5, "lifted ILC") == ("noise-bound", pytest.approx(10.0))
    rows = [{"stage": 0, "seed": 0, "noise": 1e-10, "model_error": 0.02, "learners": {"ILC rational": run}}]
    assert R.model_based_summary(rows)[1][0]["cause"] == "still falling"


#: Random stages with short trials for extended FIR and lifted ILC with a 10 % model: 0, 1 (non-collocated, one
#: mode) and 7 (non-collocated). The targets are ratios of consecutive trials, so these run without an oracle.
OTHER_MODEL_BASED_STAGES = (0, 1, 7)


@pytest.mark.parametrize("stage", OTHER_MODEL_BASED_STAGES)
@pytest.mark.parametrize("name", ["extended FIR", "lifted ILC"])
def test_extended_fir_and_lifted_ilc_do_not_rise_with_a_ten_percent_model(name, stage):
    run = R.run_learner(name, stage, 1e-10, seed=0, trials=R.MODEL_BASED_TRIALS, oracle=1.0, model_error_size=0.1)
    m = R.model_based_metrics({**run, "oracle": 1.0}, 0.1, name)
    assert m["meets"] and not m["worse_than_feedback"], (name, stage, run["costs"])
    assert run["costs"][-1] < 1e-3 * run["feedback_cost"], run["costs"]  # it learns: far below feedback-only


#: Random stages where lifted ILC with an exact model runs the plain update (W_df = 0) at the noise floor 1e-10,
#: and the noise floor N sigma^2 is 8.8 (stage 0) and 4.2 (stage 1) x the rational oracle.
LIFTED_NOISE_STAGES = (0, 1)


@pytest.mark.parametrize("stage", LIFTED_NOISE_STAGES)
def test_lifted_ilc_stops_fitting_the_noise_at_the_plain_update(stage):
    """LSQR stopped where its residual reaches the noise: trial 10 at 0.42 (stage 0) and 0.49 (stage 1) x the noise
    floor N sigma^2, at most 111 LSQR iterations per update. Run to its tolerance it fitted the noise: 0.75 and 1.01
    x the noise floor, with updates at the cap of 20 N iterations."""
    clean, env = R._envs(stage, "lifted", 1e-10)
    agent = learners.LiftedILC.for_env(env, model=R.stage_model(stage, 0, 0.0))
    records = learners.run(env, agent, R.MODEL_BASED_TRIALS, seed=0)
    costs = [float(clean.step(rec["theta"])[4]["cost"]) for rec in records]
    floor = 1e-10 * clean.feedback_cost
    assert costs[-1] <= 0.6 * floor, [c / floor for c in costs]
    # an update held at the noise floor (``hold_at_floor``) runs no LSQR
    iterations = [rec.get("iterations", 0) for rec in records]
    assert max(iterations) <= clean.N, iterations


def test_stage_oracle_cache_round_trip(tmp_path):
    value = R.stage_oracle(18, "polynomial", str(tmp_path))
    assert (tmp_path / "polynomial-18.json").exists()
    assert R.stage_oracle(18, "polynomial", str(tmp_path)) == value == R.stage_oracle(18, "polynomial")


def test_model_based_command_refuses_bad_arguments(capsys):
    assert R._cli(["--model-based", "--stages", "0"]) == 2
    assert "stages must be a positive integer" in capsys.readouterr().err
    assert R._cli(["--model-based", "--learners", "IV rational"]) == 2
    assert "model-based learners" in capsys.readouterr().err
    assert R._cli(["--model-based", "--model-errors", "1.5"]) == 2
    assert "size must be a relative model error" in capsys.readouterr().err


def test_full_sweep_reads_and_writes_the_oracle_cache(tmp_path, capsys):
    """`--oracle-cache` also serves the full sweep: its cells read the oracles of earlier sweeps from the
    folder and write the ones they compute there (the same value as computing it in the cell)."""
    cache = tmp_path / "oracles"
    assert R._cli(["--stages", "1", "--learners", "IV polynomial", "--jobs", "1", "--no-progress",
                   "--out", str(tmp_path / "sweep"), "--oracle-cache", str(cache)]) == 0
    assert "IV polynomial" in capsys.readouterr().out
    stored = json.loads((cache / "polynomial-0.json").read_text())
    assert stored["oracle"] == R.stage_oracle(0, "polynomial")
    cells = [json.loads(line) for line in (tmp_path / "sweep" / "cells" / "results.jsonl").read_text().splitlines()]
    assert {run["learners"]["IV polynomial"]["oracle"] for c in cells for run in c["runs"]} == {stored["oracle"]}


#: Lifted ILC runs that rose one trial before the banded model-error check (stage, noise floor, model error,
#: the rise measured before): 28 and 19 at 2 %, 15 and 25 at 10 %; and two that rose within the noise at
#: their noise floor before the hold there (stages 7 and 1 at 2 %, 1e-10).
LIFTED_RISES = ((28, 1e-12, 0.02, 4.73), (19, 1e-12, 0.02, 1.68), (15, 1e-12, 0.1, 1.55), (25, 1e-12, 0.1, 1.47),
                (7, 1e-10, 0.02, 1.31), (1, 1e-10, 0.02, 1.29))


@pytest.mark.parametrize(("stage", "noise", "size", "before"), LIFTED_RISES)
def test_lifted_ilc_does_not_step_into_the_worst_modelled_band(stage, noise, size, before):
    """A step near convergence that the max-gain bound let through and the trial showed to rise (by ``before``)
    is now predicted with the model error measured per frequency band and shortened: no rise > 1.2x after
    trial 1, and no worse at trial 10 than 1.1 x the run's best trial."""
    run = R.run_learner("lifted ILC", stage, noise, seed=0, trials=R.MODEL_BASED_TRIALS, model_error_size=size)
    costs = np.asarray(run["costs"])
    rises = costs[2:] / costs[1:-1]
    assert rises.max() <= 1.2, (before, rises)
    assert costs[-1] <= 1.1 * costs.min(), costs


@pytest.mark.parametrize("noise", [1e-12, 1e-10])
def test_extended_fir_does_not_drift_on_stage_25_with_a_ten_percent_model(noise):
    """Extended FIR's fixed W_df alternated and drifted here (1e-12: 4.4e3 -> 8.8e3 x the rational oracle by
    steps of 1.14-1.24x; 1e-10: a 2.08x jump, 5.7e4 <-> 1.2e5); a step the banded model error predicts to
    rise is now shortened or not taken: no rise > 1.2x after trial 1 and trial 10 at its best trial."""
    run = R.run_learner("extended FIR", 25, noise, seed=0, trials=R.MODEL_BASED_TRIALS, model_error_size=0.1)
    costs = np.asarray(run["costs"])
    rises = costs[2:] / costs[1:-1]
    assert rises.max() <= 1.2, rises
    assert costs[-1] <= 1.01 * costs[1:].min(), costs / run["oracle"]


@pytest.mark.parametrize("stage, noise", [(146, 1e-8), (142, 1e-10), (45, 1e-10), (97, 1e-10)])
def test_iv_optimal_rational_does_not_rise_near_the_noise_floor(stage, noise):
    # Runs that rose on main (200-stage sweep of session 10): the step check took the lowest estimated
    # candidate although its estimate lay below theta_j's only within its scatter: stage 146 at 1e-8
    # 1.01 -> 20.3 oracle costs (trial 4 -> 5), stages 142, 45 and 97 at 1e-10 1.00 -> 1.62, 1.17 -> 1.89
    # and 2.02 -> 5.97. Ranked by the upper bound of the change (``IVFeedforward.step_change``) none rises,
    # and none stalls: trial 5 below trial 1 (measured 1.01, 1.00, 1.38, 1.80 oracle costs by trial 5).
    costs = np.asarray(R.run_learner("IV-optimal rational", stage, noise, seed=0, oracle=1.0)["costs"])
    rises = costs[2:] / costs[1:-1]
    assert np.max(rises) <= 1.2, (stage, noise, costs)
    assert costs[-1] <= costs[1], (stage, noise, costs)
