"""Timing and peak memory of a call (files are written with :mod:`ratff_gym.files`)."""

from __future__ import annotations

import gc
import time
import tracemalloc
from collections.abc import Callable
from dataclasses import dataclass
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
    have taken ``budget_s`` in total. The garbage collector is off during each call, as in ``timeit`` (a
    collection just before a short call would also leave the caches cold).

    Parameters
    ----------
    fn : callable
        The timed call.
    prepare : callable, optional
        Builds fresh arguments for each call (untimed).
    repeats : int
        Most calls.
    budget_s : float
        Total time (s) after which no further call is made.

    Returns
    -------
    Timing
        Best and median wall time (s) and the last result.
    """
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


def measure(fn: Callable[..., Any], prepare: Callable[[], tuple] | None = None, repeats: int = 5,
            budget_s: float = 10.0, single_pass: bool = False, prepare_in_memory: bool = False,
            traced_timing: bool = False) -> tuple[Timing, float]:
    """(timing, peak MB) of ``fn(*prepare())``.

    The peak comes from a first call under tracemalloc; with ``prepare_in_memory`` the memory that
    ``prepare`` allocates counts too (matrices built before the timed work and alive during it). The
    timing is ``time_call``'s, except with ``single_pass`` (the quick variant) and, with
    ``traced_timing``, when the traced call alone took ``budget_s`` or more: the traced call is then the
    timing. Use ``traced_timing`` only for work made of a few large array operations (the lifted
    products), where tracing costs nothing; it slows code with many small allocations several-fold.

    Parameters
    ----------
    fn, prepare, repeats, budget_s
        As in :func:`time_call`.
    single_pass : bool
        Time the traced call only.
    prepare_in_memory : bool
        Count the memory ``prepare`` allocates.
    traced_timing : bool
        Use the traced call as the timing when it alone took ``budget_s`` or more.

    Returns
    -------
    (Timing, float)
        The timing and the peak traced memory (MB, 1e6 bytes).
    """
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
