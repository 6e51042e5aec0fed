"""RL that learns to tune (issue 11, point 4): SAC and PPO trained on the iterative-tuning env over the random
stage family, evaluated on unseen stages next to IV and IV-optimal.

    python -m experiments.rl_iterative --out results/rl_iterative --train --sac-trials 20000 --ppo-trials 36000
    python -m experiments.rl_iterative --out results/rl_iterative            # evaluate the models in --out
    python -m experiments.rl_iterative --sac-model runs/sac/model.zip --stages 50
    python -m experiments.rl_iterative --out OUT_i --first-seed S_i --stages 10 --no-oracle   # one part, fast
    python -m experiments.rl_iterative --table-from OUT_1,OUT_2,...                         # the parts' table

Training (``--train``) runs ``ratff train-rl --env iterative`` for each algorithm with a positive trial count
(``--sac-trials``, ``--ppo-trials``) into ``OUT/<algo>``: ``ratff_gym/IterativeTuning-v0`` with ten trials
per task, a new stage of the random family per task (training plant seeds 0-99,999), a random move of that
stage, noise 1e-8 m, through :class:`learners.rl_iterative.IterativeFeatures` (the features of the last trial,
steps in search coordinates; the first trial of a task is feedback only). ``--resume`` continues a run.

Evaluation: every learner through :func:`learners.iterative.compare` on the same ``--stages`` stages
(plant seeds from ``--first-seed`` = 1,000,000, disjoint from training), the same moves and noise, each agent
built afresh per task. Learners: IV, IV-optimal, the fitted rigid body (the coordinates' origin, no policy),
the prior model's Gauss-Newton step (the deterministic rule the features suggest, no learning), and each
trained model. Printed: per learner and trial the median and worst measured cost over the stages as a ratio
to the task's feedback-only cost and, where it is known, to the task's noise-free oracle (``learners.oracle``
with 1 random and 1 grid start instead of 6 and 4: the oracle is the slow part, minutes per stage on a loaded
machine; evaluation only; ``--no-oracle`` skips it and takes it from another learner's records of the same
tasks), and the wall times. Each
learner's records go to ``OUT/eval/<learner>.csv`` (a later run with ``--learners`` adds to them), the
oracle costs to ``OUT/eval/oracle.json`` (reused), the table to ``OUT/per_trial.csv``.
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from pathlib import Path

import gymnasium as gym

import learners
import ratff_gym  # registers the envs
from learners.iterative import PlantSequence, compare, per_trial_table
from learners.rl_algos import algorithm_class
from learners.rl_iterative import FeaturePolicyAgent
from learners.rl_train import train
from ratff_gym.conditions import NOISE_STD

from .blackbox_coordinates import priors
from .output import format_table, out_dir, write_csv, write_json
from .robustness import stage_model

#: First plant seed of the evaluation stages (training uses 0-99,999: see the packaged YAML).
EVAL_FIRST_SEED = 1_000_000
ALGOS = ("sac", "ppo")
#: ``--learners`` keys and the names in the table.
LEARNERS = {"iv": "IV", "iv-optimal": "IV-optimal", "rigid": "fitted rigid body", "gn": "prior-model Gauss-Newton",
            "cmaes": "CMA-ES (per task)", "ilc": "ILC rational (model 10 % off)", "sac": "SAC", "ppo": "PPO"}


def _cmaes(env) -> learners.BlackBoxAgent:
    """CMA-ES started afresh on each task, with the random family's priors (mass 0.5..200 kg, dynamics
    20 Hz..0.45/Ts: :func:`experiments.blackbox_coordinates.priors`).

    Parameters
    ----------
    env : gymnasium.Env
        The evaluation env on the task's stage.

    Returns
    -------
    learners.BlackBoxAgent
        lq-CMA-ES in the physical search coordinates of those priors.
    """
    return learners.BlackBoxAgent.for_env(env, **priors("random", env))


def _ilc(env) -> learners.BasisILC:
    """Rational basis ILC given the stage's model with mass, stiffness and damping each 10 % off (signs drawn
    per stage as in the robustness sweep, :func:`experiments.robustness.model_error`). Before the first
    reset (no stage chosen yet) the agent is a placeholder that the evaluation rebuilds.

    Parameters
    ----------
    env : gymnasium.Env
        The evaluation env on the task's stage (``env.unwrapped.plant_seed``).

    Returns
    -------
    learners.BasisILC
        Rational basis ILC with that model.
    """
    stage_seed = env.unwrapped.plant_seed
    if stage_seed is None:
        stage_seed = 0
    return learners.BasisILC.for_env(env, model=stage_model(stage_seed, 0))


def make_eval_env(first_seed: int, stages: int, trials: int, noise: float) -> gym.Env:
    """The evaluation env: stages ``first_seed .. first_seed + stages - 1`` in order, a random move of each.

    Parameters
    ----------
    first_seed : int
        Plant seed of the first stage.
    stages : int
        Number of stages (one task each).
    trials : int
        Trials per task (the first is feedback only).
    noise : float
        Measurement noise std on y (m).

    Returns
    -------
    gymnasium.Env
        The iterative-tuning env wrapped in :class:`learners.iterative.PlantSequence`.
    """
    env = gym.make(ratff_gym.ITERATIVE_ENV_ID, stage="random", reference="random", noise_std=noise,
                   trials=trials, disable_env_checker=True)
    return PlantSequence(env, range(first_seed, first_seed + stages))


def _train(args, out: Path) -> dict[str, float]:
    walls = {}
    for algo in ALGOS:
        trials = getattr(args, f"{algo}_trials")
        if trials:
            result = train(algo, trials, out / algo, seed=args.seed, env_id="iterative", resume=args.resume,
                           eval_every=args.eval_every, eval_episodes=5, checkpoint_every=5000,
                           progress=not args.no_progress)
            walls[algo] = result.wall_s
            print(f"{algo}: {result.trials} trials in {result.wall_s:.0f} s")
    return walls


def main(argv: list[str] | None = None) -> int:
    """Train (``--train``) and evaluate the learners on unseen stages; print the per-trial tables.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments (default: ``sys.argv[1:]``); see ``--help``.

    Returns
    -------
    int
        The exit status (0).
    """
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="results/rl_iterative", help="folder of the runs and the tables")
    parser.add_argument("--train", action="store_true", help="train before evaluating")
    parser.add_argument("--resume", action="store_true", help="with --train: continue the runs in --out")
    parser.add_argument("--sac-trials", type=int, default=20000, help="SAC training trials (0: no SAC)")
    parser.add_argument("--ppo-trials", type=int, default=36000, help="PPO training trials (0: no PPO)")
    parser.add_argument("--sac-model", default=None, help="SAC model zip (default: OUT/sac/model.zip)")
    parser.add_argument("--ppo-model", default=None, help="PPO model zip (default: OUT/ppo/model.zip)")
    parser.add_argument("--eval-every", type=int, default=3000, help="trials between training evaluations")
    parser.add_argument("--stages", type=int, default=50, help="unseen evaluation stages")
    parser.add_argument("--first-seed", type=int, default=EVAL_FIRST_SEED, help="plant seed of the first one")
    parser.add_argument("--trials", type=int, default=10, help="trials per task")
    parser.add_argument("--noise", type=float, default=NOISE_STD, help="measurement noise (m)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--learners", default=None,
                        help=f"comma-separated subset of {','.join(LEARNERS)} (default: all with a model); the "
                             "table shows every learner evaluated into OUT/eval so far")
    parser.add_argument("--oracle-starts", type=int, default=1, help="random restarts of the oracle (default 1)")
    parser.add_argument("--oracle-grid-starts", type=int, default=1, help="grid starts of the oracle (default 1)")
    parser.add_argument("--no-oracle", action="store_true",
                        help="do not compute the oracles in this run: the table takes them from another learner's "
                             "records of the same tasks (the oracle is the slow part of an evaluation)")
    parser.add_argument("--table-from", default=None,
                        help="only print the table of the evaluations in these comma-separated --out folders")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    if args.table_from:
        print_table([Path(p) for p in args.table_from.split(",")], args.stages, args.first_seed, args.noise,
                    args.trials)
        return 0
    if args.stages < 1 or args.trials < 2:
        parser.error(f"--stages must be >= 1 and --trials >= 2, got {args.stages} and {args.trials}")
    if 0 <= args.first_seed < 100_000 and args.first_seed + args.stages > 0:
        print(f"warning: evaluation seeds {args.first_seed}.. overlap the training seeds 0-99999")
    out = out_dir(args.out)
    if args.train:
        _train(args, out)

    agents = _agents(args, out, parser)
    meta = {"first_seed": args.first_seed, "stages": args.stages, "trials": args.trials, "noise": args.noise,
            "seed": args.seed, "oracle_starts": args.oracle_starts, "oracle_grid_starts": args.oracle_grid_starts}
    folder = out_dir(out / "eval")
    if (folder / "meta.json").exists() and json.loads((folder / "meta.json").read_text()) != meta:
        parser.error(f"{folder} holds an evaluation with other settings ({(folder / 'meta.json').read_text()}); "
                     "use another --out")
    write_json(folder / "meta.json", meta)
    cache_path = folder / "oracle.json"
    cache = json.loads(cache_path.read_text()) if cache_path.exists() else {}

    def make_env():
        return make_eval_env(args.first_seed, args.stages, args.trials, args.noise)

    for key, (name, factory) in agents.items():
        start = time.perf_counter()
        records = compare(make_env, {name: factory}, episodes=args.stages, seed=args.seed, oracle=not args.no_oracle,
                          progress=not args.no_progress, rebuild=True, oracle_cache=cache,
                          oracle_options={"starts": args.oracle_starts, "grid_starts": args.oracle_grid_starts})[name]
        write_json(cache_path, cache)
        write_csv(folder / f"{key}.csv", [{k: v for k, v in r.items() if k != "theta"} for r in records])
        print(f"{name}: {args.stages} tasks in {time.perf_counter() - start:.0f} s")
    print_table([out], args.stages, args.first_seed, args.noise, args.trials)
    return 0


def read_results(folders: list[Path]) -> dict[str, list[dict]]:
    """The evaluation records of every learner in ``folders``/eval (several folders: their stages joined); a
    record without an oracle cost gets the one another learner's record of the same task carries.

    Parameters
    ----------
    folders : list of pathlib.Path
        ``--out`` folders of evaluations.

    Returns
    -------
    dict
        ``{learner name: records}`` (cost in m², normalised cost, trial, task, plant seed, oracle cost).
    """
    results: dict[str, list[dict]] = {}
    for folder in folders:
        for key, name in LEARNERS.items():
            path = Path(folder) / "eval" / f"{key}.csv"
            if path.exists():
                with open(path) as fh:
                    results.setdefault(name, []).extend(
                        {**r, "trial": int(r["trial"]), "cost": float(r["cost"]),
                         "normalized_cost": float(r["normalized_cost"])} for r in csv.DictReader(fh))
    oracles = {r["task"]: float(r["oracle_cost"]) for recs in results.values() for r in recs if r.get("oracle_cost")}
    for recs in results.values():
        for r in recs:
            if r["task"] in oracles:
                r["oracle_cost"] = oracles[r["task"]]
            else:
                r.pop("oracle_cost", None)
    return results


def print_table(folders: list[Path], stages: int, first_seed: int, noise: float, trials: int) -> None:
    """Print the per-trial tables of the records in ``folders`` (written to the first folder's
    per_trial.csv): cost / feedback-only on every task, and cost / oracle on the tasks whose oracle is known.

    Parameters
    ----------
    folders : list of pathlib.Path
        ``--out`` folders of evaluations.
    stages : int
        Number of stages (for the title).
    first_seed : int
        First plant seed (for the title).
    noise : float
        Measurement noise std (m), for the title.
    trials : int
        Trials per task: the table's columns.
    """
    results = read_results(folders)
    with_oracle = {name: [r for r in recs if "oracle_cost" in r] for name, recs in results.items()}
    rows = per_trial_table(results) + [{**r, "subset": "oracle known"} for r in per_trial_table(with_oracle)
                                       if "median_vs_oracle" in r]
    write_csv(Path(folders[0]) / "per_trial.csv", rows)
    for title, key, data in (("cost / feedback-only cost", "normalized_cost", results),
                             ("cost / oracle cost", "vs_oracle", with_oracle)):
        table = []
        for name, recs in data.items():
            if not recs:
                continue
            row = {"learner": name, "stages": len({r["plant_seed"] for r in recs})}
            for r in per_trial_table({name: recs}):
                if f"median_{key}" in r:
                    row[f"t{r['trial']}"] = f"{r[f'median_{key}']:.3g}, {r[f'worst_{key}']:.3g}"
            table.append(row)
        if table:
            print(f"{title} (median, worst) over unseen stages (plant seeds from {first_seed}), noise {noise} m, "
                  "trial 0 = feedback only:")
            print(format_table(table, ["learner", "stages"] + [f"t{k}" for k in range(trials)]))


def _agents(args, out: Path, parser) -> dict[str, tuple[str, object]]:
    """key -> (name, factory) of the learners to evaluate in this run (``--learners``)."""
    chosen = [k.strip() for k in args.learners.split(",")] if args.learners else list(LEARNERS)
    unknown = sorted(set(chosen) - set(LEARNERS))
    if unknown:
        parser.error(f"--learners: unknown {unknown}; choose from {list(LEARNERS)}")
    factories = {
        "iv": learners.IVFeedforward.for_env,
        "iv-optimal": lambda env: learners.IVFeedforward.for_env(env, optimal=True),
        "rigid": FeaturePolicyAgent.rigid_body,
        "gn": FeaturePolicyAgent.gauss_newton,
        "cmaes": _cmaes,
        "ilc": _ilc,
    }
    for algo in ALGOS:
        given = getattr(args, f"{algo}_model")
        path = Path(given) if given else out / algo / "model.zip"
        if path.exists():
            model = algorithm_class(algo).load(str(path), device="cpu")
            factories[algo] = (lambda m, name: lambda env: FeaturePolicyAgent.from_model(m, env, name=name))(
                model, LEARNERS[algo])
        elif given:
            parser.error(f"--{algo}-model {path} does not exist")
        elif algo in chosen and args.learners:
            parser.error(f"no {algo} model at {path}: train it (--train) or pass --{algo}-model")
    return {k: (LEARNERS[k], factories[k]) for k in chosen if k in factories}


if __name__ == "__main__":
    raise SystemExit(main())
