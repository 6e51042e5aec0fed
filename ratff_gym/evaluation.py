"""What the simulator knows, for evaluation only: the one sanctioned door to the true plant.

A learner sees what an engineer sees (the controller, Ts, the basis, the weight and the measured
trials). Judging a learner needs more: the oracle (``learners.oracle``) fits theta on the true loop,
experiments report the noise floor ||S v||^2, benchmarks check against the true closed loop. They read
it here, and only here; nothing in a learner may import this module. Every function reads the env's
simulator at the time of the call, so the tests that replace it by a poisoned stand-in while a learner
acts (``tests/learners_common.py``) would catch a learner that called one.
"""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np

from .env import simulation_of
from .loop import ClosedLoop


def true_loop(env: gym.Env) -> ClosedLoop:
    """The env's true closed loop: the plant, the controller, S and SP.

    Parameters
    ----------
    env : gymnasium.Env
        A ``FlexibleStageEnv`` or a wrapper of one.

    Returns
    -------
    ClosedLoop
        The loop the trials run on (filters at the env's Ts).
    """
    return simulation_of(env).runner.loop


def feedback_error(env: gym.Env) -> np.ndarray:
    """The noise-free feedback-only error S r (m) of the env's current task.

    Parameters
    ----------
    env : gymnasium.Env
        A ``FlexibleStageEnv`` or a wrapper of one.

    Returns
    -------
    numpy.ndarray
        S r, float64 of the trial length N (read-only: shared with the env).
    """
    return simulation_of(env).task.Sr


def noise_free_cost(env: gym.Env, theta: np.ndarray) -> float:
    """||e||_W^2 (m^2) of one trial of ``theta`` on the current task without measurement noise and
    disturbance: the same simulation as ``env.step(theta)`` otherwise (inf for a diverged trial).

    Parameters
    ----------
    env : gymnasium.Env
        A ``FlexibleStageEnv`` or a wrapper of one (its generator is not used).
    theta : numpy.ndarray
        Feedforward parameters in the basis' physical units, length ``basis.n_params``.

    Returns
    -------
    float
        The noise-free weighted cost of the trial.
    """
    sim = simulation_of(env)
    theta = env.unwrapped.basis.check_theta(theta)
    clean = dataclasses.replace(sim.runner, noise_std=0.0, disturbance=None)
    return float(clean.run(theta, sim.task, np.random.default_rng(0))[2])


def noise_floor(env: gym.Env, noise_std: float, draws: int = 20, seed: int = 0) -> float:
    """Mean ||S v||^2 (m^2) of white measurement noise v of standard deviation ``noise_std`` (m) over
    ``draws`` trials of the env's length: the part of a measured cost no feedforward can remove.

    Parameters
    ----------
    env : gymnasium.Env
        A ``FlexibleStageEnv`` or a wrapper of one.
    noise_std : float
        Standard deviation of the noise (m).
    draws : int
        Number of noise realisations averaged.
    seed : int
        Seed of the noise generator.

    Returns
    -------
    float
        The mean unweighted ||S v||^2 (m^2).
    """
    S = true_loop(env).S
    v = noise_std * np.random.default_rng(seed).standard_normal((draws, env.unwrapped.N))
    return float(np.mean(np.sum(S.apply(v) ** 2, axis=1)))


__all__ = ["feedback_error", "noise_floor", "noise_free_cost", "true_loop"]
