"""`ratff experiment blanken`: Blanken, Boeren, Bruijnen, Oomen (2016) section VII on the default stage.

Figures: the reference and its derivatives (their Fig. 5); cost against trial for rational and
polynomial IV (Fig. 6); e after convergence (Fig. 7); the cumulative power spectrum of e (Fig. 8); f with
the start and end of the motion marked, showing pre- and post-actuation of the rational feedforward
(Fig. 9); model-based rational ILC (10 % model errors) against IV (Fig. 10).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

import learners
import ratff_gym
from ratff_gym import ENV_ID, plants
from ratff_gym.conditions import BASES, NOISE_STD, wrong_model
from ratff_gym.references import default_move, make4_rounded_together, padding_for, profile
from ratff_gym.trial import motion_window

from .output import format_table, label_axes, out_dir, save_figure, write_csv

#: The y label of the cost figures.
COST_LABEL = r"$\|e\|^2$ [m$^2$]"


def cumulative_power_spectrum(e: np.ndarray, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """(f in Hz, cumulative energy in m^2): by Parseval the last value equals ||e||^2.

    Parameters
    ----------
    e : numpy.ndarray
        Tracking error of one trial (m), shape (N,).
    Ts : float
        Sample time (s).

    Returns
    -------
    tuple of numpy.ndarray
        The frequencies (Hz) of the one-sided spectrum and the cumulative energy up to each (m^2).
    """
    E = np.fft.rfft(e)
    power = np.abs(E) ** 2 / e.size
    power[1:] *= 2.0
    if e.size % 2 == 0:
        power[-1] /= 2.0
    return np.fft.rfftfreq(e.size, Ts), np.cumsum(power)


def actuation_outside_motion(f: np.ndarray, r: np.ndarray, rel: float = 1e-3) -> tuple[int, int]:
    """Samples before the motion starts and after it ends where |f| exceeds rel * max|f|.

    Parameters
    ----------
    f : numpy.ndarray
        Feedforward force of one trial (N), shape (N,).
    r : numpy.ndarray
        Position reference (m), shape (N,); its motion window sets start and end.
    rel : float
        Threshold relative to the peak |f| (default 1e-3, i.e. 0.1 %).

    Returns
    -------
    tuple of int
        (samples of pre-actuation, samples of post-actuation); 0 where there is none.
    """
    start, end = motion_window(r)
    big = np.abs(f) > rel * np.max(np.abs(f))
    pre = int(start - np.flatnonzero(big)[0]) if big[:start].any() else 0
    post = int(np.flatnonzero(big)[-1] - end) if big[end + 1 :].any() else 0
    return pre, post


def main(out: str = "results/blanken", quick: bool = False, progress: bool = True, **_) -> str:
    """Run the section VII reproduction: IV with both bases, IV-optimal rational and rational ILC with 10 %
    model errors; write headline.csv, cost.csv and the figures 5-10.

    Parameters
    ----------
    out : str
        Output folder.
    quick : bool
        6 trials instead of 11.
    progress : bool
        Show progress bars.
    **_
        Other options of the command line, ignored.

    Returns
    -------
    str
        The printed table of the headline claims and their measured values.
    """
    folder = out_dir(out)
    trials = 6 if quick else 11
    runs = {}
    for kind, basis in BASES.items():
        env = gym.make(ENV_ID, basis=basis(), noise_std=NOISE_STD)
        agent = learners.IVFeedforward.for_env(env)
        recs = learners.run(env, agent, trials, seed=0, progress=progress)
        obs, info = _final_trial(env, recs[-1]["theta"])
        runs[kind] = (np.array([r["cost"] for r in recs]), obs, info)
    env = gym.make(ENV_ID, basis=ratff_gym.Rational(), noise_std=NOISE_STD)
    recs = learners.run(env, learners.IVFeedforward.for_env(env, optimal=True), trials, seed=0, progress=progress)
    opt_obs, opt_info = _final_trial(env, recs[-1]["theta"])
    ilc = learners.BasisILC.for_env(env, model=wrong_model())
    ilc_costs = np.array([r["cost"] for r in learners.run(env, ilc, trials, seed=0, progress=progress)])
    Ts = plants.WAFER_TS
    r = env.unwrapped.reference
    c_poly, c_rat = runs["polynomial"][0], runs["rational"][0]
    f_cps, cps_poly = cumulative_power_spectrum(runs["polynomial"][1]["e"], Ts)
    _, cps_rat = cumulative_power_spectrum(runs["rational"][1]["e"], Ts)
    band = (f_cps >= 150) & (f_cps <= 250)
    gain = cps_poly - cps_rat
    band_share = float((gain[band][-1] - gain[~(f_cps < 150)][0]) / gain[-1])
    pre, post = actuation_outside_motion(runs["rational"][2]["f"], r)
    pre_p, post_p = actuation_outside_motion(runs["polynomial"][2]["f"], r)
    pre_o, post_o = actuation_outside_motion(opt_info["f"], r)
    il_iv = ilc_costs / c_rat
    headline = [
        {"claim": "rational vs polynomial IV: cost ratio after convergence (Blanken: ~0.5)",
         "value": f"{c_rat[-1] / c_poly[-1]:.3f}"},
        {"claim": "IV converges in one trial: cost(1) / min cost(1..5), polynomial",
         "value": f"{c_poly[1] / c_poly[1:6].min():.3f}"},
        {"claim": "IV converges in one trial: cost(1) / min cost(1..5), rational",
         "value": f"{c_rat[1] / c_rat[1:6].min():.3f}"},
        {"claim": "ILC (10 % model) / IV after 1 trial, rational", "value": f"{il_iv[1]:.3g}"},
        {"claim": f"ILC (10 % model) / IV after {trials - 1} trials, rational", "value": f"{il_iv[-1]:.3g}"},
        {"claim": "share of the rational improvement in ||e||^2 between 150 and 250 Hz", "value": f"{band_share:.2f}"},
        {"claim": "rational f: samples of pre-/post-actuation (|f| > 0.1 % of peak)",
         "value": f"{pre} / {post} ({pre * Ts * 1e3:.1f} ms / {post * Ts * 1e3:.1f} ms)"},
        {"claim": "polynomial f: samples of pre-/post-actuation", "value": f"{pre_p} / {post_p}"},
        {"claim": "IV-optimal rational f (the basis optimum): samples of pre-/post-actuation",
         "value": f"{pre_o} / {post_o} ({pre_o * Ts * 1e3:.1f} ms / {post_o * Ts * 1e3:.1f} ms)"},
        {"claim": "IV-optimal rational: stable inversion needed / pre-actuation samples it needs",
         "value": f"{opt_info['needs_stable_inversion']} / {opt_info['n_pre_needed']}"},
    ]
    write_csv(folder / "headline.csv", headline)
    write_csv(folder / "cost.csv", [{"trial": i, "iv_polynomial": a, "iv_rational": b, "ilc_rational": c}
                                    for i, (a, b, c) in enumerate(zip(c_poly, c_rat, ilc_costs, strict=True))])
    _figures(folder, runs, ilc_costs, r, Ts, f_cps, cps_poly, cps_rat, opt_info["f"])
    return format_table(headline, ["claim", "value"])


def _final_trial(env, theta):
    """One more trial at the learned theta (for the time signals)."""
    env.reset()
    obs, _, _, _, info = env.step(theta)
    return obs, info


def _figures(folder, runs, ilc_costs, r, Ts, f_cps, cps_poly, cps_rat, f_optimal) -> None:
    """Figures 5-10 of Blanken et al. as PNG files in ``folder``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figures = {
        "fig5_reference": reference_figure(Ts),
        "fig6_cost": cost_figure(runs),
        "fig7_error": error_figure(runs, Ts),
        "fig8_cps": power_spectrum_figure(f_cps, cps_poly, cps_rat),
        "fig9_feedforward": feedforward_figure(runs, f_optimal, r, Ts),
        "fig10_ilc_vs_iv": ilc_vs_iv_figure(runs["rational"][0], ilc_costs),
    }
    for name, fig in figures.items():
        save_figure(fig, folder / f"{name}.png")
        plt.close(fig)


