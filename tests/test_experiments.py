"""The experiment plumbing: atomic outputs, resumable sweeps, the command line, and a compare smoke run."""

from __future__ import annotations

import json
import threading

import numpy as np
import pytest

from experiments import cli
from experiments.output import atomic_write_text, format_table, write_csv
from experiments.sweep import finished_keys, read_rows, run_sweep


def test_atomic_write_replaces_whole_file_and_leaves_no_temporaries(tmp_path):
    path = tmp_path / "a.txt"
    atomic_write_text(path, "first")
    atomic_write_text(path, "second")
    assert path.read_text() == "second"
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]


def test_write_csv_round_trip(tmp_path):
    path = tmp_path / "t.csv"
    write_csv(path, [{"a": 1, "b": np.float64(2.5)}, {"a": 3, "c": np.array([1.0, 2.0])}])
    lines = path.read_text().splitlines()
    assert lines[0] == "a,b,c"
    assert lines[1] == "1,2.5,"
    assert lines[2] == "3,,1 2"


def test_format_table_aligns_columns():
    text = format_table([{"x": "long name", "y": 1.23456}], ["x", "y"])
    header, sep, row = text.splitlines()
    assert len(header) == len(sep) == len(row)
    assert "1.23" in row


def _square(cell):
    return {"value": cell["x"] ** 2}


def test_sweep_runs_every_cell_once_and_resume_skips_finished(tmp_path):
    cells = [{"key": f"c{i}", "x": i} for i in range(6)]
    rows = run_sweep(cells, _square, tmp_path, backend="threading", jobs=2, progress=False)
    assert [r["value"] for r in rows] == [i * i for i in range(6)]
    calls = []
    lock = threading.Lock()

    def counting(cell):
        with lock:
            calls.append(cell["key"])
        return _square(cell)

    more = cells + [{"key": "c6", "x": 6}]
    rows = run_sweep(more, counting, tmp_path, resume=True, backend="threading", jobs=2, progress=False)
    assert calls == ["c6"]  # the six finished cells were not redone
    assert [r["value"] for r in rows] == [i * i for i in range(7)]


def test_sweep_ignores_a_torn_last_line_and_redoes_that_cell(tmp_path):
    cells = [{"key": "a", "x": 2}, {"key": "b", "x": 3}]
    run_sweep(cells[:1], _square, tmp_path, backend="threading", jobs=1, progress=False)
    with open(tmp_path / "results.jsonl", "a") as fh:
        fh.write('{"key": "b", "val')  # an interrupted write
    assert finished_keys(tmp_path / "results.jsonl") == {"a"}
    with pytest.warns(UserWarning, match="skipped 1 damaged line"):
        rows = run_sweep(cells, _square, tmp_path, resume=True, backend="threading", jobs=1, progress=False)
    assert [r["value"] for r in rows] == [4, 9]
    assert all(json.loads(line) for line in (tmp_path / "results.jsonl").read_text().splitlines()[-1:])
    assert len(read_rows(tmp_path / "results.jsonl")) == 2


def test_sweep_refuses_duplicate_keys(tmp_path):
    with pytest.raises(ValueError, match="unique"):
        run_sweep([{"key": "a"}, {"key": "a"}], _square, tmp_path, progress=False)


def test_cli_help_and_bad_arguments(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--help"])
    assert exc.value.code == 0
    assert "compare" in capsys.readouterr().out
    for argv in (["compare", "--trials", "0"], ["experiment", "nonsense"], ["compare", "--noise", "-1"], []):
        with pytest.raises(SystemExit) as exc:
            cli.main(argv)
        assert exc.value.code != 0
        assert "error" in capsys.readouterr().err


def test_compare_smoke_writes_outputs(tmp_path, capsys):
    assert cli.main(["compare", "--trials", "2", "--out", str(tmp_path), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "IV rational" in out and "lifted ILC" in out
    assert (tmp_path / "compare.png").stat().st_size > 10_000
    summary = (tmp_path / "summary.csv").read_text().splitlines()
    assert len(summary) == 1 + 8
    # after one update every learner is far below feedback only (6.7e-3 m^2) on the default task
    header = summary[0].split(",")
    col = header.index("cost_trial1")
    assert all(float(line.split(",")[col]) < 1e-3 for line in summary[1:])


def test_readme_test_command_is_the_one_ci_runs():
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    readme = [line for line in (root / "README.md").read_text().splitlines() if "python3 -m pytest -q" in line]
    ci = (root / ".ci" / "run").read_text().splitlines()
    assert readme and readme[0] in ci  # keep README.md and .ci/run in sync
    assert '".[test,ray]"' in readme[0]  # CI installs Ray: the Ray sweep test runs on a real local cluster
