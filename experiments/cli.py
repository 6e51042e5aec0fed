"""The `ratff` command: `ratff compare`, `ratff experiment NAME`, `ratff train-rl`."""

from __future__ import annotations

import argparse
import sys
import time
import warnings

from learners.cli_types import folder, jobs, non_negative_float, positive_int, seed
from ratff_gym.conditions import NOISE_STD

from .sweep import BACKENDS

#: The experiments of ``ratff experiment NAME``: name -> one-line description (module experiments/NAME.py,
#: dashes as underscores, with ``main(out=, quick=, resume=, backend=, jobs=, progress=) -> str``).
#: One entry per line, in alphabetical order.
EXPERIMENTS = {
    "blanken": "Blanken et al. VII",
    "bolder": "Bolder et al. V",
    "head-to-head": "all learners incl. black-box/RL",
    "model-error": "ILC vs IV as the model error grows",
    "noise": "Monte Carlo over noise levels",
    "robustness": "every deterministic learner on random stages",
}


#: What ``ratff experiment --help`` says about the files it loads.
EXPERIMENT_SECURITY_NOTE = (
    "Security: head-to-head loads its SAC agent (the zip named by RATFF_RL_MODEL, or OUT/sac_seed*/model.zip "
    "of an earlier run, which it also resumes) with (cloud)pickle, which runs code of whoever wrote it: use "
    "only models and folders you trust. Result lines (--resume) are JSON and run no code."
)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ratff", description="Iterative (rational) feedforward tuning benchmark.")
    sub = p.add_subparsers(dest="command", required=True)

    c = sub.add_parser("compare", help="head-to-head of the deterministic learners on the default stage",
                       description="Run every deterministic learner (lifted ILC, polynomial and rational ILC with "
                                   "a 10 % wrong model, extended FIR, IV with and without optimal=True) on the "
                                   "default wafer stage, then apply each learned theta to a task it never saw. "
                                   "Prints a table, writes CSVs and compare.png.")
    c.add_argument("--out", type=folder, default="results/compare", help="output folder (default: %(default)s)")
    c.add_argument("--trials", type=positive_int, default=10, help="trials per learner (default: %(default)s)")
    c.add_argument("--seed", type=seed, default=0, help="seed of the noise (default: %(default)s)")
    c.add_argument("--noise", type=non_negative_float, default=NOISE_STD,
                   help="measurement noise std on y in metres (default: %(default)s)")
    c.add_argument("--no-progress", action="store_true", help="no progress bar")

    e = sub.add_parser("experiment", help="reproduce a paper's figures or run a study", epilog=EXPERIMENT_SECURITY_NOTE,
                       description="Experiments: " + ", ".join(f"{k} ({v})" for k, v in EXPERIMENTS.items())
                                   + ". Sweeps stream each finished cell to OUT/cells/results.jsonl; they refuse "
                                   "a folder that already holds results unless --resume or --overwrite is given, "
                                   "and a second sweep into the same folder while one runs.")
    e.add_argument("name", choices=sorted(EXPERIMENTS), help="which experiment")
    e.add_argument("--out", type=folder, default=None, help="output folder (default: results/NAME)")
    e.add_argument("--quick", action="store_true", help="a smaller, faster version")
    e.add_argument("--resume", action="store_true", help="(sweeps) continue an interrupted run in --out")
    e.add_argument("--overwrite", action="store_true",
                   help="(sweeps) replace the results already in --out (without it such a folder is refused)")
    e.add_argument("--backend", default="loky", choices=BACKENDS,
                   help="(sweeps) loky: local processes (default); threading; ray: Ray tasks, on a private "
                        "local instance or, with --address, on a running cluster")
    e.add_argument("--address", default=None,
                   help="(sweeps, --backend ray) the Ray cluster to join: 'auto' or HOST:PORT of a head started "
                        "with `ray start --head` (default: start a local Ray for this sweep)")
    e.add_argument("--jobs", type=jobs, default=2,
                   help="(sweeps) cells run at once: worker processes, or Ray tasks in flight; -1 = one per CPU "
                        "(default: %(default)s)")
    e.add_argument("--no-progress", action="store_true", help="no progress bar")

    try:
        from learners import rl_cli
    except ImportError:  # the RL extras are part of the core install; this only guards a broken torch
        rl_cli = None
    if rl_cli is not None:
        t = sub.add_parser("train-rl", help="train a stable-baselines3 agent on the default stage",
                           description=rl_cli.DESCRIPTION, epilog=rl_cli.SECURITY_NOTE)
        rl_cli.add_arguments(t)
    return p



def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``ratff`` command line; returns the exit code.

    Parameters
    ----------
    argv : list of str, optional
        The command-line arguments (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        0 on success, 2 when a command fails with ValueError or OSError (the message goes to stderr).
    """
    parser = _parser()
    args = parser.parse_args(argv)
    previous, warnings.formatwarning = warnings.formatwarning, _one_line_warning
    try:
        if args.command == "compare":
            return _compare(args)
        if args.command == "experiment":
            return _experiment(args)
        if args.command == "train-rl":
            from learners import rl_cli

            return rl_cli.run(args)
    except (ValueError, OSError) as exc:
        print(f"ratff: error: {exc}", file=sys.stderr)
        return 2
    finally:
        warnings.formatwarning = previous
    parser.error(f"unknown command {args.command}")
    return 2


def _one_line_warning(message, category, filename, lineno, line=None) -> str:
    return f"ratff: warning: {message}\n"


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

    from .sweep import check_jobs, sweep_settings

    check_jobs(args.jobs, args.backend)
    if args.address is not None and args.backend != "ray":
        raise ValueError("--address joins a Ray cluster; add --backend ray")
    if args.resume and args.overwrite:
        raise ValueError("give --resume (continue the run in --out) or --overwrite (replace it), not both")
    module = importlib.import_module(f"experiments.{args.name.replace('-', '_')}")
    out = args.out or f"results/{args.name}"
    start = time.perf_counter()
    with sweep_settings(overwrite=args.overwrite, address=args.address):
        text = module.main(out=out, quick=args.quick, resume=args.resume, backend=args.backend, jobs=args.jobs,
                           progress=not args.no_progress)
    print(text)
    print(f"\nwrote {out} ({time.perf_counter() - start:.0f} s)")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
