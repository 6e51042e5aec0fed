"""Writing results: CSV tables, JSON, figures (all atomically, through :mod:`ratff_gym.files`), printed tables."""

from __future__ import annotations

import csv
import json
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ratff_gym.files import atomic_path, atomic_write_text

__all__ = ["atomic_write_text", "format_table", "label_axes", "out_dir", "save_figure", "write_csv", "write_json"]


def out_dir(path: str | os.PathLike) -> Path:
    """Create (if needed) and return an output folder.

    Parameters
    ----------
    path : str or os.PathLike
        The folder.

    Returns
    -------
    pathlib.Path
        The folder.
    """
    p = Path(path)
    p.mkdir(parents=True, exist_ok=True)
    return p


def write_csv(path: str | os.PathLike, rows: Sequence[dict], columns: Sequence[str] | None = None) -> None:
    """Write dict rows as CSV atomically; arrays become space-separated numbers.

    Parameters
    ----------
    path : str or os.PathLike
        The CSV file.
    rows : sequence of dict
        One dict per row.
    columns : sequence of str, optional
        The columns, in order (default: the union of the rows' keys in first-seen order); other keys are
        left out.
    """
    if columns is None:
        columns = []
        for row in rows:
            columns.extend(k for k in row if k not in columns)
    import io

    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(columns), extrasaction="ignore")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: _plain(v) for k, v in row.items()})
    atomic_write_text(path, buf.getvalue())


def write_json(path: str | os.PathLike, data) -> None:
    """Write JSON atomically (numpy values as plain numbers, arrays as strings of numbers).

    Parameters
    ----------
    path : str or os.PathLike
        The JSON file.
    data : Any
        What ``json.dumps`` writes.
    """
    atomic_write_text(path, json.dumps(data, indent=2, default=_plain))


def save_figure(fig, path: str | os.PathLike, dpi: int = 120) -> None:
    """Save a matplotlib figure atomically.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure (left open).
    path : str or os.PathLike
        The image file; its extension chooses the format.
    dpi : int
        Resolution (dots per inch).
    """
    path = Path(path)
    with atomic_path(path, suffix=path.suffix) as tmp:  # the suffix tells matplotlib the format
        fig.savefig(tmp, dpi=dpi, bbox_inches="tight")


def label_axes(ax, xlabel: str, ylabel: str, grid: bool = True) -> None:
    """Label a matplotlib axes, show its legend and (``grid``) a light grid on major and minor ticks.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        The axes.
    xlabel, ylabel : str
        Axis labels, with units.
    grid : bool
        Whether to draw the grid.
    """
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend()
    if grid:
        ax.grid(True, which="both", alpha=0.3)


def _plain(v):
    """A CSV/JSON-ready value: an array as space-separated numbers (6 significant digits), a numpy
    scalar as its Python value, anything else unchanged."""
    if isinstance(v, np.ndarray):
        return " ".join(f"{x:.6g}" for x in v.ravel())
    if isinstance(v, np.generic):
        return v.item()
    return v


def format_table(rows: Sequence[dict], columns: Sequence[str], formats: dict[str, str] | None = None) -> str:
    """A plain-text table (markdown pipe style) of the given columns.

    Parameters
    ----------
    rows : sequence of dict
        One dict per row (a missing key gives an empty cell).
    columns : sequence of str
        The columns, in order.
    formats : dict, optional
        Format spec per column for float values (default for floats: ``.3g``).

    Returns
    -------
    str
        The table, one line per row after the header and separator.
    """
    formats = formats or {}

    def cell(row, c):
        v = row.get(c, "")
        if isinstance(v, float) and c in formats:
            return format(v, formats[c])
        if isinstance(v, float):
            return f"{v:.3g}"
        return str(v)

    body = [[cell(r, c) for c in columns] for r in rows]
    widths = [max(len(c), *(len(b[i]) for b in body)) if body else len(c) for i, c in enumerate(columns)]
    line = "| " + " | ".join(c.ljust(w) for c, w in zip(columns, widths, strict=True)) + " |"
    sep = "|" + "|".join("-" * (w + 2) for w in widths) + "|"
    rows_txt = ["| " + " | ".join(b[i].ljust(w) for i, w in enumerate(widths)) + " |" for b in body]
    return "\n".join([line, sep, *rows_txt])