def reference_figure(Ts: float):
    """Fig. 5: position, velocity, acceleration, jerk and snap of the default move at Ts (s).

    Parameters
    ----------
    Ts : float
        Sample time (s).

    Returns
    -------
    matplotlib.figure.Figure
        Five panels against time (s), in m, m/s, m/s^2, m/s^3 and m/s^4.
    """
    import matplotlib.pyplot as plt

    move = default_move()
    t4, d = make4_rounded_together(move.p, move.v, move.a, move.j, move.d, Ts)  # the tasks' rule
    prof = profile(t4, d, Ts)
    fig, axes = plt.subplots(5, 1, figsize=(7, 8), sharex=True)
    tt = np.arange(prof["x"].size) * Ts
    for ax, key, unit in zip(axes, "xvajs", ("m", "m/s", "m/s²", "m/s³", "m/s⁴"), strict=True):
        ax.plot(tt, prof[key])
        ax.set_ylabel(f"{key} [{unit}]")
    axes[-1].set_xlabel("time [s]")
    return fig


def cost_figure(runs: dict):
    """Fig. 6: ||e||^2 per trial of IV with each basis.

    Parameters
    ----------
    runs : dict
        Basis name -> (costs per trial in m^2, observation and info of the last trial).

    Returns
    -------
    matplotlib.figure.Figure
        The cost (m^2, log scale) against trial.
    """
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for kind in runs:
        ax.semilogy(runs[kind][0], marker="o", label=f"IV {kind}")
    label_axes(ax, "trial", COST_LABEL)
    return fig


