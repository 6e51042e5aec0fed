"""Grids of independent cells, run on local processes or a Ray cluster, streamed to disk, resumable.

A sweep is a list of cells (dicts of parameters, each with a unique ``key``) and a function that turns
one cell into one result row. Each finished row is appended to ``results.jsonl`` in the output folder as
soon as its cell finishes (one write of a complete line, fsynced), so an interrupted sweep loses at most
the cells that were running; ``resume=True`` skips the keys already there.

Backends (the ``backend`` argument, ``--backend`` on the command line):

- ``"loky"`` (default): local worker processes (joblib's loky executor). A worker ends itself when the
  sweep's process dies, even by ``kill -9``, so an interrupted sweep leaves no processes behind.
- ``"threading"``: threads in this process (for cheap cells and tests).
- ``"ray"``: Ray tasks (``ray.remote`` + ``ray.wait``; ``pip install 'ratff-gym[ray]'``). Without
  ``address`` a private local Ray head (``ray start --head --block``, a child process that stops its Ray
  processes when the sweep's process dies, even by ``kill -9``) is started for the sweep and stopped after
  it; with
  ``address`` (e.g. ``"auto"`` or ``"10.0.0.1:6379"``, a cluster started by ``ray start --head``) the
  sweep joins that cluster and the driver keeps streaming rows to its own disk. Every node needs the
  project importable (``pip install -e .`` there).

Every backend runs a cell with one BLAS/OpenMP thread per worker (the loops are small; more threads
only fight over the cores), so the rows are bit-identical whichever backend computed them.

Nothing is lost: a sweep refuses to start over in a folder that already holds results unless
``overwrite=True`` (``--overwrite``), holds a lock on the folder while it runs (a second sweep into the
same folder is refused), and on resume skips lines of ``results.jsonl`` that are not a complete row it
wrote (each line carries a CRC of its content), says so, rewrites the file without them and recomputes
those cells.
"""

from __future__ import annotations

import contextlib
import contextvars
import json
import os
import sys
import tempfile
import threading
import time
import warnings
import zlib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

from ratff_gym.files import OutputLock, atomic_write_text

__all__ = ["BACKENDS", "DamagedResultsWarning", "SweepSettings", "check_jobs", "finished_keys", "read_rows",
           "run_sweep", "sweep_settings"]

BACKENDS = ("loky", "threading", "ray")
RESULTS = "results.jsonl"
#: Environment of a worker: one BLAS/OpenMP thread (see the module docstring).
WORKER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
_CHECK = "_check"


class DamagedResultsWarning(UserWarning):
    """Lines of a results file that are not complete rows were skipped; their cells are recomputed."""


@dataclass(frozen=True)
class SweepSettings:
    """Options of every :func:`run_sweep` in a :func:`sweep_settings` block (the command line's
    ``--overwrite`` and ``--address``), for experiments whose ``main`` does not pass them on."""

    overwrite: bool = False
    address: str | None = None


_SETTINGS: contextvars.ContextVar[SweepSettings | None] = contextvars.ContextVar("sweep_settings", default=None)


def _current() -> SweepSettings:
    return _SETTINGS.get() or SweepSettings()


@contextlib.contextmanager
def sweep_settings(**options) -> Iterator[SweepSettings]:
    """Set :class:`SweepSettings` fields (``overwrite=``, ``address=``) for the sweeps run in the block.

    Parameters
    ----------
    **options
        Fields of :class:`SweepSettings` to change; the others keep their current values.

    Yields
    ------
    SweepSettings
        The settings in force inside the block (the previous ones are restored after it).
    """
    settings = replace(_current(), **options)
    token = _SETTINGS.set(settings)
    try:
        yield settings
    finally:
        _SETTINGS.reset(token)


# ---------------------------------------------------------------------------------------------- the file
def _encode(row: dict) -> str:
    """One results line: the row as JSON with the CRC-32 of its canonical form."""
    canonical = json.dumps(row, sort_keys=True, default=float)
    plain = json.loads(canonical)
    plain[_CHECK] = f"{zlib.crc32(canonical.encode()):08x}"
    return json.dumps(plain, sort_keys=True) + "\n"


def _decode(line: str) -> dict | None:
    """The row of a results line, or None if the line is not a complete row written by :func:`_encode`."""
    try:
        row = json.loads(line)
    except json.JSONDecodeError:
        return None
    if not isinstance(row, dict) or not isinstance(row.get("key"), str):
        return None
    check = row.pop(_CHECK, None)
    if check != f"{zlib.crc32(json.dumps(row, sort_keys=True).encode()):08x}":
        return None
    return row


