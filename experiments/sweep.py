"""Grids of independent cells run through joblib, appended atomically, resumable.

A sweep is a list of cells (dicts of parameters, each with a unique ``key``) and a function that turns
one cell into one result row. Finished rows are appended to ``results.jsonl`` in the output folder one
line at a time (a single write of a complete line, flushed and fsynced), so an interrupted sweep loses
at most the cells that were running; ``resume=True`` skips the keys already there. The backend is
joblib's: local processes by default, ``"ray"`` for an existing Ray cluster (``pip install ray``).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from pathlib import Path


def finished_keys(path: Path) -> set[str]:
    """Keys of the rows already in a results file (a torn last line, if any, is ignored)."""
    if not path.exists():
        return set()
    keys = set()
    for line in path.read_text().splitlines():
        try:
            keys.add(json.loads(line)["key"])
        except (json.JSONDecodeError, KeyError):
            continue
    return keys


def read_rows(path: Path) -> list[dict]:
    """All complete rows of a results file."""
    rows = []
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return rows


def _append(path: Path, row: dict) -> None:
    line = json.dumps(row, default=float) + "\n"
    if path.exists() and path.stat().st_size:
        with open(path, "rb") as fh:  # a torn last line (an interrupted write) gets its own line
            fh.seek(-1, os.SEEK_END)
            if fh.read(1) != b"\n":
                line = "\n" + line
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        os.write(fd, line.encode())
        os.fsync(fd)
    finally:
        os.close(fd)


def run_sweep(cells: Sequence[dict], fn: Callable[[dict], dict], out: str | Path, resume: bool = False,
              backend: str = "loky", jobs: int = 2, progress: bool = True) -> list[dict]:
    """Run ``fn`` on every cell not yet finished and return all rows (old and new) in cell order."""
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "results.jsonl"
    keys = [c["key"] for c in cells]
    if len(set(keys)) != len(keys):
        raise ValueError("cell keys must be unique")
    if not resume and path.exists():
        path.unlink()
    done = finished_keys(path)
    todo = [c for c in cells if c["key"] not in done]
    if todo:
        from joblib import Parallel, delayed, parallel_config

        bar = None
        if progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=len(cells), initial=len(cells) - len(todo), desc=f"cells ({folder.name})")
        if backend == "ray":
            try:
                from ray.util.joblib import register_ray
            except ImportError as exc:
                raise ValueError("backend 'ray' needs Ray: pip install 'ratff-gym[ray]'") from exc
            register_ray()
        with parallel_config(backend=backend, n_jobs=jobs):
            for row in Parallel(return_as="generator_unordered")(delayed(_cell)(fn, c) for c in todo):
                _append(path, row)
                if bar is not None:
                    bar.update(1)
        if bar is not None:
            bar.close()
    by_key = {r["key"]: r for r in read_rows(path)}
    return [by_key[k] for k in keys if k in by_key]


def _cell(fn: Callable[[dict], dict], cell: dict) -> dict:
    row = fn(cell)
    row["key"] = cell["key"]
    return row
