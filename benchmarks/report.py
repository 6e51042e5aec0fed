"""Tables, the issue's targets, and the files a run writes."""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

from ratff_gym.files import atomic_write_text

from .suite import COLUMNS, select


def fmt_time(s) -> str:
    """A duration for a table: whole us below 1 ms, else ms or s to 3 significant digits; "-" for None or NaN.

    Parameters
    ----------
    s : float or None
        Duration (s).

    Returns
    -------
    str
    """
    if s is None or (isinstance(s, float) and math.isnan(s)):
        return "-"
    if s < 1e-3:
        return f"{s * 1e6:.0f} us"
    if s < 1.0:
        return f"{s * 1e3:.3g} ms"
    return f"{s:.3g} s"


def fmt_num(x, digits: int = 3, suffix: str = "") -> str:
    """A number for a table to ``digits`` significant digits with ``suffix``; "-" for None or NaN.

    Parameters
    ----------
    x : float or None
        The number.
    digits : int
        Significant digits.
    suffix : str
        Appended text (e.g. "x").

    Returns
    -------
    str
    """
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    return f"{x:.{digits}g}{suffix}"


def fmt_n(N: int) -> str:
    """A trial length with thousands separators ("100,000").

    Parameters
    ----------
    N : int
        Trial length (samples).

    Returns
    -------
    str
    """
    return f"{N:,}"


def markdown_table(headers: list[str], rows: list[list[str]], align: str | None = None) -> str:
    """A GitHub markdown table, columns padded so that it also reads as plain text.

    Parameters
    ----------
    headers : list of str
        Column titles.
    rows : list of list of str
        The cells, one list per row.
    align : str or None
        One letter per column, 'l' or 'r' (default: first column left, the rest right).

    Returns
    -------
    str
    """
    align = align or "l" + "r" * (len(headers) - 1)
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(headers)]

    def line(cells):
        padded = [c.ljust(w) if a == "l" else c.rjust(w) for c, w, a in zip(cells, widths, align, strict=True)]
        return "| " + " | ".join(padded) + " |"

    rule = "|" + "|".join(("-" * (w + 1) + ":") if a == "r" else (":" + "-" * (w + 1))
                          for w, a in zip(widths, align, strict=True)) + "|"
    return "\n".join([line(headers), rule, *(line(r) for r in rows)])


def speed_table(rows: list[dict]) -> str:
    """Cases against their references (everything but the vector env), as a markdown table.

    Parameters
    ----------
    rows : list of dict
        Rows of ``benchmarks.suite.run``.

    Returns
    -------
    str
    """
    headers = ["case", "basis", "N", "ours", "reference", "ref. time", "speed-up", "ours MB", "ref. MB", "iters",
               "check"]
    body = []
    for r in rows:
        if r["case"] == "vector env":
            continue
        if r["ref_s"] is None:
            est = ""
            if r.get("ref_est_gb") is not None:
                est = f" (needs ~{r['ref_est_gb']:.3g} GB, ~{fmt_time(r['ref_est_s'])})"
            ref_time, ref_mb = "not run" + est, "-"
        else:
            ref_time, ref_mb = fmt_time(r["ref_s"]), fmt_num(r["ref_mb"])
        body.append([r["case"], r["basis"], fmt_n(r["N"]), fmt_time(r["ours_s"]), _short_ref(r["reference"]),
                     ref_time, fmt_num(r["speedup"], suffix="x"), fmt_num(r["ours_mb"]), ref_mb,
                     "" if r["iterations"] is None else str(r["iterations"]), fmt_num(r["check"], 2)])
    return markdown_table(headers, body, "lllrlrrrrrr")


def _short_ref(name: str) -> str:
    return {"control.forced_response": "forced_response", "lifted Xi products": "lifted",
            "lifted N x N matrices": "lifted"}.get(name, name)


def vector_table(rows: list[dict]) -> str:
    """The vector env rows as a markdown table: a batched step against sequential steps, in trials/s.

    Parameters
    ----------
    rows : list of dict
        Rows of ``benchmarks.suite.run`` (those of other cases are skipped).

    Returns
    -------
    str
    """
    headers = ["basis", "N", "batch", "batched step", "trials/s", "sequential trials/s", "ratio", "step MB"]
    body = [[r["basis"], fmt_n(r["N"]), str(r["batch"]), fmt_time(r["ours_s"]), fmt_num(r["trials_per_s"], 4),
             fmt_num(r["ref_trials_per_s"], 4), fmt_num(r["speedup"], suffix="x"), fmt_num(r["ours_mb"])]
            for r in rows if r["case"] == "vector env"]
    return markdown_table(headers, body, "lrrrrrrr")


def _one(rows, **match) -> dict | None:
    found = select(rows, **match)
    return found[0] if found else None