def _scan(path: Path) -> tuple[list[dict], list[str], list[int]]:
    """(rows, their raw lines, 1-based numbers of the damaged lines) of a results file."""
    rows, lines, damaged = [], [], []
    if path.exists():
        for number, line in enumerate(path.read_text(errors="replace").splitlines(), start=1):
            if not line.strip():
                continue
            row = _decode(line)
            if row is None:
                damaged.append(number)
            else:
                rows.append(row)
                lines.append(line)
    return rows, lines, damaged


def finished_keys(path: str | os.PathLike) -> set[str]:
    """Keys of the complete rows in a results file (damaged lines, e.g. a torn last line, are ignored).

    Parameters
    ----------
    path : str or os.PathLike
        The results file (``results.jsonl``); a missing file has no rows.

    Returns
    -------
    set of str
        The ``key`` of every complete row.
    """
    return {r["key"] for r in _scan(Path(path))[0]}


def read_rows(path: str | os.PathLike) -> list[dict]:
    """All complete rows of a results file, in file order.

    Parameters
    ----------
    path : str or os.PathLike
        The results file (``results.jsonl``); a missing file has no rows.

    Returns
    -------
    list of dict
        The rows, without their check field; damaged lines are skipped.
    """
    return _scan(Path(path))[0]


def _repair(path: Path) -> None:
    """Rewrite a results file without its damaged lines, saying which were dropped."""
    _, lines, damaged = _scan(path)
    if not damaged:
        return
    shown = ", ".join(map(str, damaged[:10])) + (", ..." if len(damaged) > 10 else "")
    warnings.warn(f"{path}: skipped {len(damaged)} damaged line(s) (line {shown}: not a complete result row); "
                  "their cells are recomputed", DamagedResultsWarning, stacklevel=3)
    atomic_write_text(path, "".join(line + "\n" for line in lines))


def _append(path: Path, row: dict) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)  # umask applies, as for any file
    try:
        os.write(fd, _encode(row).encode())
        os.fsync(fd)
    finally:
        os.close(fd)


# ---------------------------------------------------------------------------------------------- running
def run_sweep(cells: Sequence[dict], fn: Callable[[dict], dict], out: str | os.PathLike, resume: bool = False,
              backend: str = "loky", jobs: int = 2, progress: bool = True, *, overwrite: bool | None = None,
              address: str | None = None) -> list[dict]:
    """Run ``fn`` on every cell not yet finished and return all rows (old and new) in cell order.

    Parameters
    ----------
    cells
        Dicts of JSON-serialisable parameters, each with a unique string ``"key"``.
    fn
        ``fn(cell) -> dict``: one result row (JSON-serialisable; ``"key"`` is added). Must be picklable
        for the process and Ray backends (a module-level function).
    out
        Output folder; rows go to ``out/results.jsonl``.
    resume
        Keep the rows already in ``out`` and compute only the missing cells.
    backend
        ``"loky"`` (local processes), ``"threading"`` or ``"ray"`` (see the module docstring).
    jobs
        Cells run at once: worker processes or threads, or Ray tasks in flight. ``-1``: one per CPU of
        this machine (or of the Ray cluster).
    progress
        Show a progress bar (tqdm) of the finished cells.
    overwrite
        Replace results already in ``out`` (without it, and without ``resume``, a folder that holds
        results is refused). None: from :func:`sweep_settings` (default False).
    address
        Ray only: the cluster to join (``"auto"``, ``"host:port"``); None starts a private local instance.
        None: from :func:`sweep_settings`.

    Returns
    -------
    list of dict
        One row per finished cell, in the order of ``cells``.

    Raises
    ------
    ValueError
        Duplicate keys, an unknown backend, a bad ``jobs``, or ``resume`` together with ``overwrite``.
    FileExistsError
        ``out`` already holds results and neither ``resume`` nor ``overwrite`` was given.
    ratff_gym.files.OutputInUseError
        Another sweep is writing into ``out``.
    """
    settings = _current()
    overwrite = settings.overwrite if overwrite is None else overwrite
    address = settings.address if address is None else address
    keys = [c["key"] for c in cells]
    if len(set(keys)) != len(keys):
        raise ValueError("cell keys must be unique")
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if address is not None and backend != "ray":
        raise ValueError(f"--address joins a Ray cluster; it needs --backend ray (got backend {backend!r})")
    if resume and overwrite:
        raise ValueError("give --resume (continue the sweep) or --overwrite (replace it), not both")
    workers = check_jobs(jobs, backend)
    folder = Path(out)
    path = folder / RESULTS
    with OutputLock(folder, "sweep"):
        if path.exists() and path.stat().st_size and not resume:
            if not overwrite:
                raise FileExistsError(f"{folder} already holds {len(read_rows(path))} results of a sweep; pass "
                                      "--resume to continue it or --overwrite to replace them")
            path.unlink()
        if resume:
            _repair(path)
        done = finished_keys(path)
        todo = [c for c in cells if c["key"] not in done]
        if todo:
            bar = None
            if progress:
                from tqdm.auto import tqdm

                bar = tqdm(total=len(cells), initial=len(cells) - len(todo), desc=f"cells ({folder.name})")
            try:
                for row in _execute(todo, fn, backend, workers, address):
                    _append(path, row)
                    if bar is not None:
                        bar.update(1)
            finally:
                if bar is not None:
                    bar.close()
        by_key = {r["key"]: r for r in read_rows(path)}
    return [by_key[k] for k in keys if k in by_key]


