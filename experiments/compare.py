"""`ratff compare`: every deterministic learner on the default stage, trial by trial, then on a task it
never saw; a table, a CSV per learner and a figure."""

from __future__ import annotations

import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import learners
import ratff_gym
from ratff_gym import ENV_ID
from ratff_gym.conditions import BASES, NOISE_STD
from ratff_gym.tasks import TASKS

from .lineup import LearnerSpec, deterministic_lineup
from .output import format_table, out_dir, save_figure, write_csv


def converged_at(costs: np.ndarray, tol: float = 0.1) -> int:
    """First trial whose cost is within ``tol`` of the best cost of the run.

    Parameters
    ----------
    costs : numpy.ndarray
        Cost per trial (m^2).
    tol : float
        Relative tolerance: within (1 + tol) times the best.

    Returns
    -------
    int
        The index of that trial in ``costs``.
    """
    best = float(np.min(costs))
    return int(np.flatnonzero(costs <= (1 + tol) * best)[0])


def oracles(noise_std: float) -> dict[str, float]:
    """The best cost of each basis on the default task (noise-free, true plant: ``learners.oracle``).

    Parameters
    ----------
    noise_std : float
        Measurement noise of the envs (m); the oracle itself is noise-free.

    Returns
    -------
    dict
        Basis name (``conditions.BASES``) -> oracle cost (m^2).
    """
    out = {}
    for kind, basis in BASES.items():
        env = gym.make(ENV_ID, basis=basis(), noise_std=noise_std)
        env.reset(seed=0)
        out[kind] = learners.oracle(env)[1]
    return out


def unseen_task() -> np.ndarray:
    """The reference no learner trains on: the second move of the wafer stage's pair (m)."""
    return TASKS["wafer"].pair(ratff_gym.plants.WAFER_TS)[1]


def unseen_trial(env, agent, unseen: np.ndarray) -> dict:
    """One trial of the learner's current theta, unchanged, on a reference it never trained on.

    Parameters
    ----------
    env : gymnasium.Env
        The env the learner ran on (its generator continues).
    agent : learners.Learner
        The learner; asked for theta with the unseen task's reset observation (it does not learn from it).
    unseen : numpy.ndarray
        The reference (m), of the env's trial length.

    Returns
    -------
    dict
        The trial's info (``cost`` in m^2, ``normalized_cost``, ...).
    """
    env.reset(options={"reference": unseen})
    zeros = np.zeros_like(unseen)
    return env.step(agent.act({"r": unseen, "e": zeros, "y": zeros.copy()}))[4]


def run_one(spec: LearnerSpec, trials: int, seed: int, noise_std: float, unseen: np.ndarray,
            progress: bool = False) -> tuple[list[dict], dict]:
    """Run one learner: its per-trial records and a summary including the unseen-task cost.

    Parameters
    ----------
    spec : LearnerSpec
        The learner, its basis and the oracle it is compared with.
    trials : int
        Trials to run.
    seed : int
        Seed of the noise.
    noise_std : float
        Measurement noise (m).
    unseen : numpy.ndarray
        The reference (m) of the unseen-task trial after the run.
    progress : bool
        Show a progress bar.

    Returns
    -------
    (list of dict, dict)
        The records of ``learners.run`` and the summary row.
    """
    env = gym.make(ENV_ID, basis=spec.basis(), noise_std=noise_std)
    agent = spec.make(env)
    start = time.perf_counter()
    records = learners.run(env, agent, trials, seed=seed, progress=progress)
    wall = time.perf_counter() - start
    info = unseen_trial(env, agent, unseen)
    costs = np.array([r["cost"] for r in records])
    summary = {
        "learner": spec.name, "kind": spec.kind,
        "cost_trial1": costs[1] if trials > 1 else np.nan,
        "final_cost": costs[-1], "best_cost": costs.min(),
        "converged_at": converged_at(costs[1:]) + 1 if trials > 1 else 0,
        "unseen_normalized_cost": info["normalized_cost"],
        "update_ms": 1e3 * float(np.mean([r["update_s"] for r in records])),
        "wall_s": wall,
    }
    return records, summary


def run_compare(out: str | Path = "results/compare", trials: int = 10, seed: int = 0, noise_std: float = NOISE_STD,
                progress: bool = True) -> list[dict]:
    """The head-to-head of the deterministic learners on the default stage.

    Parameters
    ----------
    out : str or pathlib.Path
        Output folder: ``summary.csv``, ``oracle.csv``, one ``trials_<learner>.csv`` each, ``compare.png``.
    trials : int
        Trials per learner.
    seed : int
        Seed of the noise.
    noise_std : float
        Measurement noise (m).
    progress : bool
        Show a progress bar over the learners.

    Returns
    -------
    list of dict
        One summary row per learner.
    """
    folder = out_dir(out)
    unseen = unseen_task()
    best = oracles(noise_std)
    specs = deterministic_lineup()
    rows, curves = [], {}
    iterator = specs
    if progress:
        from tqdm.auto import tqdm

        iterator = tqdm(specs, desc="learners")
    for spec in iterator:
        records, summary = run_one(spec, trials, seed, noise_std, unseen)
        oracle_cost = best.get(spec.kind, np.nan)
        summary["final_over_oracle"] = summary["final_cost"] / oracle_cost
        rows.append(summary)
        curves[spec.name] = np.array([r["cost"] for r in records])
        write_csv(folder / f"trials_{spec.name.replace(' ', '_')}.csv", records)
    write_csv(folder / "summary.csv", rows)
    write_csv(folder / "oracle.csv", [{"basis": k, "cost": v} for k, v in best.items()])
    _plot(curves, best, folder / "compare.png")
    return rows


def _plot(curves: dict[str, np.ndarray], best: dict[str, float], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5))
    for name, c in curves.items():
        ax.semilogy(np.arange(c.size), c, marker="o", ms=3, label=name)
    for kind, cost in best.items():
        ax.axhline(cost, ls="--", lw=1, color="k" if kind == "rational" else "grey", label=f"oracle {kind}")
    ax.set_xlabel("trial")
    ax.set_ylabel(r"$\|e\|^2$ [m$^2$]")
    ax.set_title("Learners on the default wafer stage (noise 1e-8 m)")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(True, which="both", alpha=0.3)
    save_figure(fig, path)
    plt.close(fig)


COLUMNS = ["learner", "cost_trial1", "final_cost", "final_over_oracle", "converged_at", "unseen_normalized_cost",
           "update_ms"]


def summary_table(rows: list[dict]) -> str:
    """The printed table.

    Parameters
    ----------
    rows : list of dict
        One row per learner, as :func:`run_compare` returns them (costs in m^2).

    Returns
    -------
    str
        The table of ``COLUMNS``, formatted.
    """
    return format_table(rows, COLUMNS, {"cost_trial1": ".3g", "final_cost": ".3g", "final_over_oracle": ".3g",
                                        "unseen_normalized_cost": ".2e", "update_ms": ".0f"})
