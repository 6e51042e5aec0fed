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
"""

from __future__ import annotations

import traceback

import gymnasium as gym
import numpy as np

import learners
import ratff_gym
from ratff_gym import ENV_ID, plants
from ratff_gym.conditions import BASES as COMPARED_BASES
from ratff_gym.conditions import MODEL_ERROR_10_PERCENT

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


def model_error(stage_seed: int, seed: int) -> dict[str, float]:
    """Mass, stiffness and damping factors of the model (each 1 +- MODEL_ERROR, signs drawn).

    Parameters
    ----------
    stage_seed : int
        Seed of the random stage.
    seed : int
        Seed of the run; with ``stage_seed`` it draws the signs.

    Returns
    -------
    dict
        ``mass``, ``stiffness`` and ``damping`` -> factor on the true value (1.1 or 0.9).
    """
    rng = np.random.default_rng([stage_seed, seed, 0x30DE1])
    signs = rng.choice([-1.0, 1.0], size=3)
    return dict(zip(("mass", "stiffness", "damping"), 1.0 + MODEL_ERROR * signs, strict=True))


def stage_model(stage_seed: int, seed: int):
    """The model a model-based learner gets of random stage ``stage_seed``: its modal form with mass,
    stiffness and damping off by :func:`model_error` (python-control system).

    Parameters
    ----------
    stage_seed : int
        Seed of the random stage.
    seed : int
        Seed of the run (draws the signs of the errors).

    Returns
    -------
    control.StateSpace or control.TransferFunction
        The wrong model of the plant.
    """
    return plants.random_stage(stage_seed).modal.perturbed(**model_error(stage_seed, seed)).plant()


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


def stage_oracle(stage_seed: int, kind: str) -> float:
    """The oracle cost of the basis ``kind`` on the stage's default task (nan for lifted).

    Parameters
    ----------
    stage_seed : int
        Seed of the random stage.
    kind : str
        A key of ``BASES``.

    Returns
    -------
    float
        The oracle cost (m^2), nan for ``"lifted"``.
    """
    if kind == "lifted":
        return np.nan
    return float(learners.oracle(_envs(stage_seed, kind, 0.0)[0])[1])


def run_learner(name: str, stage_seed: int, relative: float, seed: int, trials: int = TRIALS,
                oracle: float | None = None) -> dict:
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

    Returns
    -------
    dict
        ``costs`` (noise-free, m^2, per trial), ``oracle`` (m^2), ``feedback_cost`` (m^2), ``steps``,
        ``measured`` (measured costs with the noise floor, m^2), ``N`` (samples) and ``n_params``.
    """
    kind, model_based, factory = LEARNERS[name]
    clean, env = _envs(stage_seed, kind, relative)
    model = stage_model(stage_seed, seed)
    agent = factory(env, model)
    records = learners.run(env, agent, trials if model_based else min(trials, JUDGE_TRIAL + 1), seed=seed)
    costs = [float(clean.step(rec["theta"])[4]["cost"]) for rec in records]  # noise-free, applied theta
    return {"costs": costs, "oracle": stage_oracle(stage_seed, kind) if oracle is None else oracle,
            "feedback_cost": clean.feedback_cost, "steps": [rec.get("step", np.nan) for rec in records],
            "measured": [float(rec["cost"]) for rec in records],  # with the noise floor
            "N": int(clean.N), "n_params": int(clean.basis.n_params)}


def cell(c: dict) -> dict:
    """Every learner on one stage at every noise level of the cell (the oracles are shared); an
    exception is recorded, never raised.

    Parameters
    ----------
    c : dict
        A cell of :func:`cells_for`: ``stage``, ``seed``, ``noise`` (relative levels), ``learners`` and ``trials``.

    Returns
    -------
    dict
        ``stage``, ``seed``, ``info`` (the stage's description) and ``runs`` (per noise level the learners'
        results of :func:`run_learner`, or their exceptions); ``error`` instead when the stage is refused.
    """
    out = {"stage": c["stage"], "seed": c["seed"], "runs": []}
    try:
        out["info"] = dict(plants.random_stage(c["stage"]).describe())
        oracles = {kind: stage_oracle(c["stage"], kind) for kind in {LEARNERS[n][0] for n in c["learners"]}}
    except Exception as exc:  # noqa: BLE001 (e.g. close_loop refusing the loop: counted, not hidden)
        out["error"] = f"{type(exc).__name__}: {exc}"
        return out
    for noise in c["noise"]:
        learners_out = {}
        for name in c["learners"]:
            try:
                learners_out[name] = run_learner(name, c["stage"], noise, c["seed"], c["trials"],
                                                 oracles[LEARNERS[name][0]])
            except Exception as exc:  # noqa: BLE001 (the sweep counts every exception)
                learners_out[name] = {"exception": f"{type(exc).__name__}: {exc}",
                                      "where": traceback.format_exc(limit=3)[-600:]}
        out["runs"].append({"noise": noise, "learners": learners_out})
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


def cells_for(stages, noise_levels=NOISE_LEVELS, seeds=(0,), names=tuple(LEARNERS), trials=TRIALS) -> list[dict]:
    """Sweep cells: one per (stage, seed), each running ``names`` at every noise level.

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

    Returns
    -------
    list of dict
        The cells, each with a unique ``key``.
    """
    return [{"key": f"s{s}-r{k}", "stage": int(s), "noise": [float(n) for n in noise_levels], "seed": int(k),
             "learners": list(names), "trials": int(trials)}
            for s in stages for k in seeds]


def main(out: str = "results/robustness", quick: bool = False, resume: bool = False, backend: str = "loky",
         jobs: int = 2, progress: bool = True, stages: int | None = None,
         names: tuple[str, ...] = tuple(LEARNERS)) -> str:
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
    cells = cells_for(range(n_stages), names=tuple(names))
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
