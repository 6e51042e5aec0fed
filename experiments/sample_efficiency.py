"""Sample efficiency head to head on the default stage: SAC, CMA-ES, IV and model-based ILC.

    python -m experiments.sample_efficiency --out DIR [--sac-trials 20000] [--cmaes-trials 3000] [--quick]

The default stage (``ratff_gym/FlexibleStage-v0``: wafer stage, rational basis num {1,2,4,5} / den {1,2,3},
measurement noise 1e-8 m), one fixed task. Every learner starts from scratch and sees only trials:

- SAC: ``ratff train-rl``'s training code (``learners.rl_train.train``) with the packaged hyperparameters
  and the physical-prior action map of ``learners.rl.wrap_for_sb3``; afterwards the saved model is loaded
  with ``RLAgent.load`` and run through ``learners.run`` (the comparison loop) for a few trials.
- CMA-ES: ``learners.BlackBoxAgent`` (same action map), one candidate per trial.
- optuna (TPE), optional (``--optuna-trials``), same action map.
- IV: ``learners.IVFeedforward.for_env(env)`` (data only).
- ILC: ``learners.BasisILC.for_env(env, model=...)`` with a model 10 % off in mass, stiffness and damping.
- The oracle: the best theta of the basis, computed with the true plant (a reference line, not a learner).

Curves (cost against trials used, log-log): the cost of what the learner would deploy after x trials.
IV and ILC apply their current theta in every trial, so that is the cost of trial x. CMA-ES and optuna
propose exploratory candidates: their curve is the best trial so far (its cost was measured, so deploying
it again costs that up to noise). SAC's policy is stochastic while it trains: its curve is the deterministic
policy measured by the evaluation callback every ``--eval-every`` trials on a separate env (evaluation trials
are not counted as used). The costs of the exploratory trials themselves are drawn faintly (a running
median for SAC).

Table (``table.md``, ``table.csv``): trials needed to reach 1000x, 100x, 10x and 2x the oracle's cost on those
curves (resolution: one trial, SAC one evaluation interval; "-" when never reached), the final cost (SAC: the
saved model run through ``learners.run``, mean of five trials) and its ratio
to the oracle, wall time per trial (everything: simulation and learning, on this machine, with whatever else
was running) and the learner's own share (update or gradient steps; for SAC it is the wall time minus the
measured simulation time).

Outputs are written atomically; the table and plot are rewritten after each learner, so a partial run leaves
partial results. ``--report-only`` rebuilds them from the CSVs already in DIR (e.g. while SAC trains), and
``--resume`` continues an interrupted SAC training from its last checkpoint.
"""

from __future__ import annotations

import argparse
import csv
import os
import platform
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import learners
import ratff_gym  # noqa: F401  (registers the envs)
from learners.blackbox import BlackBoxAgent
from learners.rl import RLAgent
from learners.rl_train import read_csv, train
from ratff_gym import ENV_ID
from ratff_gym.conditions import NOISE_STD, wrong_model

from .output import format_table, out_dir, save_figure, write_csv, write_json

CURVE_COLUMNS = ("learner", "kind", "trials", "cost")
TABLE_COLUMNS = ("learner", "trials_run", "trials_to_1000x", "trials_to_100x", "trials_to_10x", "trials_to_2x",
                 "final_cost", "final_vs_oracle", "wall_ms_per_trial", "learner_ms_per_trial")


def make_env():
    """The default stage with measurement noise 1e-8 m."""
    return gym.make(ENV_ID, noise_std=NOISE_STD)


def ilc_model():
    """The ILC's plant model: the wafer stage with mass +10 %, stiffness -10 %, damping +10 %."""
    return wrong_model()


def simulation_ms(env, theta, n: int = 30) -> float:
    """Mean wall time (ms) of one env trial at theta (the simulation alone).

    Parameters
    ----------
    env : gymnasium.Env
        The env, reset once with seed 123.
    theta : numpy.ndarray
        Feedforward parameters, shape (n_params,), applied in every trial.
    n : int
        Number of trials timed.

    Returns
    -------
    float
        Mean wall time per trial (ms).
    """
    env.reset(seed=123)
    start = time.perf_counter()
    for _ in range(n):
        env.step(theta)
    return 1e3 * (time.perf_counter() - start) / n


# ---------------------------------------------------------------------------------------------- learners
class _Timed:
    """An agent whose act/observe wall time is summed (learners.run times observe only; black-box
    optimisers do part of their work when asked for the next candidate)."""

    def __init__(self, agent):
        self.agent = agent
        self.name = getattr(agent, "name", type(agent).__name__)
        self.seconds = 0.0

    @property
    def last_update(self):
        return getattr(self.agent, "last_update", {})

    def reset(self):
        self.seconds = 0.0
        self.agent.reset()

    def act(self, obs):
        start = time.perf_counter()
        try:
            return self.agent.act(obs)
        finally:
            self.seconds += time.perf_counter() - start

    def observe(self, *args):
        start = time.perf_counter()
        try:
            return self.agent.observe(*args)
        finally:
            self.seconds += time.perf_counter() - start


