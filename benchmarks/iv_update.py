"""One IV update (issue 12, point 4), timed in this tree and, optionally, in a reference tree.

The update timed is the second one of a task: a learner that has learned from a feedback-only trial
learns from the trial at the theta it proposed (``copy.deepcopy(learner).observe(*trial)``), on the
default wafer stage with the default move padded to N samples and 1e-8 m of measurement noise. Each
tree runs in its own fresh process (``PYTHONPATH=tree``), alternately, ``rounds`` times; the median per
side is reported, and the ratio reference / ours. The script also checks that both trees give the same
theta (relative difference), so a faster update that changes the result shows, and how far this tree's
theta moves under one-ulp changes of the measured error (the resolution of that comparison).

Run: ``python -m benchmarks.iv_update --reference PATH`` (PATH: a worktree of an older commit, e.g.
``git worktree add /tmp/ratff-ref e69e9ad``); ``--sizes 10000 100000``, ``--rounds 3``,
``--repeats 3``, ``--kinds rational polynomial``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parents[1]

#: What the worker process runs: builds the problem from the tree's public API, times the update.
WORKER = r'''
import copy, json, sys, time
import numpy as np
from learners import IVFeedforward
from ratff_gym import FlexibleStageEnv, Polynomial, Rational, plants
from ratff_gym.references import default_move, fourth_order_reference

def reference_of_length(N):
    x = fourth_order_reference(default_move(), plants.WAFER_TS, pre=500)
    return np.concatenate([x, np.full(N - x.size, x[-1])])

out = []
for task in json.loads(sys.stdin.read()):
    basis = Rational() if task["kind"] == "rational" else Polynomial()
    env = FlexibleStageEnv(reference=reference_of_length(task["N"]), basis=basis, noise_std=1e-8)
    learner = IVFeedforward.for_env(env)
    obs, _ = env.reset(seed=0)
    obs, reward, _, _, info = env.step(learner.act(obs))
    learner.observe(obs, reward, True, False, info)
    obs, reward, _, _, info = env.step(learner.act(obs))
    times, cpu, theta, estimate = [], [], None, None
    for _ in range(task["repeats"]):
        fresh = copy.deepcopy(learner)
        start, start_cpu = time.perf_counter(), time.process_time()
        fresh.observe(obs, reward, True, False, info)
        cpu.append(time.process_time() - start_cpu)
        times.append(time.perf_counter() - start)
        theta = fresh.theta
        estimate = fresh.last_update.get("estimate", np.full(theta.size, np.nan))
    # the resolution of "the same theta": the update with every sample of e moved by one ulp
    up = np.random.default_rng(1).random(obs["e"].size) < 0.5
    nudged = dict(obs, e=np.where(up, np.nextafter(obs["e"], np.inf), np.nextafter(obs["e"], -np.inf)))
    fresh = copy.deepcopy(learner)
    fresh.observe(nudged, reward, True, False, info)
    nudged_estimate = fresh.last_update.get("estimate", np.full(theta.size, np.nan))
    out.append({**task, "seconds": float(np.median(times)), "cpu_seconds": float(np.median(cpu)),
                "theta": list(map(float, theta)), "estimate": list(map(float, estimate)),
                "ulp_estimate": list(map(float, nudged_estimate))})
print(json.dumps(out))
'''


def run_tree(tree: Path, tasks: list[dict]) -> list[dict]:
    """The tasks timed in a fresh process that imports the project from ``tree``.

    The process runs ``WORKER`` with ``PYTHONPATH=tree`` and BLAS on one thread.

    Parameters
    ----------
    tree : pathlib.Path
        Root of a project tree (the folder holding ``learners`` and ``ratff_gym``).
    tasks : list of dict
        Each with ``kind`` ("rational" or "polynomial"), ``N`` (trial length, samples) and ``repeats``
        (updates timed).

    Returns
    -------
    list of dict
        Per task, the task's keys with ``seconds`` (median wall time of one update, s), ``cpu_seconds``
        (median process CPU time of one update, s) and ``theta`` (the updated parameters, list of float).

    Raises
    ------
    RuntimeError
        If the worker process fails (the end of its stderr is in the message).
    """
    env = dict(os.environ, PYTHONPATH=str(tree), OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1",
               MKL_NUM_THREADS="1")
    done = subprocess.run([sys.executable, "-c", WORKER], input=json.dumps(tasks), capture_output=True,
                          text=True, env=env, cwd=tempfile.gettempdir(), check=False)
    if done.returncode != 0:
        raise RuntimeError(f"IV update worker failed for {tree}:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def _relative_difference(a: np.ndarray, b: np.ndarray) -> float:
    """Largest |a - b| / |b| over the entries (NaN when either side has no such figure)."""
    return float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-300)))


def measure(sizes=(10_000, 100_000), kinds=("rational",), reference: Path | None = None, rounds: int = 3,
            repeats: int = 3) -> list[dict]:
    """One row per (kind, N): seconds per update here and in ``reference`` (medians over ``rounds``
    alternating fresh processes), their ratio and the largest relative difference of theta.

    Parameters
    ----------
    sizes : sequence of int
        Trial lengths N (samples).
    kinds : sequence of str
        "rational" and/or "polynomial" (the env's default bases).
    reference : pathlib.Path or None
        A tree of another version of the project, or None (this tree only).
    rounds : int
        Alternating fresh processes per tree.
    repeats : int
        Updates timed per process (their median is the process's figure).

    Returns
    -------
    list of dict
        With ``kind``, ``N``, ``ours_s`` (s), ``reference_s`` (s), ``speedup`` (reference_s / ours_s), the
        same in process CPU time (``ours_cpu_s``, ``reference_cpu_s``, ``cpu_speedup``) and
        ``theta_rel_diff`` (the applied theta) and ``estimate_rel_diff`` (Procedure 2's theta before the
        step check, ``record["estimate"]``: the check may refuse the step, and the applied theta is then
        the trial's own); the reference's figures NaN without a reference. ``ulp_rel_diff``: how far this
        tree's estimate moves when every sample of the measured error is moved by one ulp (random signs),
        the resolution of "the same theta" (the IV iteration's fixed point is determined by its
        rounding to about 1e-6: only the same arithmetic gives the same theta to 1e-10).
    """
    tasks = [{"kind": k, "N": int(n), "repeats": int(repeats)} for k in kinds for n in sizes]
    trees = {"ours": HERE} | ({"reference": Path(reference)} if reference else {})
    seconds: dict[tuple[str, str, int], list[float]] = {}
    cpu: dict[tuple[str, str, int], list[float]] = {}
    thetas: dict[tuple[str, str, int], np.ndarray] = {}
    estimates: dict[tuple[str, str, int], np.ndarray] = {}
    nudged: dict[tuple[str, str, int], np.ndarray] = {}
    for _ in range(rounds):
        for side, tree in trees.items():
            for res in run_tree(tree, tasks):
                key = (side, res["kind"], res["N"])
                seconds.setdefault(key, []).append(res["seconds"])
                cpu.setdefault(key, []).append(res.get("cpu_seconds", np.nan))
                thetas[key] = np.asarray(res["theta"])
                estimates[key] = np.asarray(res.get("estimate", np.full(len(res["theta"]), np.nan)))
                nudged[key] = np.asarray(res.get("ulp_estimate", np.full(len(res["theta"]), np.nan)))
    rows = []
    for t in tasks:
        ours = float(np.median(seconds["ours", t["kind"], t["N"]]))
        ours_cpu = float(np.median(cpu["ours", t["kind"], t["N"]]))
        row = {"kind": t["kind"], "N": t["N"], "ours_s": ours, "reference_s": np.nan, "speedup": np.nan,
               "ours_cpu_s": ours_cpu, "reference_cpu_s": np.nan, "cpu_speedup": np.nan, "theta_rel_diff": np.nan,
               "estimate_rel_diff": np.nan,
               "ulp_rel_diff": _relative_difference(nudged["ours", t["kind"], t["N"]],
                                                    estimates["ours", t["kind"], t["N"]])}
        if reference:
            ref = float(np.median(seconds["reference", t["kind"], t["N"]]))
            ref_cpu = float(np.median(cpu["reference", t["kind"], t["N"]]))
            a, b = thetas["ours", t["kind"], t["N"]], thetas["reference", t["kind"], t["N"]]
            c, d = estimates["ours", t["kind"], t["N"]], estimates["reference", t["kind"], t["N"]]
            row.update(reference_s=ref, speedup=ref / ours, reference_cpu_s=ref_cpu, cpu_speedup=ref_cpu / ours_cpu,
                       theta_rel_diff=_relative_difference(a, b), estimate_rel_diff=_relative_difference(c, d))
        rows.append(row)
    return rows


def main(argv: list[str] | None = None) -> list[dict]:
    """Command line: time the update (see :func:`measure`), print a table of the rows and return them.

    Parameters
    ----------
    argv : list of str or None
        ``--reference``, ``--sizes``, ``--kinds``, ``--rounds``, ``--repeats``; None reads ``sys.argv[1:]``.

    Returns
    -------
    list of dict
        The rows of :func:`measure`.
    """
    p = argparse.ArgumentParser(description="Time one IV update here and in a reference tree.")
    p.add_argument("--reference", type=Path, default=None, help="tree of the version to compare with")
    p.add_argument("--sizes", type=int, nargs="+", default=[10_000, 100_000], help="trial lengths N")
    p.add_argument("--kinds", nargs="+", default=["rational"], choices=["rational", "polynomial"])
    p.add_argument("--rounds", type=int, default=3, help="alternating fresh processes per tree")
    p.add_argument("--repeats", type=int, default=3, help="updates timed per process")
    a = p.parse_args(argv)
    rows = measure(a.sizes, a.kinds, a.reference, a.rounds, a.repeats)
    print(f"{'kind':10s} {'N':>7s} {'ours (s)':>9s} {'ref (s)':>9s} {'speed-up':>8s} {'CPU ours':>9s} "
          f"{'CPU ref':>9s} {'CPU x':>6s} {'theta rel diff':>14s} {'estimate diff':>13s} {'1-ulp e diff':>12s}")
    for r in rows:
        print(f"{r['kind']:10s} {r['N']:7d} {r['ours_s']:9.4f} {r['reference_s']:9.4f} {r['speedup']:8.2f} "
              f"{r['ours_cpu_s']:9.4f} {r['reference_cpu_s']:9.4f} {r['cpu_speedup']:6.2f} "
              f"{r['theta_rel_diff']:14.2e} {r['estimate_rel_diff']:13.2e} {r['ulp_rel_diff']:12.2e}")
    return rows


if __name__ == "__main__":
    main()
