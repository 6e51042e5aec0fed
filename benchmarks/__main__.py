"""``python -m benchmarks [--quick] [--out DIR]``: run the benchmarks, print the tables, write the files."""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import sys

from .machine import machine_info
from .report import report_markdown, write_results
from .suite import CASES, FULL, QUICK, run


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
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
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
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

    rows = run(config, progress=not args.no_progress, on_row=save)
    info["load_average_at_end"] = machine_info()["load_average_at_start"]
    paths = write_results(args.out, rows, info, command)
    print(report_markdown(rows, info, command))
    print(f"written: {', '.join(str(p) for p in paths.values())}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
