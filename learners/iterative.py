"""The iterative-tuning loop: any agent, deterministic or RL, on ``ratff_gym/IterativeTuning-v0``.

One loop for every learner: at each step the agent's stable-baselines3 policy call ``predict(obs)`` gives
theta, the env runs the trial, and an agent that learns online (``observe``: IV, ILC, CMA-ES) is told the
outcome. The deterministic agents therefore run unchanged next to RL policies, on the same stages and seeds,
and :func:`per_trial_table` compares them trial by trial.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable, Mapping
from typing import Any

import gymnasium as gym
import numpy as np

from .oracle import oracle as basis_oracle


class PlantSequence(gym.Wrapper):
    """An iterative-tuning env whose k-th reset is stage ``plant_seeds[k]`` of the random family (in order,
    then from the start again), so that an evaluation visits each of a set of stages once.

    ``reset(options={"plant_seed": j})`` still chooses a stage directly (and does not advance the sequence).

    Parameters
    ----------
    env : gymnasium.Env
        An iterative-tuning env with ``stage="random"``.
    plant_seeds : sequence of int
        The stages to visit, in order.
    """

    def __init__(self, env: gym.Env, plant_seeds):
        super().__init__(env)
        seeds = [int(k) for k in plant_seeds]
        if not seeds or any(k < 0 for k in seeds):
            raise ValueError(f"plant_seeds must be a non-empty sequence of non-negative integers, got {plant_seeds!r}")
        self.plant_seeds = tuple(seeds)
        self._next = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Reset the env on the next plant seed of ``plant_seeds`` (cycling) unless ``options`` names one.


        Parameters
        ----------
        seed : int or None
            Seed passed to the env's reset.
        options : dict or None
            Reset options; a ``plant_seed`` given here is used as is.

        Returns
        -------
        tuple of (dict, dict)
            The env's (observation, info).
        """
        options = dict(options or {})
        if "plant_seed" not in options:
            options["plant_seed"] = self.plant_seeds[self._next % len(self.plant_seeds)]
            self._next += 1
        return self.env.reset(seed=seed, options=options)


def run_episodes(env, agent, episodes: int = 1, seed: int | None = None, reset_agent: bool = True,
                 oracle: bool = False, progress: bool = False, oracle_cache: dict | None = None,
                 rebuild: Callable[[Any], Any] | None = None, oracle_options: dict | None = None) -> list[dict]:
    """Run ``episodes`` tasks of ``agent`` on an iterative-tuning env; one record per trial.

    Parameters
    ----------
    env : gymnasium.Env
        A ``ratff_gym/IterativeTuning-v0`` env (or anything with its interface).
    agent : object
        Has ``predict(obs, state, episode_start, deterministic) -> (theta, state)`` (every agent of this
        package, or an SB3 model trained on this env); ``observe(obs, reward, terminated, truncated, info)``
        and ``reset()`` are called when it has them.
    episodes : int
        Number of tasks (episodes); each runs until the env truncates it.
    seed : int or None
        Seeds the env once, at the first reset (later episodes continue its generator, so a run is
        reproducible and episode k's stage is the same for every agent).
    reset_agent : bool
        Reset the agent at the start of every episode (a new task: the learner starts from scratch).
    oracle : bool
        Also compute, per episode, the best cost of the basis on that task with the true plant
        (``learners.oracle``, evaluation only) and store it as ``oracle_cost``.
    progress : bool
        Show a progress bar.
    oracle_cache : dict or None
        Oracle costs already computed, by :func:`task_key`; filled in (``compare`` shares one between the
        agents, which see the same tasks; a caller may keep it across runs).
    rebuild : callable or None
        ``factory(env) -> agent``, called after every reset to build the agent afresh for the task's stage
        (needed when each task is a new stage of the random family: basis, Ts and controller change);
        ``agent`` is then only used for its name. None: the same agent for every task.
    oracle_options : dict or None
        Keyword arguments of ``learners.oracle`` (``starts``, ``grid_starts``: fewer is faster, the same
        for every agent).

    Returns
    -------
    list of dict
        Per trial: ``episode``, ``trial``, ``plant_seed``, ``task`` (:func:`task_key`), ``cost`` (measured,
        m^2), ``normalized_cost``, ``reward`` (the env's -log10 reward), ``raw_reward``, ``theta`` (applied),
        ``update_s`` (wall time of ``observe``, s), ``oracle_cost`` when asked, and what the agent reported
        about its update.
    """
    if isinstance(episodes, bool) or not isinstance(episodes, int | np.integer) or episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    observe = getattr(agent, "observe", None)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=int(episodes), desc=getattr(agent, "name", type(agent).__name__), leave=False)
    records: list[dict] = []
    for episode in range(int(episodes)):
        obs, info = env.reset(seed=seed if episode == 0 else None)
        if rebuild is not None:
            agent = rebuild(env)
            observe = getattr(agent, "observe", None)
        elif reset_agent and hasattr(agent, "reset"):
            agent.reset()
        best = None
        stage = env.unwrapped.stage_env
        key = task_key(info.get("plant_seed"), stage.reference)
        if oracle:
            cache = {} if oracle_cache is None else oracle_cache
            if key not in cache:
                cache[key] = float(basis_oracle(stage, **(oracle_options or {}))[1])
            best = cache[key]
        state, start_flag, done = None, True, False
        while not done:
            theta, state = agent.predict(obs, state=state, episode_start=np.array([start_flag]), deterministic=True)
            theta = np.asarray(theta, dtype=float).reshape(-1)
            start_flag = False
            next_obs, reward, terminated, truncated, info = env.step(theta)
            elapsed = 0.0
            if observe is not None:
                start = time.perf_counter()
                observe(next_obs, reward, terminated, truncated, info)
                elapsed = time.perf_counter() - start
            extra = {k: v for k, v in getattr(agent, "last_update", {}).items() if k != "update_s"}
            record: dict[str, Any] = {
                "episode": episode, "trial": int(info["trial"]), "plant_seed": info.get("plant_seed"), "task": key,
                "cost": float(info["cost"]), "normalized_cost": float(info["normalized_cost"]),
                "reward": float(reward), "raw_reward": float(info.get("raw_reward", np.nan)),
                "theta": theta.copy(), "update_s": elapsed, **extra}
            if best is not None:
                record["oracle_cost"] = float(best)
            records.append(record)
            obs, done = next_obs, bool(terminated or truncated)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    return records


