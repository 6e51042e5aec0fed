"""``python -m benchmarks [--quick] [--out DIR]``: run the benchmarks, print the tables, write the files."""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import sys
from pathlib import Path

from .limits import FULL_LIMITS, LIMIT_CASES, QUICK_LIMITS, Limits
from .machine import machine_info
from .report import report_markdown, write_results
from .suite import CASES, FULL, QUICK, run


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line of ``python -m benchmarks``, parsed and checked.

    Parameters
    ----------
    argv : list of str or None
        The arguments after the program name; None reads ``sys.argv[1:]``.

    Returns
    -------
    argparse.Namespace
        ``quick``, ``out`` (folder), ``sizes`` (trial lengths N, samples), ``cases``, ``repeats``,
        ``no_progress``, ``reference`` (a tree's path or None), ``limits`` ("yes", "no" or "only") and
        ``limits_cases`` (names of ``LIMIT_CASES`` or None: all).

    Raises
    ------
    SystemExit
        (from ``argparse``) on a bad argument, and when ``--reference`` holds no ``ratff_gym`` package.
    """
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks",
        description="Linear-time trials and learner updates of ratff_gym against control.forced_response, "
                    "the lifted N x N formulation and sequential env steps.")
    parser.add_argument("--quick", action="store_true",
                        help=f"small trials only (N = {', '.join(map(str, QUICK.sizes))}), one repeat: a smoke test")
    parser.add_argument("--out", default="results/benchmarks",
                        help="folder for results.csv, results.md and machine.json (default: %(default)s)")
    parser.add_argument("--sizes", type=int, nargs="+", help="trial lengths N (default: 1000 4000 10000 100000)")
    parser.add_argument("--cases", nargs="+", choices=CASES, help="run only these cases (default: all)")
    parser.add_argument("--repeats", type=int, help="timed calls per measurement; the best counts")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--reference", type=Path,
                        help="a tree of another version of the project (e.g. made by "
                             "`git worktree add /tmp/ratff-ref e69e9ad`) to measure the issue-12 ratios against "
                             "in the same run; without it the issue's figures are quoted")
    parser.add_argument("--limits", choices=("yes", "no", "only"), default="yes",
                        help="run the issue-12 targets (trial kernel, vector env, BLAS load, import, JIT): "
                             "yes (default), no, or only them")
    parser.add_argument("--limits-cases", nargs="+", choices=LIMIT_CASES, metavar="CASE",
                        help="run only these issue-12 cases (default: all): " + ", ".join(LIMIT_CASES) +
                             " (vector: batch 256 at N = 2433 and at N = 1e5)")
    args = parser.parse_args(argv)
    if args.reference is not None and not (args.reference / "ratff_gym" / "__init__.py").is_file():
        parser.error(f"--reference {args.reference}: no ratff_gym package there")
    return args


def main(argv: list[str] | None = None) -> int:
    """Run the benchmarks the command line asks for, print the report and write its files.

    Results are written after every case (an interrupted run keeps what it measured) and once more at
    the end with the issue-12 limits.

    Parameters
    ----------
    argv : list of str or None
        The arguments after the program name (see :func:`parse_args`); None reads ``sys.argv[1:]``.

    Returns
    -------
    int
        The exit status, 0.
    """
    args = parse_args(argv)
    config = QUICK if args.quick else FULL
    changes = {}
    if args.sizes:
        changes["sizes"] = tuple(sorted(set(args.sizes)))
    if args.cases:
        changes["cases"] = tuple(c for c in CASES if c in args.cases)
    if args.repeats:
        changes["repeats"] = args.repeats
    config = dataclasses.replace(config, **changes)
    command = "python -m benchmarks" + (" " + shlex.join(argv if argv is not None else sys.argv[1:])).rstrip()
    info = machine_info()

    def save(rows):  # partial results after every case, so an interrupted run keeps what it measured
        write_results(args.out, rows, info, command)

    rows = [] if args.limits == "only" else run(config, progress=not args.no_progress, on_row=save)
    limit_rows = []
    if args.limits != "no":
        limits_config = dataclasses.replace(QUICK_LIMITS if args.quick else FULL_LIMITS,
                                            reference=args.reference.resolve() if args.reference else None,
                                            cases=tuple(args.limits_cases or LIMIT_CASES))
        limit_rows = Limits(limits_config, log=(lambda *_: None) if args.no_progress else print).run()
    info["load_average_at_end"] = machine_info()["load_average_at_start"]
    paths = write_results(args.out, rows, info, command, limit_rows)
    print(report_markdown(rows, info, command, limit_rows))
    print(f"written: {', '.join(str(p) for p in paths.values())}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