def targets(rows: list[dict]) -> list[dict]:
    """The issue's targets: each with what was measured and whether it holds (None: not measured).

    Parameters
    ----------
    rows : list of dict
        Rows of ``benchmarks.suite.run``.

    Returns
    -------
    list of dict
        With ``target`` (str), ``measured`` (str) and ``holds`` (bool or None).
    """
    out = []

    def add(target, measured, holds):
        out.append({"target": target, "measured": measured, "holds": holds})

    t = _one(rows, case="trial", basis="rational", N=10_000)
    add("trial (env step, rational basis) >= 100x faster than forced_response at N = 10,000",
        "n/a" if t is None else f"{t['speedup']:.0f}x ({fmt_time(t['ours_s'])} vs {fmt_time(t['ref_s'])})",
        None if t is None else t["speedup"] >= 100)
    t = _one(rows, case="IV update", basis="rational", N=4_000)
    ok = t is not None and t["speedup"] is not None
    add("rational IV update >= 100x faster than the lifted form at N = 4,000",
        "n/a" if not ok else f"{t['speedup']:.0f}x ({fmt_time(t['ours_s'])} vs {fmt_time(t['ref_s'])})",
        None if not ok else t["speedup"] >= 100)
    big = _one(rows, case="IV update", basis="rational", N=100_000)
    add("rational IV update at N = 100,000 about a second or less (<= 1.2 s)",
        "n/a" if big is None else f"{fmt_time(big['ours_s'])} ({big['iterations']} inner iterations)",
        None if big is None else big["ours_s"] <= 1.2)
    mid = _one(rows, case="IV update", basis="rational", N=10_000)
    if big is None or mid is None:
        add("rational IV update time grows at most 12x from N = 10,000 to 100,000", "n/a", None)
    else:
        growth = big["ours_s"] / mid["ours_s"]
        per_iter = growth * mid["iterations"] / big["iterations"]
        add("rational IV update time grows at most 12x from N = 10,000 to 100,000",
            f"{growth:.1f}x ({mid['iterations']} -> {big['iterations']} inner iterations; {per_iter:.1f}x per "
            "iteration)", growth <= 12)
    for kind in ("polynomial", "rational"):
        found = select(rows, case="vector env", basis=kind, batch=256)
        add(f"vector env ({kind}) at batch 256 >= 10x the trials/s of sequential steps",
            "n/a" if not found else ", ".join(f"{r['speedup']:.1f}x at N = {fmt_n(r['N'])}" for r in found),
            None if not found else all(r["speedup"] >= 10 for r in found))
    return out


def targets_table(items: list[dict]) -> str:
    """The targets as a markdown table.

    Parameters
    ----------
    items : list of dict
        As :func:`targets` returns them.

    Returns
    -------
    str
    """
    mark = {True: "yes", False: "no", None: "n/a"}
    return markdown_table(["target", "measured", "holds"],
                          [[t["target"], t["measured"], mark[t["holds"]]] for t in items], "llr")


def machine_lines(info: dict) -> str:
    """The machine description as a markdown list, one "- key: value" line per entry.

    Parameters
    ----------
    info : dict
        As ``benchmarks.machine.machine_info`` returns it.

    Returns
    -------
    str
    """
    return "\n".join(f"- {k}: {v}" for k, v in info.items())


def report_markdown(rows: list[dict], info: dict, command: str, limit_rows: list[dict] | None = None) -> str:
    """The whole report (results.md): command, machine, tables of the cases and targets, and the limits.

    Parameters
    ----------
    rows : list of dict
        Rows of ``benchmarks.suite.run`` (may be empty).
    info : dict
        The machine description.
    command : str
        The command line that made the run.
    limit_rows : list of dict or None
        Rows of ``benchmarks.limits.Limits.run``, or None.

    Returns
    -------
    str
    """
    parts = ["# ratff_gym benchmarks", f"Command: `{command}`", "## Machine\n\n" + machine_lines(info)]
    if rows:
        parts += ["## Against the references\n\n" + speed_table(rows),
                  "## Vector env throughput\n\n" + vector_table(rows),
                  "## Targets\n\n" + targets_table(targets(rows))]
    if limit_rows:
        from .limits import limits_table

        parts.append("## Near the machine's limit (issue 12)\n\n" + limits_table(limit_rows))
    return "\n\n".join(parts) + "\n"


def csv_text(rows: list[dict], columns: list[str] = COLUMNS) -> str:
    """Rows as CSV text, header first; None is written as an empty cell.

    Parameters
    ----------
    rows : list of dict
        The rows.
    columns : list of str
        The columns, in order.

    Returns
    -------
    str
    """
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    for r in rows:
        writer.writerow({k: ("" if r.get(k) is None else r[k]) for k in columns})
    return buf.getvalue()


def write_results(out: str | Path, rows: list[dict], info: dict, command: str,
                  limit_rows: list[dict] | None = None) -> dict[str, Path]:
    """results.csv, machine.json and results.md in ``out`` (created if needed; each written atomically),
    and limits.csv when the scaling limits ran.

    Parameters
    ----------
    out : str or pathlib.Path
        The folder.
    rows : list of dict
        Rows of ``benchmarks.suite.run``.
    info : dict
        The machine description.
    command : str
        The command line that made the run.
    limit_rows : list of dict or None
        Rows of ``benchmarks.limits.Limits.run``, or None.

    Returns
    -------
    dict of str to pathlib.Path
        The files written, by key: "csv", "machine", "markdown", and "limits" when there are limit rows.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"csv": out / "results.csv", "machine": out / "machine.json", "markdown": out / "results.md"}
    atomic_write_text(paths["csv"], csv_text(rows))
    atomic_write_text(paths["machine"], json.dumps(info, indent=2) + "\n")
    atomic_write_text(paths["markdown"], report_markdown(rows, info, command, limit_rows))
    if limit_rows:
        from .limits import COLUMNS as LIMIT_COLUMNS

        paths["limits"] = out / "limits.csv"
        atomic_write_text(paths["limits"], csv_text(limit_rows, LIMIT_COLUMNS))
    return paths
