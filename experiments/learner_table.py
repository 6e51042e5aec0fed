"""The learners' table: cost per trial (0-5 and 10) relative to the oracle of the basis, and the wall
time of one update at N = 1e4 and 1e5 samples.

    python -m experiments.learner_table [--out results/learner_table] [--quick]
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import learners
import ratff_gym
from ratff_gym import ENV_ID
from ratff_gym.conditions import NOISE_STD, wrong_model
from ratff_gym.env import FlexibleStageEnv
from ratff_gym.references import default_move, fourth_order_reference

from .compare import oracles
from .lineup import deterministic_lineup
from .output import format_table, out_dir, write_csv

SHOWN = (0, 1, 2, 3, 4, 5, 10)


def long_reference(N: int) -> np.ndarray:
    """The default move padded with its final value to N samples.

    Parameters
    ----------
    N : int
        Number of samples; the reference is cut to N if the move (with 500 samples before it) is longer.

    Returns
    -------
    numpy.ndarray
        The position reference (m), shape (N,), at the wafer stage's sample time.
    """
    r = fourth_order_reference(default_move(), ratff_gym.plants.WAFER_TS, pre=500)
    return np.concatenate([r, np.full(max(N - r.size, 0), r[-1])])[:N]


def update_time(spec, N: int) -> float:
    """Wall time (s) of one update after a feedback-only trial and of one after a learned trial.

    Parameters
    ----------
    spec : experiments.lineup.LearnerSpec
        The learner and its basis.
    N : int
        Trial length (samples) of the reference (:func:`long_reference`).

    Returns
    -------
    float
        The median of the first two update times (s), i.e. their mean.
    """
    basis = spec.basis()
    env = FlexibleStageEnv(reference=long_reference(N), basis=basis, noise_std=NOISE_STD)
    agent = spec.make(env)
    times = []
    for rec in learners.run(env, agent, 3, seed=0):
        times.append(rec["update_s"])
    return float(np.median(times[:2]))


def main(argv: list[str] | None = None) -> int:
    """Build the learners' table (see the module doc), write learner_table.csv and print it.

    Parameters
    ----------
    argv : list of str, optional
        The command-line arguments (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        The exit status, 0.
    """
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default="results/learner_table")
    parser.add_argument("--quick", action="store_true", help="skip N = 1e5")
    args = parser.parse_args(argv)
    folder = out_dir(args.out)
    best = oracles(NOISE_STD)
    rows = []
    for spec in deterministic_lineup(wrong_model()):
        env = gym.make(ENV_ID, basis=spec.basis(), noise_std=NOISE_STD)
        recs = learners.run(env, spec.make(env), 11, seed=1)
        ref = best.get(spec.kind, np.nan)
        row = {"learner": spec.name}
        for k in SHOWN:
            row[f"t{k}"] = recs[k]["cost"] / ref if np.isfinite(ref) else recs[k]["normalized_cost"]
        for N in (10_000,) if args.quick else (10_000, 100_000):
            start = time.perf_counter()
            row[f"update_s_N{N}"] = update_time(spec, N)
            row[f"wall_s_N{N}"] = time.perf_counter() - start
        rows.append(row)
        print(spec.name, "done", flush=True)
    write_csv(folder / "learner_table.csv", rows)
    cols = ["learner", *[f"t{k}" for k in SHOWN], "update_s_N10000"] + ([] if args.quick else ["update_s_N100000"])
    print(format_table(rows, cols))
    print("t<k>: cost of trial k / oracle cost of the learner's basis (lifted ILC: / feedback-only cost); "
          f"oracles: {best}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
