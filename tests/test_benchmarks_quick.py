"""The quick benchmark variant runs end to end, so the benchmark code cannot rot.

No timing is asserted (timings depend on the machine); only that the table is complete and finite, that
the references are the same computation (forced_response gives the env's error, the lifted updates the
filter updates' theta), and that the files are written.
"""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from benchmarks.__main__ import main
from benchmarks.suite import QUICK

UPDATE_CASES = [("IV update", "polynomial"), ("IV update", "rational"), ("ILC update", "rational")]
CASES = [("trial", "rational"), ("trial", "polynomial"), ("regressors", "rational"), *UPDATE_CASES]


def _float(value: str) -> float:
    return float(value) if value != "" else math.nan


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("benchmarks")
    assert main(["--quick", "--out", str(out), "--no-progress"]) == 0
    with open(out / "results.csv", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    return out, rows


def test_every_case_at_every_size(quick_run):
    _, rows = quick_run
    found = {(r["case"], r["basis"], int(r["N"]), r["batch"]) for r in rows}
    for N in QUICK.sizes:
        for case, basis in CASES:
            assert (case, basis, N, "") in found
        for basis in ("polynomial", "rational"):
            for batch in QUICK.batches:
                assert ("vector env", basis, N, str(batch)) in found
    assert len(rows) == len(QUICK.sizes) * (len(CASES) + 2 * len(QUICK.batches))


def test_numbers_are_finite_and_positive(quick_run):
    _, rows = quick_run
    for r in rows:
        assert _float(r["ours_s"]) > 0 and _float(r["ours_mb"]) > 0, r
        if r["case"] == "vector env":
            assert _float(r["trials_per_s"]) > 0 and _float(r["ref_trials_per_s"]) > 0, r
        if r["ref_s"] != "":
            assert _float(r["ref_s"]) > 0 and _float(r["ref_mb"]) > 0 and _float(r["speedup"]) > 0, r
        elif r["case"] != "vector env":  # a lifted reference too large to run: the estimate instead
            assert int(r["N"]) > QUICK.lifted_max_n
            assert _float(r["ref_est_gb"]) > 0 and _float(r["ref_est_s"]) > 0, r


def test_references_compute_the_same_thing(quick_run):
    _, rows = quick_run
    lifted_ran = 0
    for r in rows:
        if r["case"] == "trial":
            assert _float(r["check"]) < 1e-6, r  # forced_response's e equals the env's
        if r["case"] == "regressors" and r["ref_s"] != "":
            assert _float(r["check"]) < 1e-6, r
        if (r["case"], r["basis"]) in UPDATE_CASES and r["ref_s"] != "":
            lifted_ran += 1
            assert int(r["iterations"]) >= 1
            assert _float(r["check"]) < 1e-4, r  # lifted and filtered theta agree (the learners' tol is 1e-5)
    assert lifted_ran == len(UPDATE_CASES) * sum(N <= QUICK.lifted_max_n for N in QUICK.sizes)


def test_files_and_report(quick_run):
    out, _ = quick_run
    machine = json.loads((out / "machine.json").read_text(encoding="utf-8"))
    for key in ("cpu", "cores", "python", "numpy", "scipy"):
        assert machine[key]
    report = (out / "results.md").read_text(encoding="utf-8")
    for heading in ("## Machine", "## Against the references", "## Vector env throughput", "## Targets"):
        assert heading in report
    assert not list(out.glob("*.tmp"))  # atomic writes leave no temporary files


def test_issue_12_targets_are_measured(quick_run):
    """The quick variant also runs the issue-12 cases (against the issue's figures, no reference tree):
    every row has a finite measurement; ratios are positive where a reference exists."""
    out, _ = quick_run
    with open(out / "limits.csv", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    cases = {r["case"] for r in rows}
    assert {"trial", "vector env", "forced_response", "memory", "import"} <= cases
    for r in rows:
        assert _float(r["ours"]) > 0, r
        if r["reference"] != "":
            assert _float(r["reference"]) > 0 and _float(r["ratio"]) > 0, r
    memory = next(r for r in rows if r["case"] == "memory")
    assert 0 < _float(memory["ratio"]) < 10  # the peak in (batch, N) arrays: e, y, f and a block buffer
    assert "## Near the machine's limit (issue 12)" in (out / "results.md").read_text(encoding="utf-8")


def test_an_unknown_case_is_refused_by_name():
    from benchmarks.suite import Config, Runner

    with pytest.raises(ValueError, match=r"case must be one of .*'trial'.*got 'trials'"):
        Runner(Config()).run_case(None, "trials")


def test_the_load_tests_control_matches_the_trials_cpu_time():
    """The worker's control computation is calibrated to the CPU time of the trial it is matched with
    (time slicing treats a call by its length), and reports how many filter passes that took."""
    from benchmarks.limits import HERE, run_worker
    from benchmarks.problems import NOISE_STD, Problem

    thetas = Problem(2433).thetas("rational", 6, np.random.default_rng(0)).tolist()
    trial, control = run_worker(HERE, [
        {"kind": "trial", "N": 2433, "basis": "rational", "noise": NOISE_STD, "repeats": 6, "thetas": thetas},
        {"kind": "control", "N": 2433, "repeats": 6, "match": 0}])
    assert control["passes"] >= 1
    assert len(control["times"]) == len(control["cpu_times"]) == 6
    trial_cpu, control_cpu = np.median(trial["cpu_times"]), np.median(control["cpu_times"])
    assert 0.25 < control_cpu / trial_cpu < 4.0, (trial_cpu, control_cpu, control["passes"])


@pytest.mark.slow
def test_the_load_test_reports_every_condition():
    """A small load test (one round, no reference tree): the one-process-per-core, control-relative,
    CPU-time, BLAS-thread and raw wall rows for both bases, each with a finite positive ratio."""
    from benchmarks.limits import Limits, LimitsConfig

    limits = Limits(LimitsConfig(trial_sizes=(2433,), big_n=2433, rounds=1, load_repeats=3), log=lambda *a: None)
    limits.under_load()
    targets = [r["target"] for r in limits.rows]
    for kind in ("polynomial", "rational"):
        for part in ("one process per core", "a control's", "CPU-time slow-down", "BLAS threads vs one",
                     "BLAS processes: wall-time slow-down"):
            assert sum(kind in t and part in t for t in targets) == 1, (kind, part)
    assert all(r["ratio"] > 0 and math.isfinite(r["ratio"]) for r in limits.rows)


def test_limits_cases_select_the_rows():
    """``cases`` runs only the cases named (here the vector env: its rows and no trial row), and a name
    that is not a case is refused with the choices."""
    from benchmarks.limits import Limits, LimitsConfig

    config = LimitsConfig(trial_sizes=(2433,), trial_repeats=(2,), trial_rounds=1, vector_n=2433, big_n=None, batch=4,
                          rounds=1, cases=("vector",))
    rows = Limits(config, log=lambda *a: None).run()
    assert rows and {r["case"] for r in rows} == {"vector env"}
    assert all(r["ours"] > 0 for r in rows)
    with pytest.raises(ValueError, match=r"unknown \['vectors'\].*vector"):
        Limits(LimitsConfig(cases=("vectors",)), log=lambda *a: None).run()