def check_jobs(jobs, backend: str) -> int:
    """The number of workers ``jobs`` asks for on ``backend`` (-1: one per CPU; for Ray resolved when the
    cluster is known), or ValueError saying what is allowed.

    Parameters
    ----------
    jobs : int
        Cells to run at once: a positive integer, or -1 for one per CPU.
    backend : str
        One of ``BACKENDS``; only ``"ray"`` is treated differently (no local limit, -1 kept).

    Returns
    -------
    int
        The number of workers (-1 kept as is for Ray).

    Raises
    ------
    ValueError
        If ``jobs`` is not a positive integer or -1, or asks for more than 4 local workers per CPU.
    """
    if isinstance(jobs, bool) or not isinstance(jobs, int) or (jobs < 1 and jobs != -1):
        raise ValueError(f"jobs must be a positive integer or -1 (one per CPU), got {jobs!r}")
    if backend == "ray":
        return jobs
    cpus = os.cpu_count() or 1
    if jobs == -1:
        return cpus
    limit = 4 * cpus
    if jobs > limit:
        raise ValueError(f"jobs={jobs} local workers on a machine with {cpus} CPUs; use at most {limit} "
                         "(or --backend ray to spread a sweep over a cluster)")
    return jobs


def _execute(todo: list[dict], fn, backend: str, jobs: int, address: str | None) -> Iterator[dict]:
    """Rows of the cells in ``todo`` in the order they finish."""
    if backend == "ray":
        yield from _execute_ray(todo, fn, jobs, address)
        return
    from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait

    workers = min(jobs, len(todo))
    if backend == "threading":
        executor = ThreadPoolExecutor(max_workers=workers)
    else:
        from joblib.externals.loky import ProcessPoolExecutor

        executor = ProcessPoolExecutor(max_workers=workers, initializer=_watch_parent, initargs=(os.getpid(),),
                                       env=WORKER_ENV)
    clean = False
    pending: set = set()
    try:
        pending = {executor.submit(_cell, fn, c) for c in todo}
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            failed = [f for f in finished if f.exception() is not None]
            for future in finished:  # rows that finished with a failing one are still written
                if future.exception() is None:
                    yield future.result()
            if failed:
                raise failed[0].exception()
        clean = True
    finally:
        for future in pending if not clean else ():
            future.cancel()
        if backend == "threading":
            executor.shutdown(wait=clean, cancel_futures=True)
        else:  # after a failure the workers are killed, and waited for: while loky's manager thread still
            # forks replacements, a child between fork and exec shares the output lock and holds it
            executor.shutdown(wait=True, kill_workers=not clean)


def _execute_ray(todo: list[dict], fn, jobs: int, address: str | None) -> Iterator[dict]:
    try:
        import ray
    except ImportError as exc:
        raise ValueError("backend 'ray' needs Ray: pip install 'ratff-gym[ray]'") from exc
    head = None
    connected = False
    try:
        if not ray.is_initialized():
            if address is None:
                head, address = _start_local_head(jobs if jobs > 0 else os.cpu_count() or 1)
            runtime_env = {"env_vars": {**WORKER_ENV, "PYTHONPATH": _python_path()}}
            _connect(ray, address, runtime_env, head)
            connected = True
        limit = jobs if jobs > 0 else max(int(ray.cluster_resources().get("CPU", 1)), 1)
        task = ray.remote(num_cpus=1)(_cell)
        fn_ref = ray.put(fn)
        queue = iter(todo)
        pending: list = []
        try:
            while True:
                for cell in queue:
                    pending.append(task.remote(fn_ref, cell))
                    if len(pending) >= limit:
                        break
                if not pending:
                    break
                ready, pending = ray.wait(pending, num_returns=1)
                for ref in ready:
                    yield ray.get(ref)
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)
    finally:
        if connected:
            ray.shutdown()
        if head is not None:
            _stop_local_head(head)


