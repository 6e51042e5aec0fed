"""Measurements of ``benchmarks.limits`` in a fresh process, for any version of the code.

Run as a script (``python benchmarks/limits_worker.py TASKS_JSON``) with ``PYTHONPATH`` pointing at the
tree to measure (this project, or a worktree of an older commit: the script imports only ``ratff_gym``
and ``gymnasium`` from it, no benchmark helpers). Prints one JSON object: a list of results, one per task.

Tasks (dicts): ``{"kind": "trial", "N", "basis", "noise", "thetas"}`` times one ``env.step`` per theta
(fresh theta each call), in wall and in process CPU time, and reports the thread count and whether
numba's thread pool was started; ``{"kind": "sequential", "N", "thetas"}`` one loop of ``env.step`` over all
thetas; ``{"kind": "vector", "N", "thetas"}`` one batched step of the vector entry point (the thetas are
the batch), three times; ``{"kind": "import"}`` the time of ``import ratff_gym`` after its
dependencies; ``{"kind": "first_trial"}`` the wall time from nothing imported to the end of the first
``env.step`` and the process's CPU time by then (``cpu_s``: what the wall time is on an idle core).
``{"kind": "control", "N", "repeats", "match"}`` a single-threaded control computation
(``scipy.signal.sosfilt``: a recursive filter of 4 sections over N samples, no BLAS, no threads) of the
same CPU time as the trial of task number ``match`` of the same list (passes of the filter calibrated
in process CPU time, which the load does not change), timed like a trial: what any CPU-bound process
of one thread and that length gets from the machine (under time slicing a call's wall time depends on
its length, hence the same length).
``repeats`` sets how many calls are timed (medians are taken by the caller); the first
``WARM_UP`` calls of a trial (distinct thetas, like the timed ones) are not timed.
"""

from __future__ import annotations

import gc
import json
import os
import sys
import time

#: Untimed trials after the env is built (first calls of the process: caches, lazy imports).
WARM_UP = 3
#: Untimed passes of the control filter that measure its CPU time per pass.
CALIBRATION_PASSES = 9


def _reference(N: int):
    import numpy as np

    from ratff_gym.references import default_move, fourth_order_reference

    x = fourth_order_reference(default_move(), 1.0 / 2500.0, pre=500)
    return np.concatenate([x, np.full(N - x.size, x[-1])])


def _basis(kind: str):
    from ratff_gym import Polynomial, Rational

    return Rational() if kind == "rational" else Polynomial()


def _timed(fn, args_list):
    """Wall times of ``fn(*args)`` for each args."""
    return _timed_cpu(fn, args_list)["times"]


def _timed_cpu(fn, args_list) -> dict:
    """Wall times (``times``) and CPU times of the whole process (``cpu_times``: every thread's, so a call
    that ran more than one thread shows CPU > wall, and one that waited for a core CPU < wall) of each
    call, and the process's thread count after them (``threads``, Linux; None elsewhere)."""
    times, cpu = [], []
    for args in args_list:
        gc.disable()
        start, start_cpu = time.perf_counter(), time.process_time()
        fn(*args)
        cpu.append(time.process_time() - start_cpu)
        times.append(time.perf_counter() - start)
        gc.enable()
    return {"times": times, "cpu_times": cpu, "threads": _thread_count()}


def _thread_count() -> int | None:
    """OS threads of this process (idle BLAS pool threads included), from /proc; None without it."""
    try:
        return len(os.listdir("/proc/self/task"))
    except OSError:
        return None


