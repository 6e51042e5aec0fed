"""Matplotlib drawing of one trial: reference and output, error, feedforward."""

from __future__ import annotations

import numpy as np


def draw_trial(fig, last: dict | None, r: np.ndarray, Ts: float, mode: str):
    """Draw r and y, e, and f of the last trial (or only r before any trial) into ``fig`` (created
    when None; an off-screen Agg figure for 'rgb_array'). Returns the figure.

    Parameters
    ----------
    fig : matplotlib.figure.Figure or None
        Figure to draw into; None creates one.
    last : dict or None
        The last trial's "e", "y" (m) and "f" (N) arrays; None before any trial.
    r : numpy.ndarray
        Reference (m), shape (N,).
    Ts : float
        Sample time (s), for the time axis.
    mode : str
        Render mode, "human" or "rgb_array".

    Returns
    -------
    matplotlib.figure.Figure
        The figure drawn into.
    """
    if fig is None:
        if mode == "rgb_array":
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            fig = Figure(figsize=(7, 6), dpi=80)
            FigureCanvasAgg(fig)
        else:
            import matplotlib.pyplot as plt

            fig = plt.figure(figsize=(7, 6))
    fig.clf()
    t = np.arange(r.size) * Ts
    axes = fig.subplots(3, 1, sharex=True)
    axes[0].plot(t, r, "k--", lw=1, label="r")
    if last is not None:
        axes[0].plot(t, last["y"], lw=1, label="y")
        axes[1].plot(t, last["e"], lw=1)
        axes[2].plot(t, last["f"], lw=1)
    axes[0].set_ylabel("position [m]")
    axes[0].legend(loc="lower right")
    axes[1].set_ylabel("error e [m]")
    axes[2].set_ylabel("feedforward f [N]")
    axes[2].set_xlabel("time [s]")
    fig.tight_layout()
    if mode == "human":
        import matplotlib.pyplot as plt

        plt.pause(0.001)
    return fig


def figure_to_array(fig) -> np.ndarray:
    """RGB uint8 image (H, W, 3) of a figure.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        Figure with a canvas.

    Returns
    -------
    numpy.ndarray
        The image, uint8, shape (H, W, 3).
    """
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
