"""train-rl runs that must not be lost: atomic checkpoints (kill -9 while checkpointing), the newest
complete checkpoint on resume, damaged logs repaired, a second writer refused, ordinary file modes."""

from __future__ import annotations

import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from learners.rl_io import TRIAL_COLUMNS, DamagedLogWarning, latest_checkpoint, read_csv
from learners.rl_train import train
from ratff_gym.files import OutputInUseError

ROOT = Path(__file__).resolve().parents[1]
#: Random actions only (no gradient steps): fast, and the replay buffer is still saved with each checkpoint.
FAST = {"learning_starts": 100_000, "buffer_size": 5_000}


def _train(out, trials, **kw):
    kw = {"seed": 0, "overrides": FAST, "checkpoint_every": 10, "eval_every": 1000, "progress": False,
          "tensorboard": False, **kw}
    return train("sac", trials, out, **kw)


def _trials(out) -> list[int]:
    return [int(r["trial"]) for r in read_csv(Path(out) / "trials.csv")]


@pytest.fixture(scope="module")
def run30(tmp_path_factory):
    out = tmp_path_factory.mktemp("run30")
    _train(out, 30)
    return out


def _copy(run, tmp_path) -> Path:
    out = tmp_path / "run"
    shutil.copytree(run, out)
    return out


def test_checkpoints_and_models_are_whole_with_ordinary_modes(run30):
    assert latest_checkpoint(run30 / "checkpoints")[0] == 30
    expected = 0o666 & ~_umask()
    for p in [*(run30 / "checkpoints").iterdir(), run30 / "model.zip", run30 / "trials.csv", run30 / "run.json"]:
        assert p.stat().st_mode & 0o777 == expected, p
    assert not list(run30.rglob(".*.tmp"))


def _complete_zip(path: Path) -> bool:
    import zipfile

    try:
        with zipfile.ZipFile(path) as zf:
            return zf.testzip() is None and "data" in zf.namelist()
    except zipfile.BadZipFile:
        return False


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def test_resume_falls_back_to_the_newest_complete_checkpoint(run30, tmp_path):
    out = _copy(run30, tmp_path)
    (out / "checkpoints" / "model_30_steps.zip").write_bytes(b"")  # as a non-atomic writer killed at once
    (out / "checkpoints" / "model_20_steps.zip").write_bytes(
        (out / "checkpoints" / "model_10_steps.zip").read_bytes()[:-100])  # cut short
    (out / "checkpoints" / ".model_40_steps.zip.abc.tmp").write_bytes(b"partial")  # an unfinished atomic write
    with pytest.warns(DamagedLogWarning) as record:
        assert latest_checkpoint(out / "checkpoints")[0] == 10
    assert ["model_30_steps.zip is damaged" in str(w.message) for w in record] == [True, False]
    assert "model_20_steps.zip is damaged" in str(record[1].message)
    with pytest.warns(DamagedLogWarning):
        result = _train(out, 40, resume=True)
    assert result.trials == 40 and _trials(out) == list(range(40))
    assert not list((out / "checkpoints").glob(".*.tmp"))