def ensure_ray_token() -> None:
    """Give a private Ray head an authentication token (Ray 2.61 and later refuse ``ray start --head``
    without one, token authentication being their default).

    The user's own token is used where there is one (``RAY_AUTH_TOKEN``, ``RAY_AUTH_TOKEN_PATH`` or
    ``~/.ray/auth_token``), and nothing is done with ``RAY_AUTH_MODE=disabled``. Otherwise a random token is
    written to a file only this user can read, in a private temporary folder kept for this process, and
    ``RAY_AUTH_TOKEN_PATH`` points to it: this process and the Ray processes it starts inherit it (older
    Ray versions ignore it).
    """
    import atexit
    import secrets
    import shutil

    if os.environ.get("RAY_AUTH_MODE", "").lower() == "disabled" or os.environ.get("RAY_AUTH_TOKEN"):
        return
    given = os.environ.get("RAY_AUTH_TOKEN_PATH")
    if (given and os.path.exists(given)) or (not given and (Path.home() / ".ray" / "auth_token").exists()):
        return
    folder = tempfile.mkdtemp(prefix="ratff-ray-")  # mode 0700
    atexit.register(shutil.rmtree, folder, True)
    path = os.path.join(folder, "auth_token")
    with os.fdopen(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600), "w") as fh:
        fh.write(secrets.token_hex(32))
    os.environ["RAY_AUTH_TOKEN_PATH"] = path


def _start_local_head(cpus: int):
    """A private Ray head for one sweep: ``ray start --head --block`` as a child process that gets SIGTERM
    (and then stops every Ray process it started) when this process dies, even by ``kill -9``."""
    import signal
    import socket
    import subprocess

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]

    end_with_parent = None
    if sys.platform.startswith("linux"):
        import ctypes

        prctl = ctypes.CDLL(None).prctl  # looked up here: the child must not import between fork and exec
        sigterm = int(signal.SIGTERM)

        def end_with_parent() -> None:
            prctl(1, sigterm)  # PR_SET_PDEATHSIG = 1

    ensure_ray_token()
    cmd = [sys.executable, "-m", "ray.scripts.scripts", "start", "--head", "--block", f"--port={port}",
           f"--num-cpus={cpus}", "--include-dashboard=false", "--disable-usage-stats"]
    log = tempfile.TemporaryFile()  # not a pipe: a chatty head must never block on a full pipe
    head = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                            preexec_fn=end_with_parent)
    head.log = log
    return head, f"127.0.0.1:{port}"


def _connect(ray, address: str, runtime_env: dict, head, timeout: float = 180.0) -> None:
    """``ray.init(address=...)``; for our own head, retried until it is up (or has failed)."""
    end = time.monotonic() + timeout
    while True:
        try:
            ray.init(address=address, runtime_env=runtime_env, log_to_driver=False, configure_logging=False)
            return
        except ConnectionError:
            if head is None or time.monotonic() > end:
                raise
            if head.poll() is not None:
                head.log.seek(0)
                err = head.log.read().decode(errors="replace").strip().splitlines()[-3:]
                raise RuntimeError(f"the local Ray head failed to start: {' '.join(err)}") from None
            time.sleep(0.5)


def _stop_local_head(head) -> None:
    import signal
    import subprocess

    if head.poll() is None:
        head.send_signal(signal.SIGTERM)  # ray start --block stops the processes it started
        try:
            head.wait(timeout=60)
        except subprocess.TimeoutExpired:
            head.kill()
            head.wait()
    head.log.close()


def _python_path() -> str:
    """PYTHONPATH for Ray workers: this project's folder first (so a checkout that is not installed runs)."""
    root = str(Path(__file__).resolve().parents[1])
    rest = [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p and p != root]
    return os.pathsep.join([root, *rest])


def _cell(fn: Callable[[dict], dict], cell: dict) -> dict:
    row = dict(fn(cell))
    row["key"] = cell["key"]
    return row


def _watch_parent(parent: int) -> None:
    """Worker initializer: end this worker when the sweep's process is gone (no orphans after kill -9)."""
    if sys.platform.startswith("linux"):
        try:  # the kernel sends SIGKILL when the parent dies
            import ctypes
            import signal

            ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG = 1
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent:  # the parent died before the line above ran
        os._exit(1)

    def watch() -> None:  # portable fallback (and a second line of defence)
        while True:
            time.sleep(0.5)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, name="watch-sweep-parent", daemon=True).start()
