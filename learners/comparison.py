"""The comparison loop: run any agent on an env, one trial per episode, and record each trial."""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np


def run(env, agent, trials: int, seed: int | None = None, references: Sequence[np.ndarray] | None = None,
        progress: bool = False) -> list[dict]:
    """Run ``trials`` trials of ``agent`` on ``env`` and return one record per trial.

    The agent is reset first, so trial 0 uses its start (theta = 0, feedback only, unless it was given
    another). ``seed`` seeds the env once, at the first reset (noise then continues from that stream,
    so a run is reproducible). ``references``: optional per-trial reference arrays (e.g. r1 for 48
    trials then r2); each is passed to ``env.reset(options={"reference": ...})``.

    Each record has ``trial``, ``cost`` (||e||_W^2 of that trial, m^2), ``normalized_cost``,
    ``reward``, ``theta`` (applied), ``update_s`` (wall time of the agent's update, s) and what the
    agent reported about its update.
    """
    if trials < 1:
        raise ValueError(f"trials must be positive, got {trials}")
    if references is not None and len(references) < trials:
        raise ValueError(f"references has {len(references)} entries for {trials} trials")
    agent.reset()
    records = []
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=trials, desc=getattr(agent, "name", type(agent).__name__), leave=False)
    for k in range(trials):
        options = {"reference": references[k]} if references is not None else None
        obs, _ = env.reset(seed=seed if k == 0 else None, options=options)
        theta = np.asarray(agent.act(obs), dtype=float)
        obs, reward, terminated, truncated, info = env.step(theta)
        start = time.perf_counter()
        agent.observe(obs, reward, terminated, truncated, info)
        elapsed = time.perf_counter() - start
        extra = {k2: v for k2, v in getattr(agent, "last_update", {}).items() if k2 != "update_s"}
        records.append({"trial": k, "cost": float(info["cost"]), "normalized_cost": float(info["normalized_cost"]),
                        "reward": float(reward), "theta": theta.copy(), "update_s": elapsed, **extra})
        if bar is not None:
            bar.update(1)
            bar.set_postfix(cost=f"{info['cost']:.3g}")
    if bar is not None:
        bar.close()
    return records
