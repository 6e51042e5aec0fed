"""Bad command lines get a one-line error naming the option and value (no traceback), and write nothing."""

from __future__ import annotations

import pytest

from experiments import cli


def _error_line(capsys, argv) -> str:
    try:
        code = cli.main(argv)
    except SystemExit as exc:  # argparse: usage, then the error on one line
        code = exc.code
    assert code not in (0, None), argv
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    last = err.strip().splitlines()[-1]
    assert last.startswith("ratff") and " error: " in last, err
    return last


@pytest.mark.parametrize(("argv", "expected"), [
    (["compare", "--seed", "-1"], "--seed: must be an integer >= 0"),
    (["compare", "--out", ""], "--out: must name a folder"),
    (["experiment", "noise", "--out", ""], "--out: must name a folder"),
    (["experiment", "noise", "--jobs", "0"], "--jobs: must be a positive integer or -1"),
    (["train-rl", "--out", ""], "--out: must name a folder"),
    (["train-rl", "--torch-threads", "0", "--out", "OUT"], "--torch-threads: must be a positive integer"),
    (["train-rl", "--torch-threads", "-1", "--out", "OUT"], "--torch-threads: must be a positive integer"),
    (["train-rl", "--checkpoint-every", "0", "--out", "OUT"], "--checkpoint-every: must be a positive integer"),
    (["train-rl", "--eval-every", "-1", "--out", "OUT"], "--eval-every: must be a positive integer"),
    (["train-rl", "--eval-episodes", "0", "--out", "OUT"], "--eval-episodes: must be a positive integer"),
    (["train-rl", "--trials", "0", "--out", "OUT"], "--trials: must be a positive integer"),
    (["train-rl", "-p", "learning_rate=[", "--out", "OUT"], "hyperparameter learning_rate: '[' is not a YAML"),
    (["train-rl", "-p", "novalue", "--out", "OUT"], "must be KEY=VALUE"),
])
def test_refused_by_the_parser(capsys, tmp_path, argv, expected):
    argv = [str(tmp_path / "out") if a == "OUT" else a for a in argv]
    assert expected in _error_line(capsys, argv)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(("argv", "expected"), [
    (["train-rl", "--env", "Foo-v0"], "--env 'Foo-v0' is not a registered Gymnasium env"),
    (["train-rl", "--env", "no_such_module:Foo-v0"], "No module named 'no_such_module'"),
    (["train-rl", "--config", "BAD_YAML"], "is not valid YAML"),
    (["train-rl", "--config", "NUMBER_YAML"], "must map algorithm names to entries"),
    (["train-rl", "-p", "foo=1"], "unknown hyperparameter(s) ['foo'] for SAC"),
    (["train-rl", "-p", "seed=3"], "set by train-rl itself"),
    (["train-rl", "-p", "learning_rate=abc"], "hyperparameter learning_rate must be a number"),
    (["experiment", "noise", "--jobs", "1000000"], "jobs=1000000 local workers"),
    (["experiment", "noise", "--address", "auto"], "--address joins a Ray cluster"),
    (["experiment", "noise", "--resume", "--overwrite"], "not both"),
])
def test_refused_before_anything_is_written(capsys, tmp_path, argv, expected):
    (tmp_path / "bad.yaml").write_text("sac: [1\n")
    (tmp_path / "number.yaml").write_text("5\n")
    names = {"BAD_YAML": str(tmp_path / "bad.yaml"), "NUMBER_YAML": str(tmp_path / "number.yaml")}
    out = tmp_path / "out"
    argv = [names.get(a, a) for a in argv] + ["--out", str(out)]
    assert expected in _error_line(capsys, argv)
    assert not out.exists()


def test_train_rl_help_has_the_security_note(capsys):
    with pytest.raises(SystemExit):
        cli.main(["train-rl", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "(cloud)pickle" in text and "runs code of whoever wrote it" in text
    assert "module:Env imports the Python module" in text


def test_experiment_help_has_the_security_note(capsys):
    with pytest.raises(SystemExit):
        cli.main(["experiment", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "(cloud)pickle" in text and "RATFF_RL_MODEL" in text and "runs code of whoever wrote it" in text


def test_readme_has_the_security_notes():
    from pathlib import Path

    readme = " ".join((Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8").split())
    section = readme[readme.index("**Security.**"):][:700]
    for phrase in ("train-rl --resume", "RLAgent.load", "(cloud)pickle", "runs their code", "--env module:Env-v0",
                   "imports the Python module"):
        assert phrase in section, phrase
