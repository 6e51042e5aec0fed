"""Sweeps that must not lose or corrupt a run: overwrite refusal, damaged result lines, a second writer,
kill -9 without orphaned workers, file permissions, and the Ray backend against the local one."""

from __future__ import annotations

import json
import os
import secrets
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from experiments import cli
from experiments.sweep import DamagedResultsWarning, read_rows, run_sweep, sweep_settings
from ratff_gym.files import OutputInUseError, OutputLock, atomic_write_text

ROOT = Path(__file__).resolve().parents[1]


def _square(cell):
    return {"value": cell["x"] ** 2}


def _cells(n):
    return [{"key": f"c{i}", "x": i} for i in range(n)]


def _python(code: str, **popen) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen([sys.executable, "-c", textwrap.dedent(code)], env=env, **popen)


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state != "Z"  # a zombie has ended; it only waits to be reaped


def _wait_for(predicate, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


# ---------------------------------------------------------------------------------------------- nothing lost
def test_rerun_into_a_finished_sweep_is_refused_unless_overwrite(tmp_path):
    run_sweep(_cells(3), _square, tmp_path, backend="threading", progress=False)
    before = (tmp_path / "results.jsonl").read_bytes()
    with pytest.raises(FileExistsError, match=r"holds 3 results.*--resume.*--overwrite"):
        run_sweep(_cells(3), _square, tmp_path, backend="threading", progress=False)
    assert (tmp_path / "results.jsonl").read_bytes() == before  # nothing deleted
    rows = run_sweep(_cells(2), lambda c: {"value": -c["x"]}, tmp_path, backend="threading", progress=False,
                     overwrite=True)
    assert [r["value"] for r in rows] == [0, -1] and len(read_rows(tmp_path / "results.jsonl")) == 2
    with sweep_settings(overwrite=True):  # how the command line passes --overwrite to an experiment
        assert len(run_sweep(_cells(1), _square, tmp_path, backend="threading", progress=False)) == 1
    with pytest.raises(ValueError, match="not both"):
        run_sweep(_cells(1), _square, tmp_path, resume=True, overwrite=True, progress=False)


def test_cli_rerun_without_resume_is_one_line_error(tmp_path, capsys, monkeypatch):
    out = tmp_path / "noise"
    (out / "cells").mkdir(parents=True)
    (out / "cells" / "results.jsonl").write_text("")
    run_sweep(_cells(1), _square, out / "cells", backend="threading", progress=False, overwrite=True)
    assert cli.main(["experiment", "noise", "--quick", "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--overwrite" in err and "Traceback" not in err


def test_damaged_result_lines_are_skipped_said_and_recomputed(tmp_path):
    run_sweep(_cells(4), _square, tmp_path, backend="threading", jobs=1, progress=False)  # lines in cell order
    path = tmp_path / "results.jsonl"
    lines = path.read_text().splitlines()
    good = json.loads(lines[0])
    lacking = {k: v for k, v in json.loads(lines[1]).items() if k != "value"}  # a row that lacks a field
    edited = {**json.loads(lines[2]), "value": 123}  # a row whose content no longer matches its check
    path.write_text("\n".join([json.dumps(good), json.dumps(lacking), json.dumps(edited), "[1, 2]", "42",
                               '{"key": "c3"}', "null", '{"key": "c3", "val']) + "\n")
    calls = []

    def counting(cell):
        calls.append(cell["key"])
        return _square(cell)

    with pytest.warns(DamagedResultsWarning, match=r"skipped 7 damaged line\(s\)"):
        rows = run_sweep(_cells(4), counting, tmp_path, resume=True, backend="threading", jobs=1, progress=False)
    assert sorted(calls) == ["c1", "c2", "c3"]
    assert [r["value"] for r in rows] == [0, 1, 4, 9]
    assert len(path.read_text().splitlines()) == 4  # repaired: only complete rows are left
    with pytest.warns() as record:  # a second resume finds nothing damaged and runs nothing
        run_sweep(_cells(4), counting, tmp_path, resume=True, backend="threading", progress=False)
        import warnings

        warnings.warn("sentinel", UserWarning, stacklevel=1)
    assert [str(w.message) for w in record] == ["sentinel"] and len(calls) == 3


def test_results_and_atomic_files_get_ordinary_permissions(tmp_path):
    old = os.umask(0o027)
    try:
        run_sweep(_cells(1), _square, tmp_path / "s", backend="threading", progress=False)
        atomic_write_text(tmp_path / "a.txt", "x")
        plain = tmp_path / "plain.txt"
        plain.write_text("x")
    finally:
        os.umask(old)
    expected = plain.stat().st_mode & 0o777
    assert expected == 0o640
    assert (tmp_path / "a.txt").stat().st_mode & 0o777 == expected
    assert (tmp_path / "s" / "results.jsonl").stat().st_mode & 0o777 == expected


def test_bad_jobs_and_address_are_clear_errors(tmp_path, capsys):
    with pytest.raises(ValueError, match=r"jobs=1000000 local workers .* at most"):
        run_sweep(_cells(1), _square, tmp_path, jobs=1_000_000, progress=False)
    with pytest.raises(ValueError, match="positive integer or -1"):
        run_sweep(_cells(1), _square, tmp_path, jobs=0, progress=False)
    with pytest.raises(ValueError, match="needs --backend ray"):
        run_sweep(_cells(1), _square, tmp_path, address="auto", progress=False)
    assert not (tmp_path / "results.jsonl").exists()
    for argv in (["experiment", "noise", "--jobs", "1000000", "--out", str(tmp_path / "j")],
                 ["experiment", "noise", "--address", "auto", "--out", str(tmp_path / "a")]):
        assert cli.main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and err.startswith("ratff: error:"), err


# ---------------------------------------------------------------------------------------------- processes
SLOW_SWEEP = """
import os, sys, time
from pathlib import Path
from experiments.sweep import run_sweep

folder, pids = Path(sys.argv[1]), Path(sys.argv[2])

def slow(cell):
    (pids / str(os.getpid())).touch()
    time.sleep(float(cell["sleep"]))
    return {"pid": os.getpid()}

run_sweep([{"key": f"c{i}", "sleep": sys.argv[3]} for i in range(4)], slow, folder, backend=BACKEND, jobs=2,
          progress=False)
"""


def _start_slow_sweep(tmp_path, sleep: float, name: str = "out",
                      backend: str = "loky") -> tuple[subprocess.Popen, Path, Path]:
    folder, pids = tmp_path / name, tmp_path / f"{name}-pids"
    pids.mkdir()
    code = SLOW_SWEEP.replace("sys.argv[1]", repr(str(folder))).replace("sys.argv[2]", repr(str(pids)))
    code = code.replace("BACKEND", repr(backend))
    proc = _python(code.replace("sys.argv[3]", repr(str(sleep))), stderr=subprocess.PIPE if sleep < 10 else None)
    return proc, folder, pids


def test_a_second_writer_into_the_same_folder_is_refused(tmp_path):
    """The sweep runs in a child process; this process is the second writer."""
    proc, folder, pids = _start_slow_sweep(tmp_path, 2)
    try:
        _wait_for(lambda: any(pids.iterdir()) or proc.poll() is not None, 120, "the first sweep's workers")
        with pytest.raises(OutputInUseError, match=rf"in use by another sweep \(pid {proc.pid}\).*another --out"):
            run_sweep([{"key": "c0", "sleep": 0}], _square, folder, resume=True, backend="threading", progress=False)
        assert proc.poll() is None  # the refusal came while the first sweep was still running
        err = proc.communicate(timeout=120)[1].decode()
        assert proc.returncode == 0, err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    rows = read_rows(folder / "results.jsonl")
    assert sorted(r["key"] for r in rows) == ["c0", "c1", "c2", "c3"]  # no cell twice, none from the second
    with OutputLock(folder):  # released when its holder ended
        pass


def test_kill_9_of_a_sweep_leaves_no_worker_processes(tmp_path):
    proc, folder, pids = _start_slow_sweep(tmp_path, 60)
    try:
        _wait_for(lambda: len(list(pids.iterdir())) >= 2 or proc.poll() is not None, 120, "two workers")
        workers = [int(p.name) for p in pids.iterdir()]
        assert len(workers) == 2 and all(_alive(w) for w in workers)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        _wait_for(lambda: not any(_alive(w) for w in workers), 10, "the workers to end")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    # the folder is usable again: the lock went with the killed process
    assert run_sweep(_cells(1), _square, folder, resume=True, backend="threading", progress=False)


# ---------------------------------------------------------------------------------------------- ray
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_ray_cluster_gives_the_same_rows_as_local_processes(tmp_path, monkeypatch):
    """A real Ray head (``ray start --head``) joined with ``address=``, against the loky backend."""
    pytest.importorskip("ray")
    from experiments.noise import cell

    # the cluster's token, as `ray get-auth-token --generate` makes it, here under tmp_path (Ray >= 2.61)
    token = tmp_path / "auth_token"
    token.write_text(secrets.token_hex(32))
    token.chmod(0o600)
    monkeypatch.setenv("RAY_AUTH_TOKEN_PATH", str(token))

    cells = [{"key": f"iv-rational-{n:g}-{s}", "method": "iv", "basis": "rational", "noise": n, "seed": s}
             for n, s in ((0.0, 0), (1e-8, 0), (1e-8, 1))]
    local = run_sweep(cells, cell, tmp_path / "loky", backend="loky", jobs=2, progress=False)
    port = _free_port()
    head = subprocess.Popen(["ray", "start", "--head", "--block", f"--port={port}", "--num-cpus=2",
                             "--include-dashboard=false", "--disable-usage-stats"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        remote = run_sweep(cells, cell, tmp_path / "ray", backend="ray", jobs=2, progress=False,
                           address=f"127.0.0.1:{port}")
    finally:
        head.send_signal(signal.SIGTERM)  # ray start --block stops the processes it started
        try:
            head.wait(timeout=60)
        finally:
            try:
                os.killpg(head.pid, signal.SIGKILL)  # whatever of this head's group is left
            except ProcessLookupError:
                pass
    assert remote == local  # bit-identical rows, whichever backend computed them
    assert len(read_rows(tmp_path / "ray" / "results.jsonl")) == 3
    # and a private local instance (no address), resuming after one cell
    first = run_sweep(cells[:1], cell, tmp_path / "ray-local", backend="ray", jobs=2, progress=False)
    rows = run_sweep(cells, cell, tmp_path / "ray-local", resume=True, backend="ray", jobs=2, progress=False)
    assert first == local[:1] and rows == local


def _fails_on_three(cell):
    if cell["x"] == 3:
        raise ValueError("cell 3 fails")
    return _square(cell)


def test_a_failing_cell_stops_the_sweep_but_keeps_the_finished_rows(tmp_path):
    with pytest.raises(ValueError, match="cell 3 fails"):
        run_sweep(_cells(4), _fails_on_three, tmp_path, backend="loky", jobs=2, progress=False)
    kept = {r["key"] for r in read_rows(tmp_path / "results.jsonl")}
    assert "c3" not in kept and kept <= {"c0", "c1", "c2"}
    rows = run_sweep(_cells(4), _square, tmp_path, resume=True, backend="threading", progress=False)
    assert [r["value"] for r in rows] == [0, 1, 4, 9]


def _descendants(pid: int) -> set[int]:
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except (FileNotFoundError, ProcessLookupError, IndexError):
            continue
        children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    found, todo = set(), [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            if child not in found:
                found.add(child)
                todo.append(child)
    return found


@pytest.mark.slow
def test_kill_9_of_a_ray_sweep_leaves_no_ray_processes(tmp_path):
    """The private local Ray head of a sweep, and every process it started, ends with the sweep."""
    pytest.importorskip("ray")
    if not sys.platform.startswith("linux"):
        pytest.skip("process tree read from /proc")
    proc, folder, pids = _start_slow_sweep(tmp_path, 120, backend="ray")
    try:
        _wait_for(lambda: len(list(pids.iterdir())) >= 2 or proc.poll() is not None, 240, "two Ray tasks")
        tree = _descendants(proc.pid)
        workers = {int(p.name) for p in pids.iterdir()}
        assert workers <= tree and len(tree) > 4  # head, GCS, raylet, agents, workers
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        _wait_for(lambda: not any(_alive(p) for p in tree), 90, f"Ray's processes {sorted(tree)} to end")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