def test_damaged_trials_log_is_repaired_and_said(run30, tmp_path):
    out = _copy(run30, tmp_path)
    lines = (out / "trials.csv").read_text().splitlines()
    assert lines[0] == ",".join(TRIAL_COLUMNS)
    lines[5] = lines[5][: len(lines[5]) // 2]  # a torn row
    lines[8] = "7,0"  # a short row
    lines[9] = "x,y,z,u,v,w"  # not numbers
    (out / "trials.csv").write_text("\n".join(lines[1:]) + "\n3,0,1.0")  # and no header, a torn last row
    with pytest.warns(DamagedLogWarning, match=r"dropped 4 damaged row\(s\); restored the missing header; lacks 3 of"):
        _train(out, 40, resume=True)
    rows = read_csv(out / "trials.csv")
    assert (out / "trials.csv").read_text().splitlines()[0] == ",".join(TRIAL_COLUMNS)
    assert [int(r["trial"]) for r in rows] == [t for t in range(40) if t not in (4, 7, 8)]


@pytest.mark.parametrize("state", ["empty", "missing"])
def test_empty_and_missing_trials_log_are_handled_alike(run30, tmp_path, state):
    out = _copy(run30, tmp_path)
    if state == "empty":
        (out / "trials.csv").write_text("")
    else:
        (out / "trials.csv").unlink()
    word = "has no rows" if state == "empty" else "is missing"
    with pytest.warns(DamagedLogWarning, match=f"{word}: the 30 trials before the checkpoint"):
        _train(out, 40, resume=True)
    assert _trials(out) == list(range(30, 40))  # the log restarts at the checkpoint, under its header


def _python(code: str, **popen) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", code], env={**os.environ, "PYTHONPATH": str(ROOT)}, **popen)


def test_a_second_train_rl_into_the_same_out_is_refused(tmp_path):
    out = tmp_path / "run"
    first = _python(f"from learners.rl_train import train; train('sac', 100000, {str(out)!r}, overrides={FAST!r}, "
                    "checkpoint_every=1000, eval_every=100000, progress=False, tensorboard=False)",
                    stderr=subprocess.PIPE)
    try:
        end = time.monotonic() + 120
        while not (out / "trials.csv").exists() or (out / "trials.csv").stat().st_size < 200:
            assert first.poll() is None and time.monotonic() < end, first.stderr.read().decode()
            time.sleep(0.1)
        with pytest.raises(OutputInUseError, match=f"in use by another train-rl \\(pid {first.pid}\\)"):
            _train(out, 50, resume=True)
        assert first.poll() is None
    finally:
        first.kill()
        first.wait()
        first.stderr.close()
    result = _train(out, 50, resume=True)  # the lock went with the killed process
    assert result.trials == 50


@pytest.mark.slow
def test_kill_9_while_checkpointing_never_loses_the_run(tmp_path):
    """A real train-rl process, checkpointing its 100k-transition replay buffer every 5 trials (so most of
    its time is spent writing checkpoints), is killed with SIGKILL five times; every resume works and the
    log ends contiguous."""
    from stable_baselines3.common.save_util import load_from_pkl

    out = tmp_path / "run"
    rng = random.Random(0)
    # far more trials than five attempts can reach (a fast machine runs ~100 trials/s between kills), so no
    # attempt can finish the run before it is killed
    total = 2000
    cmd = [sys.executable, "-m", "experiments.cli", "train-rl", "--algo", "sac", "--trials", str(total),
           "--out", str(out), "-p", "learning_starts=100000", "-p", "buffer_size=100000", "--checkpoint-every", "5",
           "--eval-every", "100000", "--no-progress", "--no-tensorboard"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    kills_during_write = 0
    for attempt in range(5):
        start = latest_checkpoint(out / "checkpoints") if attempt else None
        proc = subprocess.Popen(cmd + (["--resume"] if attempt else []), env=env, stderr=subprocess.PIPE)
        end = time.monotonic() + 120
        # wait until this process has loaded the checkpoint and trains (it is past one more checkpoint)
        while max(_trials(out), default=-1) < (start[0] if start else 0) + 6:
            assert proc.poll() is None and time.monotonic() < end, proc.stderr.read().decode()
            time.sleep(0.01)
        time.sleep(rng.uniform(0.0, 1.0))
        kills_during_write += bool(list((out / "checkpoints").glob(".*.tmp")))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        proc.stderr.close()
        # nothing under a checkpoint's name is ever partial: every zip is whole, the newest buffer unpickles
        for zip_path in (out / "checkpoints").glob("model_*_steps.zip"):
            assert _complete_zip(zip_path), zip_path
        latest = latest_checkpoint(out / "checkpoints")
        if latest is not None and latest[2] is not None:
            assert load_from_pkl(latest[2]).size() > 0
    assert kills_during_write >= 1  # at least one kill hit a checkpoint being written
    done = subprocess.run(cmd + ["--resume"], env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr
    assert _trials(out) == list(range(total))
    assert latest_checkpoint(out / "checkpoints")[0] == total
