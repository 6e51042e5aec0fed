"""CMA-ES in the physical search coordinates against IV and the oracle.

    python -m experiments.blackbox_coordinates [--trials 2000] [--seeds 0 1 2 3 4] [--stage wafer random]
                                               [--plant-seeds 0 1 ... 19] [--coordinates physical action]
                                               [--plain] [--noise 1e-8]

For each stage and seed: IV (data only, 20 trials) gives the reference "IV converged" cost (the noise-free
cost of its last theta); the oracle (``learners.oracle``, true plant, evaluation only) the best cost of the
basis; CMA-ES (``learners.BlackBoxAgent``: lq-CMA-ES, or plain IPOP-CMA-ES with ``--plain``; one candidate
per trial, measurement noise ``--noise``) runs ``--trials`` trials in each ``--coordinates`` space. Printed
per run: the noise-free cost of CMA-ES' best trial (lowest measured cost) after 400 and after ``--trials``
trials, as ratios to IV's converged cost and to the oracle, and the wall time; at the end the median and
worst of both ratios over all runs. Targets (default stage): best of 400 within 3x IV, best of 2,000 within
1.1x the oracle. ``--stage random`` runs the stages ``--plant-seeds`` of the random family with the priors
its user knows (:func:`priors`: mass 0.5..200 kg, dynamics 20 Hz..0.45/Ts); the built-in stages use the
default priors (1..100 kg, 50..1000 Hz).

``--quadratic`` also runs the same CMA-ES (same start, step size and coordinates, no noise, no bounds) on the
local quadratic model of the cost at the oracle's theta, J* + (u - u*)^T H (u - u*) with H the Gauss-Newton
Hessian (finite differences of the noise-free trial error through ``env.step``): the best case for any
coordinates, which separates what the coordinates can fix (conditioning: the condition number of H is
printed) from the distance CMA-ES has to cover from its start.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import learners
import ratff_gym
from learners.blackbox import COORDINATES, BlackBoxAgent
from ratff_gym.conditions import NOISE_STD

IDS = {"wafer": ratff_gym.ENV_ID, "noncollocated": "ratff_gym/NoncollocatedStage-v0",
       "bolder": "ratff_gym/BolderMotion-v0", "random": ratff_gym.ENV_ID}
CHECKPOINTS = (400,)


def noise_free_cost(clean_env, theta: np.ndarray) -> float:
    """||e||^2 (m^2) of theta on the noise-free twin of the env.

    Parameters
    ----------
    clean_env : gymnasium.Env
        The noise-free env (``noise_std = 0``); reset with seed 0 before the trial.
    theta : numpy.ndarray
        Feedforward parameters, shape (n_params,), in the env's basis.

    Returns
    -------
    float
        The trial cost ||e||^2 (m^2).
    """
    clean_env.reset(seed=0)
    return float(clean_env.step(theta)[4]["cost"])


def best_theta(records: list[dict], upto: int) -> np.ndarray:
    """theta of the trial with the lowest measured cost among the first ``upto`` trials.

    Parameters
    ----------
    records : list of dict
        Trial records of ``learners.run`` (keys ``cost``, m^2, and ``theta``).
    upto : int
        How many of the first trials to consider.

    Returns
    -------
    numpy.ndarray
        The theta of the trial with the lowest measured cost, shape (n_params,).
    """
    recs = records[:upto]
    return recs[int(np.argmin([r["cost"] for r in recs]))]["theta"]


def gauss_newton_hessian(clean_env, to_theta, x: np.ndarray) -> np.ndarray:
    """(J^T J) / J_fb of the noise-free trial error at search coordinates x (central differences).

    Parameters
    ----------
    clean_env : gymnasium.Env
        The noise-free env; J_fb is its feedback-only cost (m^2).
    to_theta : callable
        Maps search coordinates to the basis' theta (``theta_map.to_theta`` of the agent).
    x : numpy.ndarray
        Search coordinates at which to linearise, shape (n,); step 1e-7 max(1, |x_i|) per coordinate.

    Returns
    -------
    numpy.ndarray
        The normalised Gauss-Newton Hessian, shape (n, n), dimensionless (cost / feedback-only cost).
    """
    def error(v):
        clean_env.reset(seed=0)
        return clean_env.step(to_theta(v))[0]["e"]

    cols = []
    for i in range(x.size):
        h = 1e-7 * max(1.0, abs(x[i]))
        d = np.zeros(x.size)
        d[i] = h
        cols.append((error(x + d) - error(x - d)) / (2 * h))
    jac = np.array(cols).T
    return jac.T @ jac / clean_env.unwrapped.feedback_cost


def quadratic_model_run(agent: BlackBoxAgent, H: np.ndarray, x_star: np.ndarray, j_star: float, trials: int,
                        seed: int) -> list[float]:
    """Best-so-far normalised cost / j_star of CMA-ES (the agent's start and step sizes, no bounds) on the
    quadratic model j_star + (x - x*)^T H (x - x*), after each evaluation.

    Parameters
    ----------
    agent : learners.BlackBoxAgent
        Supplies the start ``x0``, step size ``sigma0`` and bounds (used only to scale the step per coordinate).
    H : numpy.ndarray
        Normalised Gauss-Newton Hessian in the search coordinates, shape (n, n).
    x_star : numpy.ndarray
        The oracle's point in the search coordinates, shape (n,).
    j_star : float
        The oracle cost over the feedback-only cost (dimensionless).
    trials : int
        Number of evaluations.
    seed : int
        Seed of CMA-ES (``seed + 1``, as the agent uses).

    Returns
    -------
    list of float
        Best-so-far model cost / j_star after each of the ``trials`` evaluations (1 is the optimum).
    """
    import cma

    stds = np.minimum(1.0, (agent.upper - agent.lower) / (4.0 * agent.sigma0))
    es = cma.CMAEvolutionStrategy(agent.x0.copy(), agent.sigma0, {"seed": seed + 1, "verbose": -9,
                                                                  "CMA_stds": list(stds)})
    best, out = np.inf, []
    while len(out) < trials:
        xs = es.ask()
        values = [j_star + float((x - x_star) @ H @ (x - x_star)) for x in xs]
        es.tell(xs, values)
        for v in values:
            best = min(best, v)
            out.append(best / j_star)
    return out[:trials]


#: Priors for the random family (``ratff_gym.plants.random_stage``), as its user knows them: moving mass 0.5..200
#: kg; flexible dynamics from 20 Hz up to 0.45/Ts (the first mode lies below Nyquist/4, higher ones below 0.45/Ts).
RANDOM_MASS_RANGE = (0.5, 200.0)
RANDOM_LOWEST_HZ, RANDOM_HIGHEST_TS = 20.0, 0.45


def priors(stage: str, env) -> dict:
    """mass_range and resonance_range_hz of the agents for ``stage`` (the defaults for the built-in stages).

    Parameters
    ----------
    stage : str
        A key of ``IDS``; only ``"random"`` gets priors of its own.
    env : gymnasium.Env
        The env of the stage (its sample time Ts, s, sets the highest resonance).

    Returns
    -------
    dict
        Keyword arguments for ``BlackBoxAgent.for_env``: ``mass_range`` (kg) and ``resonance_range_hz`` (Hz);
        empty for the built-in stages.
    """
    if stage != "random":
        return {}
    return {"mass_range": RANDOM_MASS_RANGE,
            "resonance_range_hz": (RANDOM_LOWEST_HZ, RANDOM_HIGHEST_TS / env.unwrapped.Ts)}


def stages(args) -> list[tuple[str, dict]]:
    """(label, gym.make keyword arguments) of every stage of the run.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed command line (``stage`` and ``plant_seeds``).

    Returns
    -------
    list of tuple
        (label, keyword arguments with the env id under ``"id"``), one per stage; one per plant seed for
        ``random``.
    """
    out = []
    for stage in args.stage:
        if stage == "random":
            out += [(f"random {k}", {"id": IDS[stage], "stage": "random", "plant_seed": k}) for k in args.plant_seeds]
        else:
            out.append((stage, {"id": IDS[stage]}))
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the comparison from the command line and print its results (see the module doc).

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
    parser.add_argument("--trials", type=int, default=2000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--stage", nargs="+", choices=sorted(IDS), default=["wafer"])
    parser.add_argument("--plant-seeds", type=int, nargs="+", default=list(range(20)),
                        help="stages of the random family for --stage random")
    parser.add_argument("--coordinates", nargs="+", choices=COORDINATES, default=["physical"])
    parser.add_argument("--plain", action="store_true", help="plain IPOP-CMA-ES instead of lq-CMA-ES (surrogate)")
    parser.add_argument("--noise", type=float, default=NOISE_STD)
    parser.add_argument("--quadratic", action="store_true", help="also run CMA-ES on the local quadratic model")
    args = parser.parse_args(argv)
    summary: dict[str, list[tuple[float, float]]] = {}
    for label, spec in stages(args):
        spec = dict(spec)
        env_id = spec.pop("id")
        clean = gym.make(env_id, noise_std=0.0, **spec)
        clean.reset(seed=0)
        oracle_theta, oracle_cost = learners.oracle(clean)
        noisy = gym.make(env_id, noise_std=args.noise, **spec)
        prior = priors(spec.get("stage", "wafer"), clean)
        iv = learners.run(noisy, learners.IVFeedforward.for_env(noisy), 20, seed=0)
        iv_cost = noise_free_cost(clean, iv[-1]["theta"])
        floor = clean.unwrapped.N * args.noise**2
        print(f"{label}: feedback {clean.unwrapped.feedback_cost:.3e} m^2, oracle {oracle_cost:.3e} m^2, "
              f"IV converged (trial 20) {iv_cost:.3e} m^2 = {iv_cost / oracle_cost:.2f}x oracle, "
              f"noise floor N sigma^2 {floor:.2e} m^2", flush=True)
        for coords in args.coordinates:
            for seed in args.seeds:
                agent = BlackBoxAgent.for_env(noisy, seed=seed, coordinates=coords, surrogate=not args.plain, **prior)
                start = time.perf_counter()
                records = learners.run(noisy, agent, args.trials, seed=seed)
                wall = time.perf_counter() - start
                parts = []
                marks = (*[c for c in CHECKPOINTS if c < args.trials], args.trials)
                costs = [noise_free_cost(clean, best_theta(records, n)) for n in marks]
                for n, cost in zip(marks, costs, strict=True):
                    parts.append(f"best of {n}: {cost:.3e} m^2 = {cost / iv_cost:.3g}x IV = "
                                 f"{cost / oracle_cost:.4g}x oracle")
                summary.setdefault(coords, []).append((costs[0] / iv_cost, costs[-1] / oracle_cost))
                print(f"  CMA-ES {coords:8s} seed {seed}: " + "; ".join(parts) +
                      f"; {agent.n_restarts} restarts; {wall:.1f} s", flush=True)
            if args.quadratic:
                agent = BlackBoxAgent.for_env(noisy, coordinates=coords, **prior)
                to_x = agent.theta_map.to_coordinates if coords == "physical" else agent.theta_map.to_action
                x_star = to_x(oracle_theta)
                H = gauss_newton_hessian(clean, agent.theta_map.to_theta, x_star)
                j_star = oracle_cost / clean.unwrapped.feedback_cost
                print(f"  quadratic model in {coords} coordinates: cond(H) = {np.linalg.cond(H):.3g}, "
                      f"diag(H) = {np.array2string(np.diag(H), precision=2)}")
                for seed in args.seeds:
                    curve = quadratic_model_run(agent, H, x_star, j_star, args.trials, seed)
                    marks = [c for c in CHECKPOINTS if c < args.trials] + [args.trials]
                    print(f"    CMA-ES on it, seed {seed}: " + "; ".join(f"best of {n}: {curve[n - 1]:.4g}x optimum"
                                                                      for n in marks))
    for coords, rows in summary.items():
        first, last = np.array(rows).T
        print(f"{coords}, {len(rows)} runs: best of {CHECKPOINTS[0]} x IV median {np.median(first):.3g}, worst "
              f"{first.max():.3g}; best of {args.trials} x oracle median {np.median(last):.3g}, worst {last.max():.3g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