def run_loop_learner(name: str, agent, trials: int, seed: int, out: Path, recommend: str,
                     progress: bool = True) -> dict:
    """Run an agent through learners.run; write its trials and curve; return its summary row data.

    Parameters
    ----------
    name : str
        The learner's name, prefix of the files ``<name>_trials.csv``, ``<name>_curve.csv`` and
        ``<name>_timing.json`` written to ``out``.
    agent : learners.Agent
        The agent, run on :func:`make_env`.
    trials : int
        Number of trials.
    seed : int
        Seed of the run.
    out : pathlib.Path
        Output folder.
    recommend : str
        ``"best"``: the recommended cost is the best so far (black-box optimisers; every trial is also kept);
        any other value: the cost of each trial.
    progress : bool
        Show a progress bar.

    Returns
    -------
    dict
        The timing: learner, trials run, wall time (s) and the agent's own act/observe time (s).
    """
    env = make_env()
    timed = _Timed(agent)
    start = time.perf_counter()
    records = learners.run(env, timed, trials, seed=seed, progress=progress)
    wall = time.perf_counter() - start
    costs = np.array([r["cost"] for r in records])
    rows = [{"trial": r["trial"], "cost": r["cost"], "normalized_cost": r["normalized_cost"],
             "update_s": r["update_s"]} for r in records]
    write_csv(out / f"{name}_trials.csv", rows)
    curve = np.minimum.accumulate(np.where(np.isfinite(costs), costs, np.inf)) if recommend == "best" else costs
    curve_rows = [{"learner": name, "kind": "recommended", "trials": k + 1, "cost": float(c)}
                  for k, c in enumerate(curve)]
    if recommend == "best":
        curve_rows += [{"learner": name, "kind": "trial", "trials": k + 1, "cost": float(c)}
                       for k, c in enumerate(costs)]
    write_csv(out / f"{name}_curve.csv", curve_rows, CURVE_COLUMNS)
    timing = {"learner": name, "trials_run": trials, "wall_s": wall, "learner_s": timed.seconds}
    write_json(out / f"{name}_timing.json", timing)
    return timing


