"""Timing, peak memory and atomic file writes."""

from __future__ import annotations

import gc
import os
import tempfile
import time
import tracemalloc
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class Timing:
    """Best and median wall time (s) of ``repeats`` calls, and the last call's result."""

    best: float
    median: float
    repeats: int
    result: Any = None


def time_call(fn: Callable[..., Any], prepare: Callable[[], tuple] | None = None, repeats: int = 5,
              budget_s: float = 10.0) -> Timing:
    """Time ``fn(*prepare())`` up to ``repeats`` times (at least once), stopping early once the calls
    have taken ``budget_s`` in total; ``prepare`` (untimed) builds fresh arguments for each call. The
    garbage collector is off during each call, as in ``timeit`` (a collection just before a short call
    would also leave the caches cold: about 1 ms more per trial)."""
    times, result = [], None
    spent = 0.0
    gc.collect()
    for _ in range(max(1, repeats)):
        args = prepare() if prepare is not None else ()
        gc.disable()
        try:
            start = time.perf_counter()
            result = fn(*args)
            elapsed = time.perf_counter() - start
        finally:
            gc.enable()
        times.append(elapsed)
        spent += elapsed
        if spent >= budget_s:
            break
    ordered = sorted(times)
    return Timing(ordered[0], ordered[len(ordered) // 2], len(times), result)


def peak_mb(fn: Callable[..., Any], prepare: Callable[[], tuple] | None = None) -> tuple[float, Any]:
    """Peak traced memory (MB, 1e6 bytes) allocated while running ``fn(*prepare())`` once, and its result.

    ``tracemalloc`` sees numpy's array buffers as well as Python objects; memory held before the call
    (e.g. the prepared arguments) is not counted. Pass the set-up inside ``fn`` to include it."""
    args = prepare() if prepare is not None else ()
    gc.collect()
    tracemalloc.start()
    try:
        tracemalloc.reset_peak()
        result = fn(*args)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return peak / 1e6, result


def write_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same folder and os.replace."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; results are ordinary files
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def measure(fn: Callable[..., Any], prepare: Callable[[], tuple] | None = None, repeats: int = 5,
            budget_s: float = 10.0, single_pass: bool = False, prepare_in_memory: bool = False,
            traced_timing: bool = False) -> tuple[Timing, float]:
    """(timing, peak MB) of ``fn(*prepare())``.

    The peak comes from a first call under tracemalloc; with ``prepare_in_memory`` the memory that
    ``prepare`` allocates counts too (matrices built before the timed work and alive during it). The
    timing is ``time_call``'s, except with ``single_pass`` (the quick variant) and, with
    ``traced_timing``, when the traced call alone took ``budget_s`` or more: the traced call is then the
    timing. Use ``traced_timing`` only for work made of a few large array operations (the lifted
    products), where tracing costs nothing; it slows code with many small allocations several-fold."""
    args = () if prepare is None or prepare_in_memory else prepare()
    gc.collect()
    tracemalloc.start()
    try:
        tracemalloc.reset_peak()
        if prepare is not None and prepare_in_memory:
            args = prepare()
        start = time.perf_counter()
        result = fn(*args)
        elapsed = time.perf_counter() - start
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    del args
    if single_pass or (traced_timing and elapsed >= budget_s):
        return Timing(elapsed, elapsed, 1, result), peak / 1e6
    del result
    return time_call(fn, prepare, repeats, budget_s), peak / 1e6
