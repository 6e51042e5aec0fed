"""`ratff experiment noise`: Monte Carlo over measurement-noise levels and seeds.

For each basis, noise level and seed, IV (instruments of Blanken eq. 14) and plain least squares
(instruments = regressors) learn from the same trials on the default stage. Reported: the cost after the
first and second update relative to the oracle, the spread and bias of theta after the first update
(relative to the noise-free theta of the same method), and the noise floor ||S v||^2 for reference.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

import learners
from ratff_gym import ENV_ID, evaluation
from ratff_gym.conditions import BASES

from .output import format_table, out_dir, save_figure, write_csv
from .sweep import run_sweep


def cell(c: dict) -> dict:
    """One learner run: 3 trials (feedback only, after one update, after two).

    Parameters
    ----------
    c : dict
        The sweep cell: ``method`` (``"iv"`` or ``"ls"``), ``basis`` (a key of ``ratff_gym.conditions.BASES``),
        ``noise`` (measurement noise std, m) and ``seed``.

    Returns
    -------
    dict
        The cell's keys with the costs of trials 1 and 2 (m^2) and theta after the first update (a list).
    """
    env = gym.make(ENV_ID, basis=BASES[c["basis"]](), noise_std=c["noise"])
    agent = learners.IVFeedforward.for_env(env, method=c["method"])
    recs = learners.run(env, agent, 3, seed=c["seed"])
    return {"method": c["method"], "basis": c["basis"], "noise": c["noise"], "seed": c["seed"],
            "cost1": recs[1]["cost"], "cost2": recs[2]["cost"], "theta1": recs[1]["theta"].tolist()}


def noise_floor(noise: float, seeds: int = 20) -> float:
    """Mean ||S v||^2 (m^2) of white measurement noise of this std on the default task
    (``ratff_gym.evaluation.noise_floor``).

    Parameters
    ----------
    noise : float
        Standard deviation of the noise (m).
    seeds : int
        Noise realisations averaged.

    Returns
    -------
    float
        The noise floor (m^2).
    """
    return evaluation.noise_floor(gym.make(ENV_ID), noise, draws=seeds)


def main(out: str = "results/noise", quick: bool = False, resume: bool = False, backend: str = "loky",
         jobs: int = 2, progress: bool = True) -> str:
    """Run the Monte Carlo sweep; write summary.csv and noise.png.

    Parameters
    ----------
    out : str
        Output folder (the cells go to its ``cells`` subfolder).
    quick : bool
        Noise levels 1e-8 and 1e-7 m with 5 seeds (full: 1e-9, 1e-8 and 1e-7 m with 20 seeds).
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
        The printed table per basis, method and noise level (costs relative to the oracle, bias and spread
        of theta).
    """
    folder = out_dir(out)
    levels = [1e-8, 1e-7] if quick else [1e-9, 1e-8, 1e-7]
    seeds = range(5 if quick else 20)
    cells = [{"key": f"{m}-{b}-{n:g}-{s}", "method": m, "basis": b, "noise": n, "seed": s}
             for b in BASES for m in ("iv", "ls") for n in [0.0, *levels] for s in (seeds if n else [0])]
    rows = run_sweep(cells, cell, folder / "cells", resume, backend, jobs, progress)
    oracle = {}
    for b, cls in BASES.items():
        env = gym.make(ENV_ID, basis=cls())
        env.reset(seed=0)
        oracle[b] = learners.oracle(env)[1]
    summary = []
    for b in BASES:
        for m in ("iv", "ls"):
            ref = next(r for r in rows if r["basis"] == b and r["method"] == m and r["noise"] == 0.0)
            theta0 = np.array(ref["theta1"])
            for n in levels:
                sel = [r for r in rows if r["basis"] == b and r["method"] == m and r["noise"] == n]
                th = np.array([r["theta1"] for r in sel])
                mean, sd = th.mean(axis=0), th.std(axis=0, ddof=1)
                z = np.abs(mean - theta0) / (sd / np.sqrt(len(sel)))
                summary.append({
                    "basis": b, "method": m, "noise": n, "seeds": len(sel),
                    "cost1_over_oracle": float(np.mean([r["cost1"] for r in sel]) / oracle[b]),
                    "cost2_over_oracle": float(np.mean([r["cost2"] for r in sel]) / oracle[b]),
                    "max_bias_in_stderr": float(np.max(z)),
                    "mass_bias_rel": float((mean[1] - theta0[1]) / theta0[1]),
                    "mass_spread_rel": float(sd[1] / abs(theta0[1])),
                    "floor_over_oracle": noise_floor(n) / oracle[b],
                })
    write_csv(folder / "summary.csv", summary)
    _plot(summary, folder / "noise.png")
    return format_table(summary, ["basis", "method", "noise", "seeds", "cost1_over_oracle", "cost2_over_oracle",
                                  "max_bias_in_stderr", "mass_bias_rel", "mass_spread_rel", "floor_over_oracle"])


def _plot(summary: list[dict], path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for b, ls in (("polynomial", "-"), ("rational", "--")):
        for m, color in (("iv", "C0"), ("ls", "C3")):
            sel = [s for s in summary if s["basis"] == b and s["method"] == m]
            n = [s["noise"] for s in sel]
            axes[0].loglog(n, [s["cost2_over_oracle"] for s in sel], ls, color=color, marker="o",
                           label=f"{m.upper()} {b}")
            axes[1].semilogx(n, [s["max_bias_in_stderr"] for s in sel], ls, color=color, marker="o",
                             label=f"{m.upper()} {b}")
        sel = [s for s in summary if s["basis"] == b and s["method"] == "iv"]
        axes[0].loglog([s["noise"] for s in sel], [1 + s["floor_over_oracle"] for s in sel], ls, color="k",
                       lw=1, label=f"1 + noise floor / oracle ({b})")
    axes[0].set_xlabel("noise std [m]")
    axes[0].set_ylabel("cost after 2 updates / oracle")
    axes[1].axhline(2, color="k", lw=1, ls=":")
    axes[1].set_xlabel("noise std [m]")
    axes[1].set_ylabel("largest |bias| of theta [standard errors]")
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    save_figure(fig, path)
    plt.close(fig)
