"""Per-trial table of every learner in the iterative-tuning env.

    python -m experiments.iterative_table [--episodes 5] [--trials 10] [--basis rational] [--noise 1e-8]
                                          [--reference random] [--seed 0]

Each learner runs through ``learners.iterative.compare``: one loop (predict, step, observe) for all, the same
episodes (tasks, and stages once the random family exists) and noise streams for every learner, the agent
reset at each episode. Printed: per learner and trial, the median and worst measured cost over the episodes
as a ratio to the noise-free oracle of that episode's task (``learners.oracle``, evaluation only; noise
1e-8 m adds N sigma^2 = 2.4e-13 m^2 to a measured wafer-stage cost, under 1 % of the default oracle), and the
wall time. CMA-ES restarts at each task, so ten trials show its exploration only.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym

import learners
import ratff_gym  # registers the envs
from learners.blackbox import BlackBoxAgent
from learners.iterative import compare, per_trial_table
from ratff_gym.conditions import BASES, NOISE_STD, wrong_model

from .output import format_table


def ilc_model():
    """The ILC's plant model: the wafer stage with mass +10 %, stiffness -10 %, damping +10 %."""
    return wrong_model()


def main(argv: list[str] | None = None) -> int:
    """Run every learner through ``learners.iterative.compare`` and print the per-trial table (see the module doc).

    Parameters
    ----------
    argv : list of str, optional
        The command-line arguments (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        The exit status, 0.
    """
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--trials", type=int, default=10)
    parser.add_argument("--basis", choices=sorted(BASES), default="rational")
    parser.add_argument("--noise", type=float, default=NOISE_STD)
    parser.add_argument("--reference", choices=("default", "random"), default="random")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    kwargs = {"trials": args.trials, "basis": BASES[args.basis](), "noise_std": args.noise}
    if args.reference == "random":
        kwargs["reference"] = "random"

    def make_env():
        return gym.make(ratff_gym.ITERATIVE_ENV_ID, **kwargs)

    agents = {
        "IV": learners.IVFeedforward.for_env,
        "IV-optimal": lambda env: learners.IVFeedforward.for_env(env, optimal=True),
        "ILC (model 10 % off)": lambda env: learners.BasisILC.for_env(env, model=ilc_model()),
        "CMA-ES": lambda env: BlackBoxAgent.for_env(env, seed=args.seed),
    }
    start = time.perf_counter()
    results = compare(make_env, agents, episodes=args.episodes, seed=args.seed, oracle=True)
    rows = per_trial_table(results)
    columns = ("learner", "trial", "episodes", "median_vs_oracle", "worst_vs_oracle")
    print(format_table([{k: row[k] for k in columns} for row in rows], columns))
    print(f"{args.episodes} episodes of {args.trials} trials, {args.basis} basis, noise {args.noise} m, "
          f"reference {args.reference}: {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