def error_figure(runs: dict, Ts: float):
    """Fig. 7: the error e (m) of the last trial with each basis.

    Parameters
    ----------
    runs : dict
        Basis name -> (costs per trial in m^2, observation and info of the last trial).
    Ts : float
        Sample time (s).

    Returns
    -------
    matplotlib.figure.Figure
        e (m) against time (s).
    """
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for kind in runs:
        e = runs[kind][1]["e"]
        ax.plot(np.arange(e.size) * Ts, e, label=f"{kind}")
    label_axes(ax, "time [s]", "e [m]", grid=False)
    return fig


def power_spectrum_figure(f_cps: np.ndarray, cps_poly: np.ndarray, cps_rat: np.ndarray):
    """Fig. 8: the cumulative power spectrum of e (m^2) over frequency (Hz), both bases.

    Parameters
    ----------
    f_cps : numpy.ndarray
        Frequencies (Hz) of :func:`cumulative_power_spectrum`.
    cps_poly : numpy.ndarray
        Cumulative energy of the polynomial basis' error (m^2), one per frequency.
    cps_rat : numpy.ndarray
        Cumulative energy of the rational basis' error (m^2), one per frequency.

    Returns
    -------
    matplotlib.figure.Figure
        Both curves on a logarithmic frequency axis, 180-220 Hz shaded.
    """
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    ax.semilogx(f_cps[1:], cps_poly[1:], label="polynomial")
    ax.semilogx(f_cps[1:], cps_rat[1:], label="rational")
    ax.axvspan(180, 220, color="0.9", label="180-220 Hz")
    label_axes(ax, "frequency [Hz]", "cumulative power of e [m²]", grid=False)
    return fig


def feedforward_figure(runs: dict, f_optimal: np.ndarray, r: np.ndarray, Ts: float):
    """Fig. 9: the feedforward f (N) of each basis and of IV-optimal, with zooms on pre- and post-actuation.

    Parameters
    ----------
    runs : dict
        Basis name -> (costs per trial in m^2, observation and info of the last trial; the info holds ``f``, N).
    f_optimal : numpy.ndarray
        Feedforward of IV-optimal rational (N), shape (N,).
    r : numpy.ndarray
        Position reference (m), shape (N,); its motion window is marked.
    Ts : float
        Sample time (s).

    Returns
    -------
    matplotlib.figure.Figure
        Three panels: the whole motion, before its start and after its end.
    """
    import matplotlib.pyplot as plt

    t = np.arange(r.size) * Ts
    start, end = motion_window(r)
    fig, axes = plt.subplots(3, 1, figsize=(7, 8))
    windows = [(max(start - padding_for(Ts, 0.03), 0), min(end + padding_for(Ts, 0.06), r.size - 1)),
               (max(start - padding_for(Ts, 0.06), 0), start + padding_for(Ts, 0.005)),
               (end - padding_for(Ts, 0.005), min(end + padding_for(Ts, 0.06), r.size - 1))]
    for ax, (lo, hi) in zip(axes, windows, strict=True):
        for kind in runs:
            ax.plot(t, runs[kind][2]["f"], label=f"IV {kind}")
        ax.plot(t, f_optimal, label="IV-optimal rational")
        for k in (start, end):
            ax.axvline(k * Ts, color="k", ls="--", lw=1)
        ax.set_xlim(lo * Ts, hi * Ts)
        ax.set_ylabel("f [N]")
    for ax in axes[1:]:
        ax.set_ylim(-3, 3)
    axes[0].set_title("feedforward; dashed: start and end of the motion")
    axes[1].set_title("zoom before the start: pre-actuation", fontsize=9)
    axes[2].set_title("zoom after the end: post-actuation", fontsize=9)
    axes[-1].set_xlabel("time [s]")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    return fig


def ilc_vs_iv_figure(iv_costs: np.ndarray, ilc_costs: np.ndarray):
    """Fig. 10: ||e||^2 per trial of rational IV (data only) and rational ILC (10 % model error).

    Parameters
    ----------
    iv_costs : numpy.ndarray
        Cost per trial of rational IV (m^2).
    ilc_costs : numpy.ndarray
        Cost per trial of rational ILC (m^2).

    Returns
    -------
    matplotlib.figure.Figure
        Both costs (m^2, log scale) against trial.
    """
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    ax.semilogy(iv_costs, marker="o", label="IV rational (data only)")
    ax.semilogy(ilc_costs, marker="s", label="ILC rational (10 % model error)")
    label_axes(ax, "trial", COST_LABEL)
    return fig
