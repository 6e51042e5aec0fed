"""The ``ratff train-rl`` command: its options, their checks, and the run with one-line errors."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from .cli_types import folder, non_negative_float, positive_int, seed
from .rl_algos import TRAINABLE
from .rl_config import DEFAULT_ENV_ID, ENV_ALIASES, parse_override
from .rl_io import read_csv
from .rl_train import train

__all__ = ["DESCRIPTION", "SECURITY_NOTE", "add_arguments", "default_args", "run"]

DESCRIPTION = ("Train a stable-baselines3 agent (SAC, TD3, PPO) on the feedforward env (--env trial, one trial per "
               "episode) or the iterative-tuning env (--env iterative: ten trials per task, a new random stage per "
               "task, the policy steps theta from the last trial's error); one env step is one trial. Writes "
               "trials.csv, eval.csv, checkpoints/, model.zip, best_model.zip, tb/ and run.json "
               "into --out (a second run into the same --out is refused while one runs).")
SECURITY_NOTE = ("Security: --resume loads the checkpoint (SB3 zip and replay buffer) with (cloud)pickle, which "
                 "runs code of whoever wrote it: resume only runs you trust. --env module:Env imports the "
                 "Python module 'module' (Gymnasium's convention), which runs its code.")


def _override(text: str) -> tuple[str, Any]:
    try:
        return parse_override(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``ratff train-rl``.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The parser that receives the options.
    """
    parser.add_argument("--algo", choices=TRAINABLE, default="sac", help="SB3 algorithm (default: sac)")
    parser.add_argument("--trials", type=positive_int, default=None,
                        help="total training trials (env steps), counting those before a --resume "
                             "(default: n_timesteps of the YAML entry)")
    parser.add_argument("--seed", type=seed, default=0, help="random seed (default: 0)")
    parser.add_argument("--n-envs", type=positive_int, default=None,
                        help="parallel envs (SB3 vec env; default 1)")
    parser.add_argument("--out", type=folder, required=True,
                        help="output folder (CSV, checkpoints, TensorBoard logs)")
    parser.add_argument("--resume", action="store_true",
                        help="continue from the newest complete checkpoint in --out (loads it with pickle: "
                             "only resume runs you trust)")
    parser.add_argument("--env", default=DEFAULT_ENV_ID,
                        help=f"'trial' (the one-trial env, {DEFAULT_ENV_ID}: the default), 'iterative' "
                             f"({ENV_ALIASES['iterative']} over the random stage family, training plant seeds "
                             "0-99999) or a Gymnasium env id; 'module:Env-v0' imports module")
    parser.add_argument("--noise-std", type=non_negative_float, default=None, help="measurement noise of the env (m)")
    parser.add_argument("--random-tasks", action="store_true", help="a new random reference every trial")
    parser.add_argument("--config", default=None, help="hyperparameter YAML (default: the packaged one)")
    parser.add_argument("--hyperparam", "-p", action="append", type=_override, default=[], metavar="KEY=VALUE",
                        help="override a hyperparameter (YAML value), e.g. -p learning_rate=1e-3")
    parser.add_argument("--checkpoint-every", type=positive_int, default=2000, help="trials between checkpoints")
    parser.add_argument("--eval-every", type=positive_int, default=500, help="trials between evaluations")
    parser.add_argument("--eval-episodes", type=positive_int, default=1, help="trials per evaluation")
    parser.add_argument("--vec-env", choices=("dummy", "subproc"), default="dummy", help="SB3 vec env class")
    parser.add_argument("--torch-threads", type=positive_int, default=1, help="torch CPU threads (default: 1)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--no-tensorboard", action="store_true", help="no TensorBoard logs")
    parser.add_argument("--verbose", type=int, default=0, help="SB3 verbosity")


def default_args(**overrides) -> argparse.Namespace:
    """The ``train-rl`` options with their defaults, updated with ``overrides`` (option names with
    underscores, e.g. ``default_args(algo="sac", trials=3000, seed=1, out="runs/sac", resume=True)``), for
    calling :func:`run` from code. ``out`` is required.

    Parameters
    ----------
    **overrides
        Option values by name (underscores); ``out`` is required.

    Returns
    -------
    argparse.Namespace
        The options.

    Raises
    ------
    TypeError
        If an override is not a ``train-rl`` option.
    ValueError
        If ``out`` is missing.
    """
    parser = argparse.ArgumentParser(add_help=False)
    add_arguments(parser)
    args = parser.parse_args(["--out", "-"])  # --out is required on the command line; here it comes below
    args.out = None
    unknown = set(overrides) - set(vars(args))
    if unknown:
        raise TypeError(f"unknown train-rl options {sorted(unknown)}")
    vars(args).update(overrides)
    if not args.out:
        raise ValueError("default_args needs out=... (the output folder)")
    return args


def run(args: argparse.Namespace) -> int:
    """Run ``ratff train-rl``; returns the exit status (0 done, 1 error, 130 interrupted).

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options (see :func:`add_arguments`).

    Returns
    -------
    int
        The exit status.
    """
    env_kwargs: dict[str, Any] = {}
    if args.noise_std is not None:
        env_kwargs["noise_std"] = args.noise_std
    if args.random_tasks:
        env_kwargs["reference"] = "random"
    try:
        result = train(args.algo, args.trials, args.out, seed=args.seed, n_envs=args.n_envs, resume=args.resume,
                       env_id=args.env, env_kwargs=env_kwargs, config=args.config, overrides=dict(args.hyperparam),
                       checkpoint_every=args.checkpoint_every, eval_every=args.eval_every,
                       eval_episodes=args.eval_episodes, progress=not args.no_progress, vec_env=args.vec_env,
                       tensorboard=not args.no_tensorboard, verbose=args.verbose,
                       torch_threads=args.torch_threads)
    except (ValueError, OSError) as exc:
        print(f"ratff train-rl: error: {exc}", file=sys.stderr)
        return 1
    rows = read_csv(result.eval_csv)
    if result.interrupted:
        print(f"interrupted after {result.trials} trials; checkpoint saved in {result.out / 'checkpoints'} "
              "(continue with --resume)", file=sys.stderr)
        return 130
    summary = f"{args.algo}: {result.trials} trials in {result.wall_s:.0f} s"
    if rows:
        summary += f"; deterministic policy: cost {rows[-1]['cost']:.3g} m^2 " \
                   f"(normalised {rows[-1]['normalized_cost']:.3g})"
    print(summary)
    print(f"model: {result.out / 'model.zip'}; trials: {result.trials_csv}; eval: {result.eval_csv}")
    return 0