def run_task(task: dict, earlier: list[dict] | None = None) -> dict:
    """One task (see the module docstring), measured in this process.

    Parameters
    ----------
    task : dict
        ``kind`` ("trial", "sequential", "vector", "control", "import" or "first_trial") and, for the first
        three, ``N`` (samples), ``thetas``, optionally ``basis``, ``noise`` (m) and ``repeats``; for
        "control" ``N``, ``repeats`` and ``match``.
    earlier : list of dict or None
        Results of the tasks before this one in the same process ("control" reads its ``match``).

    Returns
    -------
    dict
        "trial": ``times``, ``cpu_times`` (s), ``threads`` and, with numba loaded, ``numba_pool``;
        "control": ``times``, ``cpu_times`` (s), ``threads`` and ``passes``;
        "sequential", "vector": ``times`` (s); "import": ``deps_s`` and ``seconds`` (s); "first_trial":
        ``seconds`` and ``cpu_s`` (s).

    Raises
    ------
    ValueError
        For an unknown ``kind``.
    """
    kind = task["kind"]
    if kind == "first_trial":  # must come first in its process
        start = time.perf_counter()
        import numpy as np

        from ratff_gym import FlexibleStageEnv

        env = FlexibleStageEnv(noise_std=1e-8)
        env.reset(seed=0)
        env.step(np.zeros(env.basis.n_params))
        import resource

        usage = resource.getrusage(resource.RUSAGE_SELF)
        return {"seconds": time.perf_counter() - start, "cpu_s": usage.ru_utime + usage.ru_stime}
    if kind == "import":
        start = time.perf_counter()
        import control  # noqa: F401
        import gymnasium  # noqa: F401
        import matplotlib  # noqa: F401
        import numpy  # noqa: F401
        import scipy.linalg  # noqa: F401
        import scipy.signal  # noqa: F401
        deps = time.perf_counter() - start
        start = time.perf_counter()
        import ratff_gym  # noqa: F401
        return {"deps_s": deps, "seconds": time.perf_counter() - start}
    if kind == "control":
        import numpy as np
        from scipy import signal

        N, repeats = int(task["N"]), int(task.get("repeats", 5))
        sos = signal.butter(8, 0.05, output="sos")
        x = np.random.default_rng(0).standard_normal(N)
        per_pass = []
        for _ in range(CALIBRATION_PASSES):
            start_cpu = time.process_time()
            signal.sosfilt(sos, x)
            per_pass.append(time.process_time() - start_cpu)
        per_pass = sorted(per_pass)[len(per_pass) // 2]
        target = sorted(earlier[int(task["match"])]["cpu_times"])[len(earlier[int(task["match"])]["cpu_times"]) // 2]
        passes = max(1, round(target / max(per_pass, 1e-9)))

        def control():
            for _ in range(passes):
                signal.sosfilt(sos, x)
        result = _timed_cpu(control, [()] * repeats)
        result["passes"] = passes
        return result
    import gymnasium as gym
    import numpy as np

    from ratff_gym import FlexibleStageEnv

    N = int(task["N"])
    thetas = np.asarray(task["thetas"], dtype=float)
    noise = float(task.get("noise", 1e-8))
    r = _reference(N)
    repeats = int(task.get("repeats", 5))
    if kind == "trial":
        env = FlexibleStageEnv(reference=r, basis=_basis(task.get("basis", "rational")), noise_std=noise)
        env.reset(seed=0)
        for i in range(WARM_UP):
            env.step(thetas[-1 - i % len(thetas)])
        idx = np.arange(repeats) % len(thetas)
        result = _timed_cpu(env.step, [(thetas[i],) for i in idx])
        numba = sys.modules.get("numba")
        if numba is not None:  # numba's thread pool starts only for parallel code: it must not have
            from numba.np.ufunc import parallel

            result["numba_pool"] = bool(getattr(parallel, "_is_initialized", False))
        return result
    if kind == "sequential":
        env = FlexibleStageEnv(reference=r, basis=_basis(task.get("basis", "rational")), noise_std=noise)
        env.reset(seed=0)
        env.step(thetas[0])

        def loop():
            for th in thetas:
                env.step(th)
        return {"times": _timed(loop, [()] * repeats)}
    if kind == "vector":
        import ratff_gym  # noqa: F401  (registers the ids)

        venv = gym.make_vec("ratff_gym/FlexibleStage-v0", num_envs=len(thetas), vectorization_mode="vector_entry_point",
                            reference=r, basis=_basis(task.get("basis", "rational")), noise_std=noise)
        venv.reset(seed=0)
        venv.step(thetas)
        return {"times": _timed(venv.step, [(thetas,)] * repeats)}
    raise ValueError(f"unknown task kind {kind!r}")


def main(argv: list[str]) -> int:
    """Run the tasks and print their results as one JSON list.

    Parameters
    ----------
    argv : list of str
        One JSON list of tasks; empty: the list is read from stdin.

    Returns
    -------
    int
        The exit status, 0.
    """
    tasks = json.loads(argv[0]) if argv else json.load(sys.stdin)
    results: list[dict] = []
    for t in tasks:
        results.append(run_task(t, results))
    print(json.dumps(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
