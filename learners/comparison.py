"""The comparison loop: run any agent on an env, one trial per episode, and record each trial."""

from __future__ import annotations

import numbers
import time
from collections.abc import Sequence

import numpy as np


def _basis_signature(basis) -> tuple:
    """What makes two bases the same for a learner: kind, powers, differentiator time scale, length."""
    if hasattr(basis, "numerator"):
        tau = basis.tau if basis.tau is not None else basis.Ts
        return ("rational", tuple(basis.numerator), tuple(basis.denominator), None if tau is None else float(tau))
    return (type(basis).__name__, getattr(basis, "n_samples", None))


def _same_controller(a, b, Ts: float) -> bool:
    """Whether two discrete controllers have the same frequency response (to 1e-9 relative) on a grid of
    64 frequencies up to Nyquist: realisations of one controller may differ, its response may not."""
    w = np.geomspace(1e-3, 1.0, 64) * np.pi / Ts
    ha = np.asarray(a(np.exp(1j * w * Ts))).ravel()
    hb = np.asarray(b(np.exp(1j * w * Ts))).ravel()
    return bool(np.all(np.abs(ha - hb) <= 1e-9 * np.maximum(np.abs(ha), np.abs(hb))))


def check_agent_matches_env(agent, env) -> None:
    """Raise ValueError when ``agent`` was built for another env than ``env``: a different number of
    parameters, sample time Ts, basis (powers, tau), feedback controller or trial length N. Attributes the
    agent does not have are not checked (a learner without a model of the env, e.g. a random search,
    matches any).

    Parameters
    ----------
    agent : object
        The learner.
    env : gymnasium.Env
        The env it is to run on (possibly wrapped).

    Raises
    ------
    ValueError
        On a mismatch, naming both values and the remedy.
    """
    u = getattr(env, "unwrapped", env)
    name = getattr(agent, "name", type(agent).__name__)
    remedy = "build the learner for this env (e.g. Learner.for_env(env))"
    n_params = getattr(agent, "n_params", None)
    dim = int(np.prod(u.action_space.shape)) if getattr(u, "action_space", None) is not None else None
    if n_params is not None and dim is not None and int(n_params) != dim:
        raise ValueError(f"{name} has {n_params} parameters but this env's theta has {dim}; {remedy}")
    basis, env_basis = getattr(agent, "basis", None), getattr(u, "basis", None)
    ts = getattr(agent, "Ts", None) or getattr(basis, "Ts", None)
    env_ts = getattr(u, "Ts", None)
    if ts is not None and env_ts is not None and abs(float(ts) - float(env_ts)) > 1e-9 * float(env_ts):
        raise ValueError(f"{name} was built for Ts = {ts} s but this env runs at Ts = {env_ts} s; {remedy}")
    if basis is not None and env_basis is not None:
        if _basis_signature(basis) != _basis_signature(env_basis):
            raise ValueError(f"{name} learns with basis {basis!r} but this env applies {env_basis!r} "
                             f"(powers or tau differ); {remedy}")
    controller, env_controller = getattr(agent, "controller", None), getattr(u, "controller", None)
    if controller is not None and env_controller is not None and env_ts is not None:
        if not _same_controller(controller, env_controller, float(env_ts)):
            raise ValueError(f"{name} was built for another feedback controller than this env's (their "
                             f"frequency responses differ); {remedy}")
    n_samples = getattr(agent, "n_samples", None)
    if n_samples is not None and getattr(u, "N", None) is not None and int(n_samples) != int(u.N):
        raise ValueError(f"{name} learns from trials of N = {n_samples} samples but this env's trials have "
                         f"N = {u.N}; {remedy}")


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

    Parameters
    ----------
    env : gymnasium.Env
        The env.
    agent : object
        The learner (``reset``, ``act``, ``observe``).
    trials : int
        Number of trials, >= 1.
    seed : int or None
        Seed of the env's first reset.
    references : sequence of numpy.ndarray or None
        One reference (m) per trial, at least ``trials`` of them.
    progress : bool
        Show a tqdm progress bar.

    Returns
    -------
    list of dict
        One record per trial (see above).

    Raises
    ------
    ValueError
        If ``trials`` is not a positive integer, the agent does not match the env, or ``references`` is short.
    """
    if isinstance(trials, bool) or not isinstance(trials, numbers.Integral) or trials < 1:
        raise ValueError(f"trials must be a positive integer (number of trials), got {trials!r}")
    check_agent_matches_env(agent, env)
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
