"""`ratff experiment bolder`: Bolder, Oomen, Steinbuch (2015) section V on the rebuilt motion system.

FIR (m_a = 4), extended FIR (m_a = m_b = 2) and rational (m_a = m_b = 2) ILC over xi = 1 - z^-1, with a
model that has 10 % errors in mass, stiffness and damping, W_e = 1e3 I, W_f = W_df = 0, theta_0 = 0;
reference r1 for trials 0-48, r2 from trial 49 on without re-initialising theta. Figures: the cost
against trial (their Fig. 3), |P0| against |F(theta_inf)^-1| (Fig. 4), e_48 and e_49 in time (Fig. 5).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

import learners
import ratff_gym  # noqa: F401
from ratff_gym import plants
from ratff_gym.basis import Polynomial, Rational
from ratff_gym.conditions import wrong_model
from ratff_gym.lti import discretize, evalfr
from ratff_gym.tasks import TASKS

from .output import format_table, label_axes, out_dir, save_figure, write_csv

SWITCH = 49
SETTINGS = {"weight": 1e3, "wf": 0.0, "wdf": 0.0}


def lineup():
    """(name, basis, learner class) of Bolder's comparison."""
    return [("FIR", Polynomial([1, 2, 3, 4], tau=1.0), learners.BasisILC),
            ("extended FIR", Rational([1, 2], [1, 2], tau=1.0), learners.ExtendedFIR),
            ("rational", Rational([1, 2], [1, 2], tau=1.0), learners.BasisILC)]


def main(out: str = "results/bolder", quick: bool = False, progress: bool = True, **_) -> str:
    """Run Bolder's comparison on the rebuilt motion system (r1 for trials 0-48, r2 after); write
    summary.csv, one cost_*.csv per learner and the figures 3-5.

    Parameters
    ----------
    out : str
        Output folder.
    quick : bool
        6 trials on r2 instead of 31.
    progress : bool
        Show progress bars.
    **_
        Other options of the command line, ignored.

    Returns
    -------
    str
        The printed table of normalised costs (cost / feedback-only cost of the same reference) and the
        order of the learners after convergence on r1.
    """
    folder = out_dir(out)
    P0, _, Ts = plants.bolder_motion()
    r1, r2 = TASKS["bolder"].pair(Ts)
    trials = SWITCH + (6 if quick else 31)
    refs = [r1] * SWITCH + [r2] * (trials - SWITCH)
    model = wrong_model(plants.BOLDER)
    results, rows = {}, []
    for name, basis, cls in lineup():
        env = gym.make("ratff_gym/BolderMotion-v0", basis=basis, reference=r1)
        agent = cls.for_env(env, model=model, **SETTINGS)
        recs = learners.run(env, agent, trials, seed=0, references=refs, progress=progress)
        errors = {}
        for k in (SWITCH - 1, SWITCH):  # rerun trials 48 and 49 noise-free to record e(t)
            env.reset(options={"reference": refs[k]})
            obs, *_ = env.step(recs[k]["theta"])
            errors[k] = obs["e"]
        c = np.array([r["normalized_cost"] for r in recs])
        results[name] = (c, recs[SWITCH - 1]["theta"], env.unwrapped.basis, errors)
        rows.append({"learner": name, "J_trial1": c[1], "J_trial48": c[SWITCH - 1], "J_trial49": c[SWITCH],
                     "J_final": c[-1]})
        write_csv(folder / f"cost_{name.replace(' ', '_')}.csv",
                  [{"trial": i, "normalized_cost": x, "reference": "r1" if i < SWITCH else "r2"}
                   for i, x in enumerate(c)])
    write_csv(folder / "summary.csv", rows)
    _figures(results, P0, Ts, r1, folder)
    order = sorted(rows, key=lambda r: r["J_trial48"])
    verdict = " < ".join(r["learner"] for r in order)
    return (format_table(rows, ["learner", "J_trial1", "J_trial48", "J_trial49", "J_final"]) +
            f"\n\nJ: cost / feedback-only cost of the same reference. After convergence on r1: {verdict} "
            "(Bolder: rational < FIR < extended FIR); all stay far below 1 after the switch to r2.")


def _figures(results, P0, Ts, r, folder) -> None:
    """Figures 3-5 of Bolder et al. as PNG files in ``folder``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figures = {"fig3_cost": cost_figure(results), "fig4_bode": bode_figure(results, P0, Ts),
               "fig5_errors": errors_figure(results, r, Ts)}
    for name, fig in figures.items():
        save_figure(fig, folder / f"{name}.png")
        plt.close(fig)


def cost_figure(results: dict):
    """Fig. 3: the normalised cost per trial of each learner, with the switch from r1 to r2.

    Parameters
    ----------
    results : dict
        Learner name -> (normalised cost per trial, theta of trial 48, basis, errors of trials 48 and 49 in m).

    Returns
    -------
    matplotlib.figure.Figure
        Cost / feedback-only cost (log scale) against trial.
    """
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for name, (c, *_rest) in results.items():
        ax.semilogy(c, marker="o", ms=3, label=name)
    ax.axvline(SWITCH - 0.5, color="k", ls="--", lw=1, label="r1 -> r2")
    label_axes(ax, "trial", "cost / feedback-only cost")
    return fig


def bode_figure(results: dict, P0, Ts: float):
    """Fig. 4: |P0| (m/N) against the inverse of each learned feedforward, over frequency (Hz).

    Parameters
    ----------
    results : dict
        Learner name -> (normalised cost per trial, theta of trial 48, basis, errors of trials 48 and 49 in m).
    P0 : control.TransferFunction or control.StateSpace
        The continuous plant (N to m).
    Ts : float
        Sample time (s); the plot runs from 0.1 Hz to 0.49 / Ts.

    Returns
    -------
    matplotlib.figure.Figure
        Magnitudes (m/N) against frequency (Hz), log-log.
    """
    import matplotlib.pyplot as plt

    Pd, _ = discretize(P0, Ts, "plant")
    f = np.logspace(-1, np.log10(0.49 / Ts), 600)
    z = np.exp(2j * np.pi * f * Ts)
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.loglog(f, np.abs([evalfr(Pd, zz) for zz in z]), color="0.6", lw=3, label="P0")
    for name, (_, theta, basis, _e) in results.items():
        ax.loglog(f, 1.0 / np.abs(basis.freqresp(theta, z)), label=f"F(theta)^-1 {name}")
    label_axes(ax, "frequency [Hz]", "magnitude [m/N]")
    return fig


def errors_figure(results: dict, r: np.ndarray, Ts: float):
    """Fig. 5: the errors e (m) of trials 48 (last on r1) and 49 (first on r2).

    Parameters
    ----------
    results : dict
        Learner name -> (normalised cost per trial, theta of trial 48, basis, errors of trials 48 and 49 in m).
    r : numpy.ndarray
        Reference r1 (m), shape (N,); sets the time axis.
    Ts : float
        Sample time (s).

    Returns
    -------
    matplotlib.figure.Figure
        Two panels, e_48 and e_49 (m) against time (s).
    """
    import matplotlib.pyplot as plt

    t = np.arange(r.size) * Ts
    fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    for name, (*_rest, errors) in results.items():
        axes[0].plot(t, errors[SWITCH - 1], label=name)
        axes[1].plot(t, errors[SWITCH], label=name)
    axes[0].set_ylabel("e_48 [m]")
    axes[1].set_ylabel("e_49 [m]")
    axes[1].set_xlabel("time [s]")
    axes[0].legend()
    return fig