def task_key(plant_seed: int | None, reference: np.ndarray) -> str:
    """The key of a task in an oracle cache: the plant seed and a SHA-1 of the reference's float64 bytes.

    Parameters
    ----------
    plant_seed : int or None
        The stage's plant seed (None for a stage not drawn from the random family).
    reference : numpy.ndarray
        The task's reference (m).

    Returns
    -------
    str
        ``"<plant_seed>:<sha1 hex>"``.
    """
    digest = hashlib.sha1(np.ascontiguousarray(reference, dtype=np.float64).tobytes()).hexdigest()
    return f"{plant_seed}:{digest}"


def compare(make_env: Callable[[], Any], agents: Mapping[str, Callable[[Any], Any]], episodes: int = 1,
            seed: int | None = 0, oracle: bool = False, progress: bool = False,
            rebuild: bool = False, oracle_cache: dict | None = None,
            oracle_options: dict | None = None) -> dict[str, list[dict]]:
    """Run every agent on the same stages and seeds: ``{name: run_episodes(...) records}``.

    Parameters
    ----------
    make_env : callable
        Builds a fresh iterative-tuning env (one per agent, so that no agent sees another's noise).
    agents : mapping
        ``name -> factory(env) -> agent``.
    episodes, seed, oracle, progress
        As in :func:`run_episodes`; the same ``seed`` for every agent gives every agent the same stages
        and noise streams.
    rebuild : bool
        Build each agent afresh (``factory(env)``) after every reset: needed when the tasks are different
        stages (``plant_seeds``, :class:`PlantSequence`).
    oracle_cache : dict or None
        Oracle costs by :func:`task_key`, used and filled in (None: a new one for this call).
    oracle_options : dict or None
        As in :func:`run_episodes`.

    Returns
    -------
    dict
        The records of each agent.
    """
    out: dict[str, list[dict]] = {}
    cache: dict = {} if oracle_cache is None else oracle_cache
    for name, factory in agents.items():
        env = make_env()
        out[name] = run_episodes(env, factory(env), episodes, seed=seed, oracle=oracle, progress=progress,
                                 oracle_cache=cache, rebuild=factory if rebuild else None,
                                 oracle_options=oracle_options)
        env.close()
    return out


def per_trial_table(results: Mapping[str, list[dict]]) -> list[dict]:
    """One row per agent and trial index: median and worst (largest) cost over the episodes.

    Parameters
    ----------
    results : mapping
        ``{name: records}`` as :func:`compare` returns them.

    Returns
    -------
    list of dict
        ``learner``, ``trial``, ``episodes``, ``median_normalized_cost``, ``worst_normalized_cost`` and, when
        the records carry ``oracle_cost``, ``median_vs_oracle`` and ``worst_vs_oracle`` (cost / oracle cost).
    """
    rows = []
    for name, records in results.items():
        for k in sorted({r["trial"] for r in records}):
            recs = [r for r in records if r["trial"] == k]
            norm = np.array([r["normalized_cost"] for r in recs])
            row: dict[str, Any] = {"learner": name, "trial": k, "episodes": len(recs),
                                   "median_normalized_cost": float(np.median(norm)),
                                   "worst_normalized_cost": float(np.max(norm))}
            if all("oracle_cost" in r for r in recs):
                ratio = np.array([r["cost"] / r["oracle_cost"] for r in recs])
                row.update(median_vs_oracle=float(np.median(ratio)), worst_vs_oracle=float(np.max(ratio)))
            rows.append(row)
    return rows


__all__ = ["PlantSequence", "compare", "per_trial_table", "run_episodes", "task_key"]
