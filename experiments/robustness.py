"""`ratff experiment robustness`: every deterministic learner on stages of the random family.

For M random stages (``ratff_gym.plants.random_stage``) x seeds x relative noise levels, every
deterministic learner runs ``TRIALS`` trials on the stage's default task: IV and IV-optimal (polynomial
and rational, data only), BasisILC polynomial and rational and ExtendedFIR (given a model of the stage
whose mass, stiffness and damping are each off by 10 %, with a sign drawn per cell), and LiftedILC
(same model). Noise levels are relative, so they mean the same on every plant: the noise floor
N sigma^2 is the given fraction (0, 1e-12, 1e-10, 1e-8) of the stage's feedback-only cost.

Every cost is that of the applied theta evaluated without noise on the same stage (the measured cost
carries the noise floor), divided by the oracle of the learner's basis (``learners.oracle``; lifted
ILC is reported against feedback-only). One sweep cell is one (stage, noise, seed): all learners share
its oracles. Per learner the summary gives the share of runs within 1.1x and 2x of the oracle by trial
5 (10 for the model-based learners), median and worst final/oracle, trials to 2x, the share whose cost
rises more than 1.2x between consecutive trials after trial 1, the share ever worse than feedback-only
after trial 1, and exceptions. ``docs/robustness.md`` holds the table of the last full run.

``python3 -m experiments.robustness --model-based`` (:func:`model_based_main`) runs only the model-based
learners (BasisILC polynomial and rational, extended FIR, lifted ILC), at several model-error sizes (0:
the exact model, 2 %, 10 %; the signs drawn per cell as for the full sweep), for 11 trials, and holds
them to the targets of issue 15 (:func:`target`): per learner and size the share meeting its target,
median and worst trial-10 cost over the oracle, rises, crossings of feedback-only, exceptions and wall
time, and per miss its cause (:func:`miss_cause`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import traceback
from collections.abc import Sequence
from pathlib import Path

import gymnasium as gym
import numpy as np

import learners
import ratff_gym
from ratff_gym import ENV_ID, plants
from ratff_gym.conditions import BASES as COMPARED_BASES
from ratff_gym.conditions import MODEL_ERROR_10_PERCENT
from ratff_gym.files import atomic_write_text

from .output import format_table, out_dir, save_figure, write_csv
from .sweep import run_sweep

#: Relative noise floors N sigma^2 / feedback-only cost.
NOISE_LEVELS = (0.0, 1e-12, 1e-10, 1e-8)
TRIALS = 10
#: Trial by which the data-driven learners are judged (the model-based ones at the last trial).
JUDGE_TRIAL = 5
#: Relative size of each model error: that of ``MODEL_ERROR_10_PERCENT`` (rounded, as 1.1 - 1 is not
#: exactly 0.1 in floating point); the signs are drawn per cell.
MODEL_ERROR = round(abs(MODEL_ERROR_10_PERCENT["mass"] - 1.0), 12)
#: The bases of the comparisons and the free signal of lifted ILC, by name.
BASES = {**COMPARED_BASES, "lifted": ratff_gym.FreeSignal}
LEARNERS = {  # name: (basis kind, model-based, factory(env, model))
    "IV polynomial": ("polynomial", False, lambda env, m: learners.IVFeedforward.for_env(env)),
    "IV rational": ("rational", False, lambda env, m: learners.IVFeedforward.for_env(env)),
    "IV-optimal polynomial": ("polynomial", False, lambda env, m: learners.IVFeedforward.for_env(env, optimal=True)),
    "IV-optimal rational": ("rational", False, lambda env, m: learners.IVFeedforward.for_env(env, optimal=True)),
    "ILC polynomial": ("polynomial", True, lambda env, m: learners.BasisILC.for_env(env, model=m)),
    "ILC rational": ("rational", True, lambda env, m: learners.BasisILC.for_env(env, model=m)),
    "extended FIR": ("rational", True, lambda env, m: learners.ExtendedFIR.for_env(env, model=m)),
    "lifted ILC": ("lifted", True, lambda env, m: learners.LiftedILC.for_env(env, model=m)),
}


def _check_size(size: float) -> float:
    if isinstance(size, bool) or not isinstance(size, (int, float, np.floating, np.integer)) \
            or not (np.isfinite(size) and 0 <= size < 1):
        raise ValueError(f"size must be a relative model error in [0, 1), got {size!r}: use e.g. size=0.1 for 10 %")
    return float(size)


def model_error(stage_seed: int, seed: int, size: float = MODEL_ERROR) -> dict[str, float]:
    """Mass, stiffness and damping factors of the model (each 1 +- size, signs drawn).

    The signs depend only on ``stage_seed`` and ``seed``, so models of one cell with different sizes
    err in the same directions.

    Parameters
    ----------
    stage_seed : int
        Seed of the random stage.
    seed : int
        Seed of the run; with ``stage_seed`` it draws the signs.
    size : float
        Relative size of each error, in [0, 1) (0.1 is 10 %; 0 gives the exact model).

    Returns
    -------
    dict
        ``mass``, ``stiffness`` and ``damping`` -> factor on the true value (1 + size or 1 - size).
    """
    size = _check_size(size)
    rng = np.random.default_rng([stage_seed, seed, 0x30DE1])
    signs = rng.choice([-1.0, 1.0], size=3)
    return dict(zip(("mass", "stiffness", "damping"), 1.0 + size * signs, strict=True))


def stage_model(stage_seed: int, seed: int, size: float = MODEL_ERROR):
    """The model a model-based learner gets of random stage ``stage_seed``: its modal form with mass,
    stiffness and damping off by :func:`model_error` (python-control system).

    Parameters
    ----------
    stage_seed : int
        Seed of the random stage.
    seed : int
        Seed of the run (draws the signs of the errors).
    size : float
        Relative size of each error (0 gives the stage's own modal form, the exact model).

    Returns
    -------
    control.StateSpace or control.TransferFunction
        The wrong model of the plant.
    """
    return plants.random_stage(stage_seed).modal.perturbed(**model_error(stage_seed, seed, size)).plant()


def noise_std(env, relative: float) -> float:
    """sigma (m) with N sigma^2 = relative * feedback-only cost of the env's default task.

    Parameters
    ----------
    env : gymnasium.Env
        The (reset) env whose feedback-only cost (m^2) and trial length N set the scale.
    relative : float
        The noise floor N sigma^2 as a fraction of the feedback-only cost.

    Returns
    -------
    float
        The measurement noise std sigma (m).
    """
    u = env.unwrapped
    return float(np.sqrt(relative * u.feedback_cost / u.N))


def _envs(stage_seed: int, kind: str, relative: float):
    """(noise-free env, noisy env) of one stage with the basis of ``kind``."""
    clean = gym.make(ENV_ID, stage="random", plant_seed=stage_seed, basis=BASES[kind]()).unwrapped
    clean.reset(seed=0)
    env = gym.make(ENV_ID, stage="random", plant_seed=stage_seed, basis=BASES[kind](),
                   noise_std=noise_std(clean, relative))
    return clean, env


def stage_oracle(stage_seed: int, kind: str, cache: str | None = None) -> float:
    """The oracle cost of the basis ``kind`` on the stage's default task (nan for lifted).

    Parameters
    ----------
    stage_seed : int
        Seed of the random stage.
    kind : str
        A key of ``BASES``.
    cache : str, optional
        A folder of oracle costs (one ``KIND-SEED.json`` each) computed earlier by this function with the
        same code: read from there if present, else computed and written there. The rational oracle
        takes most of a model-based cell's time, and sweeps of other learners or model errors on the
        same stages share it.

    Returns
    -------
    float
        The oracle cost (m^2), nan for ``"lifted"``.
    """
    if kind == "lifted":
        return np.nan
    path = None if cache is None else Path(cache) / f"{kind}-{int(stage_seed)}.json"
    if path is not None and path.exists():
        stored = json.loads(path.read_text())
        if stored.get("stage") == int(stage_seed) and stored.get("kind") == kind:
            return float(stored["oracle"])
    value = float(learners.oracle(_envs(stage_seed, kind, 0.0)[0])[1])
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(path, json.dumps({"stage": int(stage_seed), "kind": kind, "oracle": value}))
    return value


def run_learner(name: str, stage_seed: int, relative: float, seed: int, trials: int = TRIALS,
                oracle: float | None = None, model_error_size: float = MODEL_ERROR) -> dict:
    """One learner on one stage: noise-free costs of its applied thetas, and its oracle.

    Parameters
    ----------
    name : str
        A key of ``LEARNERS``.
    stage_seed : int
        Seed of the random stage.
    relative : float
        Relative noise floor (see :func:`noise_std`).
    seed : int
        Seed of the run and of the model error's signs.
    trials : int
        Trials of the model-based learners; the data-driven ones run at most ``JUDGE_TRIAL + 1``.
    oracle : float, optional
        The oracle cost (m^2) of the learner's basis, if known (else computed).
    model_error_size : float
        Relative size of the model's errors (:func:`model_error`; 0: the exact model).

    Returns
    -------
    dict
        ``costs`` (noise-free, m^2, per trial), ``oracle`` (m^2), ``feedback_cost`` (m^2), ``steps``,
        ``measured`` (measured costs with the noise floor, m^2), ``N`` (samples), ``n_params`` and
        ``seconds`` (wall time of the run, s).
    """
    start = time.perf_counter()
    kind, model_based, factory = LEARNERS[name]
    clean, env = _envs(stage_seed, kind, relative)
    model = stage_model(stage_seed, seed, model_error_size)
    agent = factory(env, model)
    records = learners.run(env, agent, trials if model_based else min(trials, JUDGE_TRIAL + 1), seed=seed)
    costs = [float(clean.step(rec["theta"])[4]["cost"]) for rec in records]  # noise-free, applied theta
    return {"costs": costs, "oracle": stage_oracle(stage_seed, kind) if oracle is None else oracle,
            "feedback_cost": clean.feedback_cost, "steps": [rec.get("step", np.nan) for rec in records],
            "measured": [float(rec["cost"]) for rec in records],  # with the noise floor
            "N": int(clean.N), "n_params": int(clean.basis.n_params), "seconds": time.perf_counter() - start}


def cell(c: dict) -> dict:
    """Every learner on one stage at every noise level of the cell (the oracles are shared); an
    exception is recorded, never raised.

    Parameters
    ----------
    c : dict
        A cell of :func:`cells_for`: ``stage``, ``seed``, ``noise`` (relative levels), ``learners``, ``trials``
        and optionally ``model_errors`` (relative sizes; default ``[MODEL_ERROR]``) and ``oracle_cache``
        (a folder, see :func:`stage_oracle`). The data-driven
        learners need no model and run at the first size only.

    Returns
    -------
    dict
        ``stage``, ``seed``, ``info`` (the stage's description) and ``runs`` (per noise level and model
        error the learners' results of :func:`run_learner`, or their exceptions; lifted ILC's carry the
        rational oracle as ``rational_oracle`` when it was computed); ``error`` instead when the stage is
        refused.
    """
    out = {"stage": c["stage"], "seed": c["seed"], "runs": []}
    sizes = c.get("model_errors", [MODEL_ERROR])
    try:
        out["info"] = dict(plants.random_stage(c["stage"]).describe())
        kinds = {LEARNERS[n][0] for n in c["learners"]} | ({"rational"} if c.get("rational_oracle") else set())
        oracles = {kind: stage_oracle(c["stage"], kind, c.get("oracle_cache")) for kind in kinds}
    except Exception as exc:  # noqa: BLE001 (e.g. close_loop refusing the loop: counted, not hidden)
        out["error"] = f"{type(exc).__name__}: {exc}"
        return out
    for noise in c["noise"]:
        for i, size in enumerate(sizes):
            learners_out = {}
            for name in c["learners"]:
                if i > 0 and not LEARNERS[name][1]:
                    continue
                try:
                    learners_out[name] = run_learner(name, c["stage"], noise, c["seed"], c["trials"],
                                                     oracles[LEARNERS[name][0]], size)
                    if LEARNERS[name][0] == "lifted" and "rational" in oracles:
                        learners_out[name]["rational_oracle"] = oracles["rational"]
                except Exception as exc:  # noqa: BLE001 (the sweep counts every exception)
                    learners_out[name] = {"exception": f"{type(exc).__name__}: {exc}",
                                          "where": traceback.format_exc(limit=3)[-600:]}
            out["runs"].append({"noise": noise, "model_error": float(size), "learners": learners_out})
    return out


def flatten(rows: list[dict]) -> list[dict]:
    """One entry per (stage, noise, seed) with its learners, from the sweep's rows.

    Parameters
    ----------
    rows : list of dict
        Rows of :func:`cell`.

    Returns
    -------
    list of dict
        ``stage``, ``seed``, ``info``, ``noise`` and ``learners`` per (stage, noise, seed); refused stages
        contribute none.
    """
    return [{"stage": r["stage"], "seed": r["seed"], "info": r.get("info"), **run}
            for r in rows for run in r.get("runs", [])]


def learner_metrics(run: dict, model_based: bool, judge: int = JUDGE_TRIAL) -> dict:
    """Ratios of one learner run (see the module doc).

    Parameters
    ----------
    run : dict
        A result of :func:`run_learner`.
    model_based : bool
        Judge at the last trial (model-based) or at ``judge``.
    judge : int
        Trial at which a data-driven learner is judged.

    Returns
    -------
    dict
        Cost over the oracle (lifted: over feedback-only) at the judged and final trial, trials to 2x (-1:
        never), the largest rise between consecutive trials after trial 1, whether a trial after trial 0
        was worse than feedback only, and the lowest ratio after trial 0.
    """
    costs = np.asarray(run["costs"])
    ref = run["oracle"] if np.isfinite(run["oracle"]) else run["feedback_cost"]
    ratio = costs / ref
    at = min(len(costs) - 1, (len(costs) - 1) if model_based else judge)
    later = ratio[1:]
    rises = ratio[2:] / np.maximum(ratio[1:-1], 1e-300)
    within2 = np.flatnonzero(ratio <= 2.0)
    return {"ratio_judged": float(ratio[at]), "ratio_final": float(ratio[-1]),
            "trials_to_2x": int(within2[0]) if within2.size else -1,
            "max_rise": float(np.max(rises)) if rises.size else 1.0,
            "worse_than_feedback": bool(np.any(costs[1:] > run["feedback_cost"] * (1 + 1e-9))),
            "beats_oracle_by": float(np.min(later)) if later.size else 1.0}


def estimation_bound(noise: float, run: dict, trials: int = JUDGE_TRIAL) -> float:
    """The least excess cost / oracle that any estimate of the basis' parameters from ``trials`` trials
    can expect at a relative noise floor ``noise`` (nan without N or a finite oracle).

    Near the optimum the cost is quadratic in theta and the measured error carries white noise of
    variance sigma^2 = noise * feedback_cost / N per sample; an unbiased estimate of n_params parameters
    from ``trials`` trials of N samples then raises the expected cost by at least n_params sigma^2 /
    trials (the excess of least squares with the true regressors, the best linear unbiased estimate).
    Where this exceeds 0.1 no learner can be expected within 1.1x of the oracle by that trial.

    Parameters
    ----------
    noise : float
        Relative noise floor N sigma^2 / feedback-only cost.
    run : dict
        A result of :func:`run_learner` (``N``, ``n_params``, ``oracle`` and ``feedback_cost`` in m^2).
    trials : int
        Trials the estimate may use.

    Returns
    -------
    float
        The bound n_params sigma^2 / (trials * oracle) (dimensionless), or nan.
    """
    if "N" not in run or not np.isfinite(run["oracle"]) or run["oracle"] <= 0:
        return np.nan
    sigma2 = noise * run["feedback_cost"] / run["N"]
    return float(run["n_params"] * sigma2 / (trials * run["oracle"]))


def summarise(rows: list[dict]) -> list[dict]:
    """One row per learner over every run of the sweep.

    Parameters
    ----------
    rows : list of dict
        Rows of :func:`flatten`.

    Returns
    -------
    list of dict
        Per learner the columns of ``COLUMNS`` (shares, medians and worst ratios, exceptions); learners
        without runs are left out.
    """
    summary = []
    for name, (kind, model_based, _) in LEARNERS.items():
        runs = [r["learners"][name] for r in rows if name in r.get("learners", {})]
        ok = [x for x in runs if "exception" not in x]
        m = [learner_metrics(x, model_based) for x in ok]
        bounds = np.array([estimation_bound(r["noise"], r["learners"][name]) for r in rows
                           if name in r.get("learners", {}) and "exception" not in r["learners"][name]])
        reachable = bounds <= 0.1  # 1.1x is within reach of an efficient estimate (nan: unknown)
        if not runs:
            continue
        judged = np.array([x["ratio_judged"] for x in m]) if m else np.array([np.nan])
        reach = [x["trials_to_2x"] for x in m if x["trials_to_2x"] >= 0]
        summary.append({
            "learner": name, "runs": len(runs), "vs": "feedback" if kind == "lifted" else "oracle",
            "judged_at": TRIALS - 1 if model_based else JUDGE_TRIAL,
            "within_1.1x": float(np.mean(judged <= 1.1)), "within_2x": float(np.mean(judged <= 2.0)),
            "median": float(np.median(judged)), "worst": float(np.max(judged)),
            "median_trials_to_2x": float(np.median(reach)) if reach else np.nan,
            "never_2x": sum(x["trials_to_2x"] < 0 for x in m),
            "rise_gt_1.2": float(np.mean([x["max_rise"] > 1.2 for x in m])) if m else np.nan,
            "worse_than_fb": float(np.mean([x["worse_than_feedback"] for x in m])) if m else np.nan,
            "min_vs_oracle": float(np.min([x["beats_oracle_by"] for x in m])) if m and kind != "lifted" else np.nan,
            "exceptions": len(runs) - len(ok),
            "reachable_1.1x": float(np.mean(reachable)) if m and not model_based and kind != "lifted" else np.nan,
            "within_1.1x_of_reachable": float(np.mean(judged[reachable] <= 1.1))
            if m and np.any(reachable) and not model_based else np.nan,
        })
    return summary


COLUMNS = ["learner", "runs", "vs", "judged_at", "within_1.1x", "within_2x", "median", "worst",
           "median_trials_to_2x", "never_2x", "rise_gt_1.2", "worse_than_fb", "min_vs_oracle", "exceptions",
           "reachable_1.1x", "within_1.1x_of_reachable"]
FORMATS = {"within_1.1x": ".3f", "within_2x": ".3f", "median": ".3g", "worst": ".3g", "rise_gt_1.2": ".3f",
           "worse_than_fb": ".3f", "min_vs_oracle": ".4f", "reachable_1.1x": ".3f", "within_1.1x_of_reachable": ".3f"}


def cells_for(stages, noise_levels=NOISE_LEVELS, seeds=(0,), names=tuple(LEARNERS), trials=TRIALS,
              model_errors: Sequence[float] | None = None) -> list[dict]:
    """Sweep cells: one per (stage, seed), each running ``names`` at every noise level (and model error).

    Parameters
    ----------
    stages : iterable of int
        Seeds of the random stages.
    noise_levels : sequence of float
        Relative noise floors (see :func:`noise_std`).
    seeds : sequence of int
        Seeds of the runs.
    names : sequence of str
        Keys of ``LEARNERS``.
    trials : int
        Trials per run of the model-based learners.
    model_errors : sequence of float, optional
        Relative sizes of the model errors (:func:`model_error`); None: ``MODEL_ERROR`` only. With lifted
        ILC among ``names`` and given sizes, the cells also compute the rational oracle (lifted ILC's target).

    Returns
    -------
    list of dict
        The cells, each with a unique ``key``.
    """
    extra = {}
    if model_errors is not None:
        extra = {"model_errors": [_check_size(e) for e in model_errors], "rational_oracle": "lifted ILC" in names}
    return [{"key": f"s{s}-r{k}", "stage": int(s), "noise": [float(n) for n in noise_levels], "seed": int(k),
             "learners": list(names), "trials": int(trials), **extra}
            for s in stages for k in seeds]


def main(out: str = "results/robustness", quick: bool = False, resume: bool = False, backend: str = "loky",
         jobs: int = 2, progress: bool = True, stages: int | None = None,
         names: tuple[str, ...] = tuple(LEARNERS), oracle_cache: str | None = None,
         noise_levels: Sequence[float] = NOISE_LEVELS) -> str:
    """Run the sweep (quick: 6 stages, full: 200; ``names``: the learners, keys of LEARNERS) and write
    summary.csv, worst.csv and robustness.png.

    Parameters
    ----------
    out : str
        Output folder (the cells go to its ``cells`` subfolder).
    quick : bool
        6 stages instead of 200.
    resume : bool
        Continue an interrupted sweep in ``out``.
    backend : str
        Sweep backend (see ``experiments.sweep``).
    jobs : int
        Cells run at once.
    progress : bool
        Show a progress bar.
    stages : int, optional
        Number of stages, overriding ``quick``.
    names : tuple of str
        The learners, keys of ``LEARNERS``.
    oracle_cache : str, optional
        A folder of oracle costs shared with earlier sweeps on the same stages and code (see
        :func:`stage_oracle`); None computes every oracle in its cell.
    noise_levels : sequence of float
        Relative noise floors (:func:`noise_std`; default: all of ``NOISE_LEVELS``).

    Returns
    -------
    str
        The printed summary table, with a note on the stages the env refused.

    Raises
    ------
    ValueError
        If a name is not a learner of the sweep.
    """
    unknown = [n for n in names if n not in LEARNERS]
    if unknown:
        raise ValueError(f"names must be learners of the sweep, got {unknown}; choose from {list(LEARNERS)}")
    folder = out_dir(out)
    n_stages = stages if stages is not None else (6 if quick else 200)
    cells = cells_for(range(n_stages), noise_levels, names=tuple(names))
    if oracle_cache is not None:
        for c in cells:
            c["oracle_cache"] = str(oracle_cache)
    rows = run_sweep(cells, cell, folder / "cells", resume, backend, jobs, progress)
    refused = [r for r in rows if "error" in r]
    rows = flatten(rows)
    summary = summarise(rows)
    write_csv(folder / "summary.csv", summary)
    _plot(rows, folder / "robustness.png")
    failures = worst_runs(rows)
    write_csv(folder / "worst.csv", failures)
    note = f"\n{len(refused)} of {len(cells)} stages refused by the env: {[r['error'][:80] for r in refused]}"
    return format_table(summary, COLUMNS, FORMATS) + (note if refused else "")


def worst_runs(rows: list[dict], limit: int = 40) -> list[dict]:
    """The runs furthest from their targets (for the closing note): stage, noise, learner, ratios.

    Parameters
    ----------
    rows : list of dict
        Rows of :func:`flatten`.
    limit : int
        Number of runs returned.

    Returns
    -------
    list of dict
        The worst runs first (exceptions first of all), with the stage's collocation, modes (Hz) and
        crossover (Hz).
    """
    out = []
    for r in rows:
        for name, run in r.get("learners", {}).items():
            model_based = LEARNERS[name][1]
            if "exception" in run:
                out.append({"learner": name, "stage": r["stage"], "noise": r["noise"], "seed": r["seed"],
                            "ratio_judged": np.inf, "exception": run["exception"][:200]})
                continue
            m = learner_metrics(run, model_based)
            out.append({"learner": name, "stage": r["stage"], "noise": r["noise"], "seed": r["seed"], **m,
                        "collocated": r["info"]["collocated"], "modes_hz": r["info"]["modes_hz"],
                        "crossover_hz": r["info"]["crossover_hz"]})
    out.sort(key=lambda x: -x["ratio_judged"] * (1 + (x.get("max_rise", 1) > 1.2)))  # a rise counts double
    return out[:limit]


def _plot(rows: list[dict], path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [n for n in LEARNERS if any(n in r.get("learners", {}) for r in rows)]
    data = []
    for n in names:
        runs = [r["learners"][n] for r in rows if n in r.get("learners", {}) and "exception" not in r["learners"][n]]
        data.append([max(learner_metrics(x, LEARNERS[n][1])["ratio_judged"], 1e-3) for x in runs] or [np.nan])
    fig, ax = plt.subplots(figsize=(10, 4.5))
    ax.boxplot(data, whis=(0, 100))
    for i, d in enumerate(data, start=1):
        ax.scatter(np.full(len(d), i) + np.random.default_rng(i).uniform(-0.2, 0.2, len(d)), d, s=4, alpha=0.4)
    ax.set_yscale("log")
    ax.set_xticks(range(1, len(names) + 1), names, rotation=30, ha="right", fontsize=8)
    ax.axhline(1.1, color="k", lw=0.8, ls=":")
    ax.axhline(2.0, color="k", lw=0.8, ls="--")
    ax.set_ylabel("cost / oracle of the basis (lifted: / feedback)\nby trial 5 (data) or 10 (model)")
    ax.set_title(f"Learners on random stages ({len({r['stage'] for r in rows})} stages, noise floors 0..1e-8)")
    ax.grid(True, which="both", axis="y", alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


#: Model-based learners of :func:`model_based_main`, by default.
MODEL_BASED = ("ILC polynomial", "ILC rational", "extended FIR", "lifted ILC")
#: Model errors of :func:`model_based_main` (issue 15's targets: exact, 2 % and 10 % models).
MODEL_ERRORS = (0.0, 0.02, 0.1)
#: Trials of :func:`model_based_main`: trial 0 (feedback only) ... trial 10.
MODEL_BASED_TRIALS = 11
#: The relative noise floor of :func:`model_based_main` by default.
MODEL_BASED_NOISE = (1e-10,)


def target(size: float, name: str | None = None) -> str:
    """The property a model-based learner is held to with a model error of relative ``size`` (issue 15).

    BasisILC (polynomial and rational; ``name`` None or their keys): exact model (0) within 1.05x the
    oracle of its basis by trial 3; up to 2 % within 2x the oracle by trial 10; larger: no rise of more
    than 1.2x between consecutive trials after trial 1. Lifted ILC: exact model below the rational oracle
    by trial 3, else no rise. Extended FIR: no rise at every size. The issue sets the accuracy targets
    for BasisILC and (exact model) lifted ILC only; extended FIR's update is the equation-error fit, whose
    fixed point is not the minimiser of the cost, so only the property it sets for every learner (no rise)
    applies to it, and its cost over the rational oracle is reported beside it.

    Parameters
    ----------
    size : float
        Relative model error.
    name : str, optional
        A model-based key of ``LEARNERS`` (None: BasisILC's targets).

    Returns
    -------
    str
        ``"1.05x by trial 3"``, ``"below rational by trial 3"``, ``"2x by trial 10"`` or ``"no rise > 1.2x"``.
    """
    if name == "extended FIR":
        return "no rise > 1.2x"
    if name == "lifted ILC":
        return "below rational by trial 3" if size == 0 else "no rise > 1.2x"
    if size == 0:
        return "1.05x by trial 3"
    return "2x by trial 10" if size <= 0.02 else "no rise > 1.2x"


def _reference(run: dict) -> float:
    """The cost (m^2) a model-based run is divided by: its basis' oracle, the rational oracle for lifted
    ILC, else feedback-only."""
    return run["oracle"] if np.isfinite(run["oracle"]) else run.get("rational_oracle", run["feedback_cost"])


def model_based_metrics(run: dict, size: float, name: str | None = None) -> dict:
    """Ratios of one model-based run and whether it meets :func:`target` (size, name).

    Parameters
    ----------
    run : dict
        A result of :func:`run_learner` (lifted ILC: with ``rational_oracle``).
    size : float
        Relative model error of the run.
    name : str, optional
        The learner's key of ``LEARNERS`` (None: BasisILC's targets, or lifted ILC's for a run without an
        oracle of its own).

    Returns
    -------
    dict
        ``ratio_final`` (trial 10, or the last, over the oracle; lifted ILC over the rational oracle),
        ``ratio_3`` (trial 3), ``max_rise``, ``worse_than_feedback`` and ``meets`` (bool).
    """
    costs = np.asarray(run["costs"])
    ratio = costs / _reference(run)
    base = learner_metrics(run, True)
    r3, r10 = float(ratio[min(3, ratio.size - 1)]), float(ratio[min(10, ratio.size - 1)])
    if name is None and not np.isfinite(run["oracle"]):
        name = "lifted ILC"
    kind = target(size, name)
    if kind == "below rational by trial 3":
        meets = r3 < 1.0
    elif kind == "1.05x by trial 3":
        meets = r3 <= 1.05
    elif kind == "2x by trial 10":
        meets = r10 <= 2.0
    else:
        meets = base["max_rise"] <= 1.2
    return {"ratio_3": r3, "ratio_final": r10, "max_rise": base["max_rise"],
            "worse_than_feedback": base["worse_than_feedback"], "meets": bool(meets)}


#: Margin over the reference a target leaves for the excess cost of estimation (:func:`miss_cause`).
TARGET_MARGIN = {"1.05x by trial 3": 0.05, "below rational by trial 3": 1.0, "2x by trial 10": 1.0}


def miss_cause(run: dict, size: float, noise: float, name: str | None = None) -> tuple[str, float]:
    """Why a model-based run misses :func:`target`: the least excess cost of a one-trial estimate, the noise
    of the trial comparisons, and what the costs of the last trials do.

    Every update estimates the basis' n_params parameters (lifted ILC: all N samples of f) from one
    trial, so its expected cost is at least the optimum plus n_params sigma^2 (``estimation_bound`` with
    one trial; over the rational oracle for lifted ILC, whose own optimum is unknown but >= 0). Where
    that bound exceeds the target's margin over the reference (``TARGET_MARGIN``: 0.05 for 1.05x, 1 for
    2x and for "below the rational oracle") the target is out of reach of a one-trial update:
    "noise-bound". A rise > 1.2x after trial 1 is "rise within the noise" when every such rise of the
    noise-free cost is below ``learners.nls.noise_tolerance`` at the noise variance sigma^2 (five standard
    deviations of the difference of two trials' noise terms: the trial-level rule cannot see it), else
    "rise". Otherwise: "by trial 10" (a trial-3 target met at the last trial), "still falling" (the last
    trial more than 10 % below the one two before it) or "stuck".

    Parameters
    ----------
    run : dict
        A result of :func:`run_learner` (``costs``, ``oracle``, ``feedback_cost``, ``N``, ``n_params``).
    size : float
        Relative model error of the run.
    noise : float
        Relative noise floor of the run (:func:`noise_std`).
    name : str, optional
        The learner's key of ``LEARNERS``.

    Returns
    -------
    tuple of (str, float)
        The cause and the bound (excess cost over the reference, dimensionless; nan without ``N``).
    """
    ref = _reference(run)
    bound = estimation_bound(noise, {**run, "oracle": ref}, trials=1)
    m = model_based_metrics(run, size, name)
    kind = target(size, name if name is not None or np.isfinite(run["oracle"]) else "lifted ILC")
    if kind in TARGET_MARGIN and bound > TARGET_MARGIN[kind]:
        return "noise-bound", bound
    costs = np.asarray(run["costs"], dtype=float)
    if m["max_rise"] > 1.2:
        sigma2 = noise * run["feedback_cost"] / run["N"] if "N" in run else 0.0
        rises = [k for k in range(1, costs.size - 1) if costs[k + 1] > 1.2 * costs[k]]
        hidden = all(costs[k + 1] - costs[k] <= learners.nls.noise_tolerance(costs[k], sigma2, int(run.get("N", 0)))
                     for k in rises)
        return ("rise within the noise" if hidden and sigma2 > 0 else "rise"), bound
    if kind in ("1.05x by trial 3", "below rational by trial 3") and \
            m["ratio_final"] < (1.0 if kind.startswith("below") else 1.05):
        return "by trial 10", bound
    if costs.size >= 3 and costs[-1] < 0.9 * costs[-3]:
        return "still falling", bound
    return "stuck", bound


MODEL_BASED_COLUMNS = ["learner", "model_error", "noise", "runs", "target", "meets", "median", "worst",
                       "rise_gt_1.2", "worst_rise", "worse_than_fb", "exceptions", "seconds"]
MODEL_BASED_FORMATS = {"model_error": ".3g", "noise": ".0e", "meets": ".3f", "median": ".3g", "worst": ".3g",
                       "rise_gt_1.2": ".3f", "worst_rise": ".3g", "worse_than_fb": ".3f", "seconds": ".0f"}


def model_based_summary(rows: list[dict]) -> tuple[list[dict], list[dict]]:
    """Per (learner, model error, noise): the share meeting :func:`target`, median and worst trial-10 cost
    over the oracle, the share with a rise > 1.2x after trial 1, the share worse than feedback-only after
    trial 1, exceptions and the summed wall time; and every run that misses its target.

    Parameters
    ----------
    rows : list of dict
        Rows of :func:`flatten` (with ``model_error``; rows without it have ``MODEL_ERROR``).

    Returns
    -------
    tuple of (list of dict, list of dict)
        The summary rows (``MODEL_BASED_COLUMNS``) and the failures (learner, model error, noise, stage,
        seed, ratios, and the cause with the one-trial estimation bound of :func:`miss_cause`; exceptions
        with their message).
    """
    groups: dict[tuple, list] = {}
    for r in rows:
        for name, run in r.get("learners", {}).items():
            if LEARNERS[name][1]:
                groups.setdefault((name, r.get("model_error", MODEL_ERROR), r["noise"]), []).append((r, run))
    summary, failures = [], []
    for (name, size, noise), runs in sorted(groups.items(), key=lambda g: (list(LEARNERS).index(g[0][0]),
                                                                            g[0][1], g[0][2])):
        m = []
        for r, run in runs:
            where = {"learner": name, "model_error": size, "noise": noise, "stage": r["stage"], "seed": r["seed"]}
            if "exception" in run:
                failures.append({**where, "exception": run["exception"][:200]})
                continue
            x = model_based_metrics(run, size, name)
            m.append(x)
            if not x["meets"] or x["worse_than_feedback"]:
                cause, bound = miss_cause(run, size, noise, name)
                failures.append({**where, **x, "cause": cause, "estimation_bound": bound})
        final = np.array([x["ratio_final"] for x in m]) if m else np.array([np.nan])
        summary.append({
            "learner": name, "model_error": size, "noise": noise, "runs": len(runs), "target": target(size, name),
            "meets": float(np.mean([x["meets"] for x in m])) if m else np.nan,
            "median": float(np.median(final)), "worst": float(np.max(final)),
            "rise_gt_1.2": float(np.mean([x["max_rise"] > 1.2 for x in m])) if m else np.nan,
            "worst_rise": float(np.max([x["max_rise"] for x in m])) if m else np.nan,
            "worse_than_fb": float(np.mean([x["worse_than_feedback"] for x in m])) if m else np.nan,
            "exceptions": len(runs) - len(m),
            "seconds": float(sum(run.get("seconds", 0.0) for _, run in runs if "exception" not in run)),
        })
    return summary, failures


def model_based_main(out: str = "results/robustness-model-based", stages: int = 100, first_stage: int = 0,
                     model_errors: Sequence[float] = MODEL_ERRORS, noise_levels: Sequence[float] = MODEL_BASED_NOISE,
                     names: Sequence[str] = MODEL_BASED, trials: int = MODEL_BASED_TRIALS, resume: bool = False,
                     backend: str = "loky", jobs: int = 2, progress: bool = True,
                     oracle_cache: str | None = None) -> str:
    """The model-based learners on ``stages`` random stages at every model error and noise floor; writes
    model_based.csv and model_based_failures.csv and returns the table (see :func:`model_based_summary`).

    Parameters
    ----------
    out : str
        Output folder (the cells go to its ``cells`` subfolder).
    stages : int
        Number of stages (plant seeds ``first_stage`` ... ``first_stage + stages - 1``).
    first_stage : int
        The first plant seed.
    model_errors : sequence of float
        Relative model errors (:func:`model_error`; 0: the exact model).
    noise_levels : sequence of float
        Relative noise floors (:func:`noise_std`).
    names : sequence of str
        Model-based keys of ``LEARNERS``.
    trials : int
        Trials per run, trial 0 (feedback only) included.
    resume : bool
        Continue an interrupted sweep in ``out``.
    backend, jobs, progress : as in :func:`main`.
    oracle_cache : str, optional
        A folder of oracle costs shared between sweeps (:func:`stage_oracle`).

    Returns
    -------
    str
        The printed table, the wall time of the sweep and the runs that miss their target.

    Raises
    ------
    ValueError
        If a name is not a model-based learner of the sweep, or stages / trials are not positive.
    """
    bad = [n for n in names if n not in LEARNERS or not LEARNERS[n][1]]
    if bad:
        raise ValueError(f"names must be model-based learners, got {bad}; choose from "
                         f"{[n for n in LEARNERS if LEARNERS[n][1]]}")
    for label, value in (("stages", stages), ("trials", trials)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{label} must be a positive integer, got {value!r}")
    start = time.perf_counter()
    cells = cells_for(range(first_stage, first_stage + stages), noise_levels, names=tuple(names), trials=trials,
                      model_errors=model_errors)
    folder = out_dir(out)
    if oracle_cache is not None:
        cells = [{**c, "oracle_cache": str(oracle_cache)} for c in cells]
    rows = run_sweep(cells, cell, folder / "cells", resume, backend, jobs, progress)
    refused = [r for r in rows if "error" in r]
    summary, failures = model_based_summary(flatten(rows))
    write_csv(folder / "model_based.csv", summary)
    write_csv(folder / "model_based_failures.csv", failures)
    lines = [format_table(summary, MODEL_BASED_COLUMNS, MODEL_BASED_FORMATS),
             f"\n{len(cells)} stages x {len(model_errors)} model errors x {len(noise_levels)} noise floors, "
             f"{time.perf_counter() - start:.0f} s wall (seconds: summed run time per row)"]
    if refused:
        lines.append(f"{len(refused)} stages refused by the env: {[r['error'][:80] for r in refused]}")
    for f in failures:
        what = f.get("exception") or (f"trial 3 {f['ratio_3']:.3g}, trial 10 {f['ratio_final']:.3g}, "
                                      f"rise {f['max_rise']:.3g}, worse than feedback {f['worse_than_feedback']}; "
                                      f"{f['cause']} (one-trial estimation bound {f['estimation_bound']:.3g})")
        lines.append(f"miss: {f['learner']}, model error {f['model_error']:g}, noise {f['noise']:g}, "
                     f"stage {f['stage']}: {what}")
    return "\n".join(lines)


def _cli(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python3 -m experiments.robustness", description=__doc__.splitlines()[0])
    p.add_argument("--model-based", action="store_true",
                   help="only the model-based learners, at each --model-errors size, with issue 15's targets")
    p.add_argument("--model-errors", type=float, nargs="+", default=list(MODEL_ERRORS),
                   help="(--model-based) relative model errors (default: %(default)s)")
    p.add_argument("--noise", type=float, nargs="+", default=None,
                   help="relative noise floors (default: 1e-10 with --model-based, else all of NOISE_LEVELS)")
    p.add_argument("--learners", nargs="+", default=None, help="keys of LEARNERS (default: all, or "
                   "with --model-based the model-based ones)")
    p.add_argument("--stages", type=int, default=None, help="number of stages (default: 100, or 200 without "
                   "--model-based)")
    p.add_argument("--first-stage", type=int, default=0, help="(--model-based) first plant seed")
    p.add_argument("--trials", type=int, default=MODEL_BASED_TRIALS, help="(--model-based) trials incl. trial 0")
    p.add_argument("--out", default=None, help="output folder")
    p.add_argument("--oracle-cache", default=None, help="folder of oracle costs shared between sweeps on the "
                   "same stages and code")
    p.add_argument("--jobs", type=int, default=2, help="cells run at once")
    p.add_argument("--resume", action="store_true", help="continue an interrupted sweep in --out")
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    try:
        if a.model_based:
            text = model_based_main(a.out or "results/robustness-model-based", 100 if a.stages is None else a.stages,
                                    a.first_stage, a.model_errors, a.noise or MODEL_BASED_NOISE,
                                    tuple(a.learners or MODEL_BASED), a.trials, a.resume, jobs=a.jobs,
                                    progress=not a.no_progress, oracle_cache=a.oracle_cache)
        else:
            text = main(a.out or "results/robustness", resume=a.resume, jobs=a.jobs, progress=not a.no_progress,
                        stages=a.stages, names=tuple(a.learners or LEARNERS), oracle_cache=a.oracle_cache,
                        noise_levels=a.noise or NOISE_LEVELS)
    except (ValueError, OSError) as exc:
        print(f"robustness: error: {exc}", file=sys.stderr)
        return 2
    print(text)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(_cli())
