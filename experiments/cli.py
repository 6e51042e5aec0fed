"""The `ratff` command: `ratff compare`, `ratff experiment NAME`, `ratff train-rl`."""

from __future__ import annotations

import argparse
import sys
import time

EXPERIMENTS = ("bolder", "blanken", "head-to-head", "noise", "robustness")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ratff", description="Iterative (rational) feedforward tuning benchmark.")
    sub = p.add_subparsers(dest="command", required=True)

    c = sub.add_parser("compare", help="head-to-head of the deterministic learners on the default stage",
                       description="Run every deterministic learner (lifted ILC, polynomial and rational ILC with "
                                   "a 10 % wrong model, extended FIR, IV with and without optimal=True) on the "
                                   "default wafer stage, then apply each learned theta to a task it never saw. "
                                   "Prints a table, writes CSVs and compare.png.")
    c.add_argument("--out", default="results/compare", help="output folder (default: %(default)s)")
    c.add_argument("--trials", type=_positive_int, default=10, help="trials per learner (default: %(default)s)")
    c.add_argument("--seed", type=int, default=0, help="seed of the noise (default: %(default)s)")
    c.add_argument("--noise", type=_non_negative_float, default=1e-8,
                   help="measurement noise std on y in metres (default: %(default)s)")
    c.add_argument("--no-progress", action="store_true", help="no progress bar")

    e = sub.add_parser("experiment", help="reproduce a paper's figures or run a study",
                       description="Experiments: bolder (Bolder et al. V), blanken (Blanken et al. VII), "
                                   "head-to-head (all learners incl. black-box/RL), noise (Monte Carlo).")
    e.add_argument("name", choices=EXPERIMENTS, help="which experiment")
    e.add_argument("--out", default=None, help="output folder (default: results/NAME)")
    e.add_argument("--quick", action="store_true", help="a smaller, faster version")
    e.add_argument("--resume", action="store_true", help="(sweeps) continue an interrupted run in --out")
    e.add_argument("--backend", default="loky", choices=("loky", "threading", "ray"),
                   help="(sweeps) joblib backend: local processes (default) or an existing Ray cluster")
    e.add_argument("--jobs", type=int, default=2, help="(sweeps) parallel workers (default: %(default)s)")
    e.add_argument("--no-progress", action="store_true", help="no progress bar")

    try:
        from learners import rl_train
    except ImportError:  # the RL extras are part of the core install; this only guards a broken torch
        rl_train = None
    if rl_train is not None:
        t = sub.add_parser("train-rl", help="train a stable-baselines3 agent on the default stage")
        rl_train.add_arguments(t)
    return p


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text}")
    return value


def _non_negative_float(text: str) -> float:
    value = float(text)
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"must be a non-negative number, got {text}")
    return value


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit code."""
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        if args.command == "compare":
            return _compare(args)
        if args.command == "experiment":
            return _experiment(args)
        if args.command == "train-rl":
            from learners import rl_train

            return rl_train.run(args)
    except (ValueError, OSError) as exc:
        print(f"ratff: error: {exc}", file=sys.stderr)
        return 2
    parser.error(f"unknown command {args.command}")
    return 2


def _compare(args) -> int:
    from .compare import run_compare, summary_table

    start = time.perf_counter()
    rows = run_compare(args.out, args.trials, args.seed, args.noise, progress=not args.no_progress)
    print(summary_table(rows))
    print(f"\ncosts in m^2; final_over_oracle: final cost / best cost of the learner's basis (true plant); "
          f"unseen: cost on a task never trained on / its feedback-only cost.\nwrote {args.out}/summary.csv, "
          f"{args.out}/compare.png ({time.perf_counter() - start:.0f} s)")
    return 0


def _experiment(args) -> int:
    import importlib

    module = importlib.import_module(f"experiments.{args.name.replace('-', '_')}")
    out = args.out or f"results/{args.name}"
    start = time.perf_counter()
    text = module.main(out=out, quick=args.quick, resume=args.resume, backend=args.backend, jobs=args.jobs,
                       progress=not args.no_progress)
    print(text)
    print(f"\nwrote {out} ({time.perf_counter() - start:.0f} s)")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