def run_sac(trials: int, seed: int, out: Path, eval_every: int, resume: bool, progress: bool) -> None:
    """Train SAC with the train-rl code, then run the saved model through learners.run.

    Writes ``sac_curve.csv`` and ``sac_timing.json`` in ``out`` (the training itself in ``out/sac``).

    Parameters
    ----------
    trials : int
        Training trials.
    seed : int
        Seed of the training (the check run of 5 trials uses ``seed + 7``).
    out : pathlib.Path
        Output folder.
    eval_every : int
        Trials between evaluations of the deterministic policy.
    resume : bool
        Continue from the last checkpoint.
    progress : bool
        Show a progress bar.

    Raises
    ------
    KeyboardInterrupt
        When the training was interrupted.
    """
    sac_dir = out / "sac"
    result = train("sac", trials, sac_dir, seed=seed, env_kwargs={"noise_std": NOISE_STD}, resume=resume,
                   eval_every=eval_every, checkpoint_every=max(eval_every, 2000), progress=progress)
    if result.interrupted:
        raise KeyboardInterrupt
    rows = read_csv(sac_dir / "trials.csv")
    evals = read_csv(sac_dir / "eval.csv")
    curve = [{"learner": "sac", "kind": "recommended", "trials": int(r["trials"]) + 1, "cost": r["cost"]}
             for r in evals]
    costs = np.array([r["cost"] for r in rows])
    window = max(len(costs) // 200, 25)
    for k in range(window, len(costs) + 1, window):
        curve.append({"learner": "sac", "kind": "trial", "trials": k, "cost": float(np.median(costs[k - window:k]))})
    write_csv(out / "sac_curve.csv", curve, CURVE_COLUMNS)
    env = make_env()
    agent = RLAgent.load(sac_dir / "model.zip", env)
    check = learners.run(env, agent, 5, seed=seed + 7)
    # the last point: the saved model in the comparison loop (the evaluation at the last trial ran before the
    # last gradient step, so it can differ from the saved model)
    curve.append({"learner": "sac", "kind": "recommended", "trials": len(rows) + 1,
                  "cost": float(np.mean([r["cost"] for r in check]))})
    write_csv(out / "sac_curve.csv", curve, CURVE_COLUMNS)
    sim = simulation_ms(make_env(), check[-1]["theta"])
    wall = rows[-1]["wall_s"] if rows else result.wall_s
    timing = {"learner": "sac", "trials_run": len(rows), "wall_s": wall,
              "learner_s": max(wall - 1e-3 * sim * len(rows), 0.0),
              "loop_check_costs": [r["cost"] for r in check]}
    write_json(out / "sac_timing.json", timing)


# ---------------------------------------------------------------------------------------------- report
def _first_at(curve: list[tuple[int, float]], level: float) -> int | None:
    for trials, cost in curve:
        if cost <= level:
            return trials
    return None


def report(out: Path) -> list[dict]:
    """Rebuild table.md/table.csv and sample_efficiency.png from the CSVs in ``out``.

    Parameters
    ----------
    out : pathlib.Path
        The folder of the run (with ``oracle.json`` and the learners' curve and timing files).

    Returns
    -------
    list of dict
        The table rows, one per learner found and one for the oracle (costs in m^2, times in ms per
        trial); empty when ``oracle.json`` is missing.
    """
    import json

    oracle_path = out / "oracle.json"
    if not oracle_path.exists():
        return []
    oracle = json.loads(oracle_path.read_text())
    J_o = float(oracle["cost"])
    learners_found = []
    for name in ("sac", "cmaes", "optuna", "iv", "ilc"):
        path = out / f"{name}_curve.csv"
        if path.exists():
            with open(path, newline="") as fh:
                learners_found.append((name, list(csv.DictReader(fh))))
    rows = []
    for name, curve_rows in learners_found:
        rec = [(int(r["trials"]), float(r["cost"])) for r in curve_rows if r["kind"] == "recommended"]
        if not rec:
            continue
        timing_path = out / f"{name}_timing.json"
        timing = json.loads(timing_path.read_text()) if timing_path.exists() else {}
        n = int(timing.get("trials_run", rec[-1][0]))
        row = {"learner": name, "trials_run": n}
        for factor in (1000, 100, 10, 2):
            reached = _first_at(rec, factor * J_o)
            row[f"trials_to_{factor}x"] = reached if reached is not None else "-"
        rows.append({**row, "final_cost": rec[-1][1],
                     "final_vs_oracle": rec[-1][1] / J_o,
                     "wall_ms_per_trial": 1e3 * timing["wall_s"] / n if timing else float("nan"),
                     "learner_ms_per_trial": 1e3 * timing["learner_s"] / n if timing else float("nan")})
    rows.append({"learner": "oracle", "trials_run": "-", "trials_to_1000x": "-", "trials_to_100x": "-",
                 "trials_to_10x": "-", "trials_to_2x": "-", "final_cost": J_o, "final_vs_oracle": 1.0,
                 "wall_ms_per_trial": float("nan"), "learner_ms_per_trial": float("nan")})
    write_csv(out / "table.csv", rows, TABLE_COLUMNS)
    formats = {"final_cost": ".3g", "final_vs_oracle": ".3g", "wall_ms_per_trial": ".3g",
               "learner_ms_per_trial": ".3g"}
    header = (f"Default stage ({ENV_ID}, noise_std={NOISE_STD:g} m), feedback-only cost "
              f"{oracle['feedback_cost']:.3g} m^2, oracle {J_o:.3g} m^2.\n\n")
    from .output import atomic_write_text

    atomic_write_text(out / "table.md", header + format_table(rows, TABLE_COLUMNS, formats) + "\n")
    _plot(out, learners_found, oracle)
    return rows


def _plot(out: Path, learners_found, oracle) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {"sac": "tab:red", "cmaes": "tab:blue", "optuna": "tab:purple", "iv": "tab:green",
               "ilc": "tab:orange"}
    labels = {"sac": "SAC (deterministic policy)", "cmaes": "CMA-ES (best so far)",
              "optuna": "optuna TPE (best so far)", "iv": "IV", "ilc": "ILC (model 10 % off)"}
    fig, ax = plt.subplots(figsize=(8, 5))
    for name, curve_rows in learners_found:
        for kind, style in (("trial", {"alpha": 0.25, "lw": 0.8}), ("recommended", {"lw": 2})):
            pts = [(int(r["trials"]), float(r["cost"])) for r in curve_rows if r["kind"] == kind]
            pts = [(x, y) for x, y in pts if np.isfinite(y) and y > 0]
            if not pts:
                continue
            x, y = zip(*pts, strict=True)
            ax.plot(x, y, color=colours.get(name, "k"), label=labels.get(name, name) if kind == "recommended" else None,
                    marker="o" if len(x) < 60 and kind == "recommended" else None, ms=3, **style)
    ax.axhline(oracle["cost"], color="k", ls="--", lw=1, label="oracle (basis optimum)")
    ax.axhline(oracle["feedback_cost"], color="grey", ls=":", lw=1, label="feedback only")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("trials used")
    ax.set_ylabel(r"cost $\|e\|^2$ (m$^2$)")
    ax.set_title("Sample efficiency on the default stage (faint: exploratory trials)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    save_figure(fig, out / "sample_efficiency.png")
    plt.close(fig)


# ---------------------------------------------------------------------------------------------- main
def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m experiments.sample_efficiency", description=__doc__.split("\n")[0])
    parser.add_argument("--out", required=True)
    parser.add_argument("--sac-trials", type=int, default=20000)
    parser.add_argument("--cmaes-trials", type=int, default=3000)
    parser.add_argument("--optuna-trials", type=int, default=0, help="0: skip (needs optuna)")
    parser.add_argument("--iv-trials", type=int, default=20)
    parser.add_argument("--ilc-trials", type=int, default=50)
    parser.add_argument("--eval-every", type=int, default=250, help="SAC: trials between evaluations")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true", help="a few hundred trials each: checks that it runs")
    parser.add_argument("--only", nargs="*", choices=("iv", "ilc", "cmaes", "optuna", "sac"), default=None)
    parser.add_argument("--resume", action="store_true", help="continue SAC from its last checkpoint")
    parser.add_argument("--report-only", action="store_true", help="only rebuild the table and plot")
    parser.add_argument("--no-progress", action="store_true")
    return parser


def _write_oracle_and_machine(out: Path, env, todo: set[str]) -> None:
    """oracle.json (the basis optimum of the default task) and machine_<learners>.json."""
    theta_o, J_o = learners.oracle(env)
    J_fb = env.unwrapped.feedback_cost
    write_json(out / "oracle.json", {"cost": J_o, "theta": theta_o.tolist(), "feedback_cost": J_fb,
                                     "normalized_cost": J_o / J_fb})
    machine = {"platform": platform.platform(), "python": sys.version.split()[0], "cpus": os.cpu_count(),
               "load_average_at_start": os.getloadavg(), "command": " ".join(sys.argv),
               "learners": sorted(todo), "simulation_ms_per_trial": simulation_ms(make_env(), theta_o)}
    write_json(out / f"machine_{'_'.join(sorted(todo))}.json", machine)


def _run_learners(todo: set[str], env, args: argparse.Namespace, out: Path, progress: bool) -> None:
    """Run the chosen learners in order, rebuilding the report after each."""
    loop_learners = {
        "iv": (lambda: learners.IVFeedforward.for_env(env), args.iv_trials, "trial"),
        "ilc": (lambda: learners.BasisILC.for_env(env, model=ilc_model()), args.ilc_trials, "trial"),
        "cmaes": (lambda: BlackBoxAgent.for_env(env, seed=args.seed), args.cmaes_trials, "best"),
        "optuna": (lambda: BlackBoxAgent.for_env(env, method="optuna", seed=args.seed), args.optuna_trials, "best"),
    }
    for name, (make, trials, recommended) in loop_learners.items():
        if name in todo and (name != "optuna" or trials > 0):
            run_loop_learner(name, make(), trials, args.seed, out, recommended, progress)
            report(out)
    if "sac" in todo:
        run_sac(args.sac_trials, args.seed, out, args.eval_every, args.resume, progress)


def main(argv=None) -> int:
    """Run the sample-efficiency comparison from the command line and print its table (see the module doc).

    Parameters
    ----------
    argv : list of str, optional
        The command-line arguments (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        The exit status, 0 (also after an interruption, with the partial results).
    """
    args = _parser().parse_args(argv)
    if args.quick:
        args.sac_trials, args.cmaes_trials = min(args.sac_trials, 600), min(args.cmaes_trials, 300)
        args.optuna_trials = min(args.optuna_trials, 100)
        args.iv_trials, args.ilc_trials, args.eval_every = 5, 10, 100
    out = out_dir(args.out)
    if args.report_only:
        rows = report(out)
        print((out / "table.md").read_text() if rows else "no results yet")
        return 0
    todo = set(args.only or ("iv", "ilc", "cmaes", "optuna", "sac"))
    start = time.perf_counter()
    env = make_env()
    env.reset(seed=args.seed)
    _write_oracle_and_machine(out, env, todo)
    try:
        _run_learners(todo, env, args, out, not args.no_progress)
    except KeyboardInterrupt:
        print("interrupted: partial results below (continue SAC with --resume)", file=sys.stderr)
    report(out)
    write_json(out / f"run_wall_{'_'.join(sorted(todo))}.json",
               {"wall_s": time.perf_counter() - start, "command": " ".join(sys.argv)})
    print((out / "table.md").read_text())
    print(f"plot: {out / 'sample_efficiency.png'}")
    return 0

if __name__ == "__main__":
    sys.exit(main())
