"""`ratff experiment head-to-head`: every learner on the default stage, over seeds, and on a task it never
saw: lifted ILC, polynomial/rational ILC, extended FIR, IV with and without ``optimal``, CMA-ES and the RL
baseline (a saved model given by ``RATFF_RL_MODEL`` or a short SAC training).

The grid (learner x seed) runs through ``experiments.sweep`` (joblib; ``--backend ray`` for a cluster),
each finished cell appended atomically, so ``--resume`` continues an interrupted sweep.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import learners
import ratff_gym
from ratff_gym import ENV_ID
from ratff_gym.conditions import BASES, NOISE_STD

from .compare import converged_at, oracles, unseen_task, unseen_trial
from .lineup import deterministic_lineup
from .output import format_table, out_dir, save_figure, write_csv
from .sweep import run_sweep


def _black_box(env, seed: int):
    from learners.blackbox import BlackBoxAgent

    return BlackBoxAgent.for_env(env, seed=seed)


def _rl_agent(env, seed: int, quick: bool, folder: Path):
    """A saved model (RATFF_RL_MODEL) or a short SAC training in the sweep's folder."""
    from learners import rl, rl_train

    path = os.environ.get("RATFF_RL_MODEL")
    if not path:
        run_dir = folder / f"sac_seed{seed}"
        model_file = run_dir / "model.zip"
        if not model_file.exists():
            args = rl_train.default_args(algo="sac", trials=300 if quick else 3000, seed=seed, out=str(run_dir),
                                         resume=True)
            if rl_train.run(args) != 0:
                raise RuntimeError(f"SAC training in {run_dir} failed")
        path = str(model_file)
    return rl.RLAgent.load(path, env)


def cell(c: dict) -> dict:
    """Run one learner with one seed; returns its summary row and its cost curve.

    Parameters
    ----------
    c : dict
        The sweep cell: ``learner`` (a lineup name, ``"CMA-ES"`` or ``"SAC"``), ``basis`` (a key of
        ``ratff_gym.conditions.BASES``, else the free signal), ``seed``, ``trials``, ``quick`` and ``folder``
        (where SAC trains).

    Returns
    -------
    dict
        The row: final cost (m^2; best so far for CMA-ES and SAC), trial of convergence, normalised cost on
        the unseen task, mean update time (ms), wall time per trial (ms) and the best-so-far cost curve (m^2).
    """
    basis = BASES[c["basis"]]() if c["basis"] in BASES else ratff_gym.FreeSignal()
    env = gym.make(ENV_ID, basis=basis, noise_std=NOISE_STD)
    if c["learner"] == "CMA-ES":
        agent = _black_box(env, c["seed"])
    elif c["learner"] == "SAC":
        agent = _rl_agent(env, c["seed"], c["quick"], Path(c["folder"]))
    else:
        spec = next(s for s in deterministic_lineup() if s.name == c["learner"])
        agent = spec.make(env)
    start = time.perf_counter()
    recs = learners.run(env, agent, c["trials"], seed=c["seed"])
    wall = time.perf_counter() - start
    info = unseen_trial(env, agent, unseen_task())
    costs = np.array([r["cost"] for r in recs])
    best_so_far = np.minimum.accumulate(costs)
    return {"learner": c["learner"], "basis": c["basis"], "seed": c["seed"], "trials": c["trials"],
            "final_cost": float(best_so_far[-1] if c["learner"] in ("CMA-ES", "SAC") else costs[-1]),
            "converged_at": converged_at(best_so_far[1:]) + 1, "unseen_normalized_cost": info["normalized_cost"],
            "update_ms": 1e3 * float(np.mean([r["update_s"] for r in recs])),
            "wall_per_trial_ms": 1e3 * wall / c["trials"],
            "curve": best_so_far.tolist()}


def main(out: str = "results/head-to-head", quick: bool = False, resume: bool = False, backend: str = "loky",
         jobs: int = 2, progress: bool = True) -> str:
    """Run the grid (learner x seed) through the sweep; write summary.csv and head_to_head.png.

    Parameters
    ----------
    out : str
        Output folder (the cells go to its ``cells`` subfolder).
    quick : bool
        One seed and fewer CMA-ES and SAC trials (100 and 50 instead of 1000 and 200).
    resume : bool
        Continue an interrupted sweep in ``out``.
    backend : str
        Sweep backend (see ``experiments.sweep``).
    jobs : int
        Cells run at once.
    progress : bool
        Show a progress bar.

    Returns
    -------
    str
        The printed table: per learner the medians over seeds of convergence, final cost (m^2), final over
        the oracle of its basis, normalised cost on the unseen task and update time (ms).
    """
    folder = out_dir(out)
    seeds = [0] if quick else [0, 1, 2]
    specs = [(s.name, s.kind, 10) for s in deterministic_lineup()]
    specs += [("CMA-ES", "rational", 100 if quick else 1000), ("SAC", "rational", 50 if quick else 200)]
    cells = [{"key": f"{name}-{seed}", "learner": name, "basis": kind, "seed": seed, "trials": trials,
              "quick": quick, "folder": str(folder)} for name, kind, trials in specs for seed in seeds]
    rows = run_sweep(cells, cell, folder / "cells", resume, backend, jobs, progress)
    best = oracles(NOISE_STD)
    summary = []
    for name, kind, _ in specs:
        sel = [r for r in rows if r["learner"] == name]
        if not sel:
            continue
        oracle_cost = best.get(kind, np.nan)
        summary.append({
            "learner": name, "seeds": len(sel), "trials": sel[0]["trials"],
            "converged_at": float(np.median([r["converged_at"] for r in sel])),
            "final_cost": float(np.median([r["final_cost"] for r in sel])),
            "final_over_oracle": float(np.median([r["final_cost"] for r in sel]) / oracle_cost),
            "unseen_normalized_cost": float(np.median([r["unseen_normalized_cost"] for r in sel])),
            "update_ms": float(np.median([r["update_ms"] for r in sel])),
        })
    write_csv(folder / "summary.csv", summary)
    _plot(rows, best, folder / "head_to_head.png")
    return format_table(summary, ["learner", "seeds", "trials", "converged_at", "final_cost", "final_over_oracle",
                                  "unseen_normalized_cost", "update_ms"])


def _plot(rows, best, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5))
    for name in dict.fromkeys(r["learner"] for r in rows):
        curves = [np.array(r["curve"]) for r in rows if r["learner"] == name]
        c = np.median(np.vstack(curves), axis=0)
        ax.loglog(np.arange(1, c.size + 1), c, label=name)
    for kind, cost in best.items():
        ax.axhline(cost, ls="--", lw=1, color="k" if kind == "rational" else "grey", label=f"oracle {kind}")
    ax.set_xlabel("trials used")
    ax.set_ylabel(r"best $\|e\|^2$ so far [m$^2$]")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(True, which="both", alpha=0.3)
    save_figure(fig, path)
    plt.close(fig)
