"""The interface every learner shares, and the measurement checks they all need.

An agent is deterministic: ``act(obs)`` gives the theta of the next trial, ``observe(...)`` learns from
the trial just run, ``reset()`` forgets everything. ``predict`` is the stable-baselines3 policy call, so
``stable_baselines3.common.evaluation.evaluate_policy`` accepts any agent like an RL model.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np


def check_observation(obs: Any, n: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(r, e, y) of an env observation as float64 arrays; ValueError when a key is missing, the
    arrays are not 1-D of one length (``n`` if given) or contain NaN/inf."""
    if not isinstance(obs, dict):
        raise ValueError(f"observation must be a dict with keys 'r', 'e', 'y', got {type(obs).__name__}")
    missing = {"r", "e", "y"} - set(obs)
    if missing:
        raise ValueError(f"observation lacks {sorted(missing)}")
    arrays = []
    for key in ("r", "e", "y"):
        a = np.asarray(obs[key], dtype=float)
        if a.ndim != 1:
            raise ValueError(f"observation['{key}'] must be 1-D, got shape {a.shape}")
        if not np.all(np.isfinite(a)):
            bad = np.flatnonzero(~np.isfinite(a))[:5]
            raise ValueError(f"observation['{key}'] contains NaN or inf (first at samples {bad})")
        arrays.append(a)
    lengths = {a.size for a in arrays}
    if len(lengths) != 1:
        raise ValueError(f"observation arrays differ in length: r {arrays[0].size}, e {arrays[1].size}, "
                         f"y {arrays[2].size}")
    if n is not None and arrays[0].size != n:
        raise ValueError(f"observation has {arrays[0].size} samples, the agent was built for {n}")
    return arrays[0], arrays[1], arrays[2]


def predict_with(act, observation: Any, state=None) -> tuple[np.ndarray, Any]:
    """The stable-baselines3 policy call ``(action, state)`` of any agent, given its ``act``.

    The one implementation behind every agent's ``predict`` (``Agent``, ``BlackBoxAgent``, ``RLAgent``), so
    that ``stable_baselines3.common.evaluation.evaluate_policy`` accepts each of them like an RL model. A
    single observation (a dict of 1-D arrays, as the env gives it) gets ``act(observation)``; a batched one
    (a dict whose ``'r'`` has shape (n_envs, N), as a VecEnv gives it) is split into rows and gets one row of
    theta per environment, shape (n_envs, n_params). ``state`` is passed through unchanged (the agents have
    no recurrent state).

    Parameters
    ----------
    act : callable
        The agent's ``act(obs) -> theta`` for one observation.
    observation : dict
        One observation or a batch of them.
    state : Any
        Passed through.

    Returns
    -------
    (numpy.ndarray, Any)
        theta (float64, 1-D for one observation, 2-D for a batch) and ``state``.
    """
    r = np.asarray(observation["r"]) if isinstance(observation, dict) and "r" in observation else None
    if r is not None and r.ndim == 2:
        rows = [{k: np.asarray(v)[i] for k, v in observation.items()} for i in range(r.shape[0])]
        return np.stack([np.asarray(act(o), dtype=float) for o in rows]), state
    return np.asarray(act(observation), dtype=float), state


class Agent:
    """Base class of the feedforward learners: holds theta and the trial-level safeguard.

    Subclasses implement ``_update(r, e, y, theta_applied, info) -> (theta_next, record)``.

    Safeguard (every iterative learner): when a trial on the same task costs more than
    ``reject_factor`` times the best trial so far, the agent goes back to the best theta and halves its
    learning gain; the record says so (``rejected``). Costs of different tasks are not compared.
    """

    name = "agent"

    def __init__(self, n_params: int, theta0: np.ndarray | None = None, gain: float = 1.0,
                 reject_factor: float = 2.0):
        if not 0 < gain <= 1:
            raise ValueError(f"gain must be in (0, 1], got {gain}")
        self.n_params = int(n_params)
        self.theta0 = np.zeros(self.n_params) if theta0 is None else np.array(theta0, dtype=float)
        if self.theta0.shape != (self.n_params,) or not np.all(np.isfinite(self.theta0)):
            raise ValueError(f"theta0 must be a finite vector of length {self.n_params}")
        self.initial_gain = float(gain)
        self.reject_factor = float(reject_factor)
        self.reset()

    # ------------------------------------------------------------------ interface
    def reset(self) -> None:
        """Forget all data; the next trial uses theta0."""
        self.theta = self.theta0.copy()
        self.gain = self.initial_gain
        self.last_update: dict[str, Any] = {}
        self._task: np.ndarray | None = None
        self._best: tuple[float, np.ndarray] | None = None
        self._on_reset()

    def act(self, obs: dict) -> np.ndarray:
        """theta for the next trial (obs is the reset observation; only r is read)."""
        check_observation(obs)
        return self.theta.copy()

    def observe(self, obs: dict, reward: float, terminated: bool, truncated: bool, info: dict) -> None:
        """Learn from a finished trial: obs holds the measured r, e, y; info['theta'] (if present) the
        theta that was applied, info['cost'] the measured cost."""
        r, e, y = check_observation(obs)
        self._check_trial_length(r.size)
        applied = np.asarray(info.get("theta", self.theta), dtype=float)
        start = time.perf_counter()
        if self._task is None or self._task.shape != r.shape or not np.array_equal(self._task, r):
            self._task = r.copy()
            self._best = None
            self._on_new_task(r)
        cost = float(info["cost"]) if "cost" in info else float(np.sum(e * e))
        record: dict[str, Any] = {"rejected": False}
        if self._best is not None and np.isfinite(self._best[0]) and not cost <= self.reject_factor * self._best[0]:
            self.theta = self._best[1].copy()
            self.gain *= 0.5
            record.update(rejected=True, gain=self.gain, status="trial cost rose: back to best theta, gain halved")
        else:
            if self._best is None or cost < self._best[0]:
                self._best = (cost, applied.copy())
            target, rec = self._update(r, e, y, applied, info)
            record.update(rec)
            step = self.gain * (target - applied)
            self.theta = applied + step
            record["gain"] = self.gain
        record["update_s"] = time.perf_counter() - start
        self.last_update = record

    def predict(self, observation: dict, state=None, episode_start=None, deterministic: bool = True):
        """stable-baselines3 policy interface: (action, state); see :func:`predict_with`."""
        return predict_with(self.act, observation, state)

    def prepare_task(self, r: np.ndarray) -> None:
        """Build the per-task cache for reference r (m), as ``observe`` does when the reference changes.

        Parameters
        ----------
        r : numpy.ndarray
            The task's reference, float64 of the trial length N.
        """
        self._on_new_task(r)

    #: Trial length N (samples) this learner learns from: fixed by its first observation (or set by the
    #: caller) and kept across ``reset``; an observation of another length is refused.
    n_samples: int | None = None

    def _check_trial_length(self, n: int) -> None:
        if self.n_samples is None:
            self.n_samples = int(n)
        elif n != self.n_samples:
            raise ValueError(f"observation has {n} samples but {self.name} learns from trials of N = "
                             f"{self.n_samples} samples (built for another env?); make a new learner for "
                             "this env")

    # ------------------------------------------------------------------ hooks
    def _on_reset(self) -> None:
        """Clear subclass memory."""

    def _on_new_task(self, r: np.ndarray) -> None:
        """Called when the reference changes (and on the first trial)."""

    def _update(self, r, e, y, theta, info) -> tuple[np.ndarray, dict]:
        raise NotImplementedError
