"""`ratff experiment model-error`: where model-based ILC and data-based IV cross as the model error grows.

Blanken et al. (2016) report that ILC (with a model) and IV (data only) reach "similar final performance".
This experiment says at which model accuracy that holds: it sweeps the model error e (mass x (1 + e),
stiffness x (1 - e), damping x (1 + e), as Bolder et al. section V do with e = 10 %) and plots the final
noise-free cost over the oracle of the learner's basis for rational, polynomial and lifted ILC, with IV
(which needs no model) as a horizontal line, and reports the smallest error at which IV is better.

Every cost here is the cost of the theta a learner APPLIED, evaluated on a noise-free twin of the env
(the same stage and task, ``noise_std = 0``): the measured trial cost contains the noise floor, which
would hide how close to the oracle a learner really is. The helpers take any env factory, so the same
checks run on the built-in stages and on any plant a user builds.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

import learners
from ratff_gym import ENV_ID, FreeSignal, Polynomial, Rational, plants
from ratff_gym.conditions import NOISE_STD

from .output import format_table, out_dir, save_figure, write_csv

#: Model errors of the sweep (relative: 0.1 is 10 %).
ERRORS = (0.0, 0.01, 0.02, 0.05, 0.1, 0.2)
TRIALS = 11  # trial 0 (feedback only) ... trial 10


@dataclass(frozen=True)
class Stage:
    """A built-in env id and the physical two-mass stage behind it (for building wrong models)."""

    env_id: str
    truth: plants.TwoMass

    def make_env(self, basis, noise_std: float) -> gym.Env:
        """The stage's env with the given basis and measurement noise.

        Parameters
        ----------
        basis : ratff_gym.Rational, ratff_gym.Polynomial or ratff_gym.FreeSignal
            The feedforward basis of the env (an instance).
        noise_std : float
            Standard deviation of the measurement noise on y (m).

        Returns
        -------
        gymnasium.Env
            The env, made with ``gym.make(self.env_id, ...)``.
        """
        return gym.make(self.env_id, basis=basis, noise_std=noise_std)

    def model(self, error: float):
        """The stage with mass x (1 + error), stiffness x (1 - error), damping x (1 + error).

        Parameters
        ----------
        error : float
            Relative model error (0.1 is 10 %).

        Returns
        -------
        control.StateSpace
            The wrong plant model (continuous, N to m).
        """
        return self.truth.perturbed(mass=1 + error, stiffness=1 - error, damping=1 + error).plant()


W = plants.WAFER
STAGES = {
    "wafer": Stage(ENV_ID, W),
    "bolder": Stage("ratff_gym/BolderMotion-v0", plants.BOLDER),
    "noncollocated": Stage("ratff_gym/NoncollocatedStage-v0", plants.TwoMass(W.m1, W.m2, W.k, W.c, sensor=1.3)),
}

#: learner -> (basis factory, agent factory given env and model, oracle kind)
LEARNERS: dict[str, tuple[Callable, Callable, str]] = {
    "ILC rational": (Rational, lambda env, model, **kw: learners.BasisILC.for_env(env, model=model, **kw), "rational"),
    "ILC polynomial": (Polynomial, lambda env, model, **kw: learners.BasisILC.for_env(env, model=model, **kw),
                       "polynomial"),
    "extended FIR": (Rational, lambda env, model, **kw: learners.ExtendedFIR.for_env(env, model=model, **kw),
                     "rational"),
    "lifted ILC": (FreeSignal, lambda env, model, **kw: learners.LiftedILC.for_env(env, model=model, **kw),
                   "rational"),
    "IV rational": (Rational, lambda env, model, **kw: learners.IVFeedforward.for_env(env), "rational"),
    "IV polynomial": (Polynomial, lambda env, model, **kw: learners.IVFeedforward.for_env(env), "polynomial"),
}
#: learners that need no model: run once, drawn as horizontal lines
DATA_ONLY = ("IV rational", "IV polynomial")


def clean_costs(make_env: Callable[[float], gym.Env], make_agent: Callable[[gym.Env], learners.Agent],
                trials: int = TRIALS, seed: int = 0, noise_std: float = NOISE_STD) -> np.ndarray:
    """Noise-free cost (m^2) of the theta applied in each trial of a run with measurement noise.

    ``make_env(noise_std)`` builds the env (any stage, any task); the run uses ``make_env(noise_std)``
    and each applied theta is evaluated once more on ``make_env(0.0)``.

    Parameters
    ----------
    make_env : callable
        Builds the env from a noise std (m).
    make_agent : callable
        Builds the agent for the noisy env.
    trials : int
        Number of trials, trial 0 included.
    seed : int
        Seed of the run (and of the noise-free twin's first reset).
    noise_std : float
        Measurement noise std of the run (m).

    Returns
    -------
    numpy.ndarray
        Noise-free cost per trial (m^2), shape (trials,).
    """
    env, clean = make_env(noise_std), make_env(0.0)
    records = learners.run(env, make_agent(env), trials, seed=seed)
    clean.reset(seed=seed)
    out = []
    for rec in records:
        clean.reset()
        out.append(float(clean.step(rec["theta"])[4]["cost"]))
    return np.array(out)


def oracle_cost(make_env: Callable[[float], gym.Env]) -> float:
    """The best noise-free cost of the env's basis (``learners.oracle``).

    Parameters
    ----------
    make_env : callable
        Builds the env from a noise std (m); called with 0.0.

    Returns
    -------
    float
        The oracle cost (m^2).
    """
    env = make_env(0.0)
    env.reset(seed=0)
    return float(learners.oracle(env)[1])


def max_rise(c: np.ndarray, start: int = 1) -> float:
    """Largest trial-to-trial cost ratio c[k+1] / c[k] for k >= start.

    Parameters
    ----------
    c : numpy.ndarray
        Costs per trial (any unit, e.g. over the oracle), at least ``start + 2`` of them.
    start : int
        First trial k of the ratios.

    Returns
    -------
    float
        The largest ratio (dimensionless).
    """
    return float(np.max(c[start + 1 :] / c[start:-1]))


def targets_met(ratio: np.ndarray, error: float) -> dict[str, bool]:
    """The model-based ILC targets of a noise-free cost curve over the oracle (trials 0, 1, ...):
    exact model (error 0): within 1.05 x by trial 3; 2 % model error: within 2 x by trial 10; any
    error: after trial 1 no trial costs more than 1.2 x the trial before.

    Parameters
    ----------
    ratio : numpy.ndarray
        Noise-free cost over the oracle per trial (dimensionless).
    error : float
        The model error of the run (relative).

    Returns
    -------
    dict
        Target description -> whether it holds; only the targets that apply to ``error`` and the curve's length.
    """
    out = {"no rise > 1.2x after trial 1": max_rise(ratio) <= 1.2}
    if error == 0 and ratio.size > 3:
        out["within 1.05x by trial 3"] = bool(ratio[3] <= 1.05)
    if 0 < error <= 0.02 and ratio.size > 10:
        out["within 2x by trial 10"] = bool(ratio[10] <= 2.0)
    return out


def sweep(stage: Stage, errors: Sequence[float] = ERRORS, names: Sequence[str] = tuple(LEARNERS),
          trials: int = TRIALS, seed: int = 0, noise_std: float = NOISE_STD, **agent_options) -> list[dict]:
    """One row per (learner, model error): the noise-free cost curve over the oracle of its basis.

    Parameters
    ----------
    stage : Stage
        The stage and its true plant (for the wrong models).
    errors : sequence of float
        Relative model errors (the data-only learners run at the first only).
    names : sequence of str
        Keys of ``LEARNERS``.
    trials : int
        Trials per run, trial 0 included.
    seed : int
        Seed of every run.
    noise_std : float
        Measurement noise std (m).
    **agent_options
        Passed on to the agent factories (used by the model-based learners).

    Returns
    -------
    list of dict
        Rows with the learner, model error, oracle kind, final cost over the rational oracle, cost over the
        oracle of its basis at trials 1, 3 and the last, the largest rise and the whole curve.
    """
    oracles = {kind: oracle_cost(lambda s, b=basis: stage.make_env(b(), s))
               for kind, basis in (("rational", Rational), ("polynomial", Polynomial))}
    rows = []
    for name in names:
        basis, factory, kind = LEARNERS[name]
        for err in (errors if name not in DATA_ONLY else errors[:1]):
            model = stage.model(err)
            c = clean_costs(lambda s, b=basis: stage.make_env(b(), s),
                            lambda env, m=model, f=factory: f(env, m, **agent_options), trials, seed, noise_std)
            ratio = c / oracles[kind]
            rows.append({"learner": name, "model_error": err, "oracle": kind,
                         "final_over_rational_oracle": c[-1] / oracles["rational"], "trial1": ratio[1],
                         "trial3": ratio[min(3, trials - 1)], "final": ratio[-1], "max_rise": max_rise(ratio),
                         "curve": ratio})
    return rows


def crossover(rows: list[dict], learner: str, iv: str = "IV rational") -> float | None:
    """The smallest model error at which ``iv`` ends below ``learner`` (final cost over the rational
    oracle, one yardstick for all); None when the learner is better at every error of the sweep.

    Parameters
    ----------
    rows : list of dict
        Rows of :func:`sweep` holding both learners.
    learner : str
        The model-based learner.
    iv : str
        The data-only learner compared with.

    Returns
    -------
    float or None
        The relative model error, or None.
    """
    line = next(r["final_over_rational_oracle"] for r in rows if r["learner"] == iv)
    worse = sorted(r["model_error"] for r in rows if r["learner"] == learner and r["final_over_rational_oracle"] > line)
    return worse[0] if worse else None


def main(out: str = "results/model-error", quick: bool = False, progress: bool = True, stage: str = "wafer",
         **_) -> str:
    """The sweep on ``stage`` (``quick``: model errors 0, 2 and 10 % only); writes model_error.csv and
    model_error.png and returns the printed table.

    Parameters
    ----------
    out : str
        Output folder.
    quick : bool
        Model errors 0, 2 and 10 % instead of ``ERRORS``.
    progress : bool
        Show a progress bar over the learners.
    stage : str
        A key of ``STAGES``.
    **_
        Other options of the command line, ignored.

    Returns
    -------
    str
        The table, a note on the costs and one line per model-based learner on where IV rational ends below it.
    """
    folder = out_dir(out)
    errors = (0.0, 0.02, 0.1) if quick else ERRORS
    trials = TRIALS
    names = ["ILC rational", "ILC polynomial", "lifted ILC", "IV rational", "IV polynomial"]
    iterator = names
    if progress:
        from tqdm.auto import tqdm

        iterator = tqdm(names, desc="learners")
    rows = []
    for name in iterator:
        rows.extend(sweep(STAGES[stage], errors, [name], trials))
    write_csv(folder / "model_error.csv", rows)
    cross = {name: crossover(rows, name) for name in names if name not in DATA_ONLY}
    _plot(rows, cross, trials - 1, folder / "model_error.png", stage)
    table = format_table([r for r in rows], ["learner", "model_error", "oracle", "trial3", "final",
                                             "final_over_rational_oracle", "max_rise"],
                         {"model_error": ".2f", "trial3": ".3g", "final": ".3g", "final_over_rational_oracle": ".3g",
                          "max_rise": ".3g"})
    lines = [f"IV rational ends below {n} from a model error of {c:.0%}" if c is not None else
             f"{n} ends below IV rational at every model error of the sweep" for n, c in cross.items()]
    return table + f"\n\ncosts after trial {trials - 1}, noise-free, of the applied theta; final: over the oracle " \
                   "of the learner's basis; final_over_rational_oracle: one yardstick for all\n" + "\n".join(lines)


def _plot(rows: list[dict], cross: dict, last: int, path, stage: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for name in ("ILC rational", "ILC polynomial", "lifted ILC"):
        pts = sorted((r["model_error"], r["final_over_rational_oracle"]) for r in rows if r["learner"] == name)
        if not pts:
            continue
        x, y = zip(*pts, strict=True)
        label = name + (f" (IV better from {cross[name]:.0%})" if cross.get(name) is not None else "")
        ax.semilogy(100 * np.array(x), y, marker="o", label=label)
    for name, style in (("IV rational", "-"), ("IV polynomial", ":")):
        for r in rows:
            if r["learner"] == name:
                ax.axhline(r["final_over_rational_oracle"], color="k", ls=style, lw=1, label=f"{name} (no model)")
    ax.axhline(1.0, color="grey", ls="--", lw=1, label="rational oracle")
    ax.set_xlabel("model error e [%] (mass x (1+e), stiffness x (1-e), damping x (1+e))")
    ax.set_ylabel(f"cost after trial {last} / rational oracle")
    ax.set_title(f"Model-based ILC against IV as the model error grows ({stage} stage, noise {NOISE_STD:g} m)")
    ax.legend(fontsize=7)
    ax.grid(True, which="both", alpha=0.3)
    save_figure(fig, path)
    plt.close(fig)
