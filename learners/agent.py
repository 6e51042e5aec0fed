"""The interface every learner shares, the trial-level safeguard of the iterative ones, and the
measurement checks they all need.

- :class:`Learner`: the protocol (``act`` / ``observe`` / ``reset``, and ``predict``, the one
  stable-baselines3 policy call, so ``stable_baselines3.common.evaluation.evaluate_policy`` accepts any
  learner like an RL model). A learner is deterministic: ``act(obs)`` gives the theta of the next trial,
  ``observe(...)`` learns from the trial just run, ``reset()`` forgets everything.
- :class:`Safeguard`: back to the best theta when a trial on the same task costs far more than the best.
- :class:`Agent`: the base of the iterative learners (IV, ILC): a :class:`Learner` that holds theta, moves
  it by a gain towards its subclass' update and applies the :class:`Safeguard`.
- :func:`check_observation`, :func:`trial_cost`: what every learner checks and reads of a trial.
"""

from __future__ import annotations

import abc
import time
from typing import Any

import numpy as np


def check_observation(obs: Any, n: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(r, e, y) of an env observation as float64 arrays.

    Parameters
    ----------
    obs : dict
        The observation, with keys ``r``, ``e``, ``y`` (m).
    n : int, optional
        The trial length the arrays must have.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray, numpy.ndarray)
        r, e and y.

    Raises
    ------
    ValueError
        A key is missing, the arrays are not 1-D of one length (``n`` if given) or contain NaN/inf.
    """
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


def trial_cost(e: np.ndarray, info: dict) -> float:
    """The measured cost of a trial: ``info["cost"]`` (||e||_W^2, m^2) when the env reports it, else
    ||e||^2 of the measured error.

    Parameters
    ----------
    e : numpy.ndarray
        The trial's measured error (m).
    info : dict
        The trial's info dict.

    Returns
    -------
    float
        The cost (m^2; inf for a diverged trial).
    """
    return float(info["cost"]) if "cost" in info else float(np.sum(e * e))


def predict_with(act, observation: Any, state=None) -> tuple[np.ndarray, Any]:
    """The stable-baselines3 policy call ``(action, state)`` of any agent, given its ``act``.

    The implementation of :meth:`Learner.predict`, the ``predict`` of every learner, so that
    ``stable_baselines3.common.evaluation.evaluate_policy`` accepts each of them like an RL model. A single
    observation (a dict of 1-D arrays, as the env gives it) gets ``act(observation)``; a batched one (a dict
    whose ``'r'`` has shape (n_envs, N), as a VecEnv gives it) is split into rows and gets one row of theta
    per environment, shape (n_envs, n_params). ``state`` is passed through unchanged (the learners have no
    recurrent state).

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


class Learner(abc.ABC):
    """The protocol of every learner: ``reset``, ``act``, ``observe`` (Gymnasium's step outputs) and
    ``predict`` (stable-baselines3's policy call, the same for all: :func:`predict_with`).

    The comparison loop (``learners.run``) calls ``reset()`` once, then per trial ``act(obs)`` with the
    reset observation and ``observe(...)`` with what ``env.step`` returned. A learner reads only what an
    engineer knows (the env's controller, Ts, basis and weight, and the measured trials), never the true
    plant. ``last_update`` is a dict describing the last ``observe`` (empty before the first).
    """

    name = "learner"
    last_update: dict[str, Any]

    @abc.abstractmethod
    def reset(self) -> None:
        """Forget all data: the next trial is the learner's first."""

    @abc.abstractmethod
    def act(self, obs: dict) -> np.ndarray:
        """theta (float64, the basis' physical units) for the next trial.

        Parameters
        ----------
        obs : dict
            The env's observation after ``reset``: ``r`` (m), and ``e``, ``y`` (zeros).

        Returns
        -------
        numpy.ndarray
            The parameters to apply.
        """

    @abc.abstractmethod
    def observe(self, obs: dict, reward: float, terminated: bool, truncated: bool, info: dict) -> None:
        """Learn from a finished trial (the outputs of ``env.step``).

        Parameters
        ----------
        obs : dict
            The measured ``r``, ``e``, ``y`` (m).
        reward : float
            -cost / feedback-only cost.
        terminated, truncated : bool
            Gymnasium's episode flags (every trial is one episode).
        info : dict
            The trial's info: ``theta`` (applied), ``cost`` (m^2), ``normalized_cost``, ...
        """

    def predict(self, observation: dict, state=None, episode_start=None, deterministic: bool = True):
        """stable-baselines3 policy interface: (theta, state), one row of theta per environment for a
        batched observation; see :func:`predict_with`. ``episode_start`` and ``deterministic`` are
        accepted for SB3's signature (every learner acts deterministically).

        Parameters
        ----------
        observation : dict
            Raw observation, single or batched (``'r'`` of shape (n_envs, N)).
        state : object
            Recurrent state, returned unchanged.
        episode_start : object
            Unused.
        deterministic : bool
            Unused.

        Returns
        -------
        tuple of (numpy.ndarray, object)
            theta, shape (n_params,) or (n_envs, n_params), and ``state``.
        """
        return predict_with(self.act, observation, state)


class Safeguard:
    """The trial-level safeguard of the iterative learners: it remembers the best trial of the current
    task, and rejects a trial that costs more than ``reject_factor`` times it (the caller then goes back to
    the best theta). Costs of different tasks are not compared: :meth:`new_task` forgets the best.

    Parameters
    ----------
    reject_factor : float
        How many times the best cost a trial may cost before it is rejected.
    """

    def __init__(self, reject_factor: float = 2.0):
        self.reject_factor = float(reject_factor)
        self.best: tuple[float, np.ndarray] | None = None

    def new_task(self) -> None:
        """Forget the best trial (a new task, or a reset)."""
        self.best = None

    def rejects(self, cost: float, applied: np.ndarray) -> bool:
        """Whether the trial of ``applied`` with ``cost`` (m^2) is rejected; if not, it becomes the best
        when it is cheaper than the best so far.

        Parameters
        ----------
        cost : float
            The trial's measured cost (m^2).
        applied : numpy.ndarray
            The theta the trial applied.

        Returns
        -------
        bool
            True when the trial cost more than ``reject_factor`` times the best (finite) cost so far.
        """
        if self.best is not None and np.isfinite(self.best[0]) and not cost <= self.reject_factor * self.best[0]:
            return True
        if self.best is None or cost < self.best[0]:
            self.best = (cost, np.array(applied, dtype=float))
        return False

    @property
    def best_theta(self) -> np.ndarray | None:
        """theta of the best trial of the current task (a copy; None before the first)."""
        return None if self.best is None else self.best[1].copy()


class Agent(Learner):
    """Base class of the iterative feedforward learners: holds theta, moves it by ``gain`` towards the
    subclass' update, and applies a :class:`Safeguard`.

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
        self.safeguard = Safeguard(reject_factor)
        self.reset()

    @property
    def reject_factor(self) -> float:
        """The safeguard's factor: a trial may cost that many times the best before it is rejected."""
        return self.safeguard.reject_factor

    # ------------------------------------------------------------------ interface
    def reset(self) -> None:
        """Forget all data; the next trial uses theta0."""
        self.theta = self.theta0.copy()
        self.gain = self.initial_gain
        self.last_update: dict[str, Any] = {}
        self._task: np.ndarray | None = None
        self.safeguard.new_task()
        self._on_reset()

    def act(self, obs: dict) -> np.ndarray:
        """theta for the next trial (obs is the reset observation; only r is read).

        Parameters
        ----------
        obs : dict
            The reset observation (``r``, ``e``, ``y`` in m).

        Returns
        -------
        numpy.ndarray
            theta, shape (n_params,), in the basis' physical units (a copy).
        """
        check_observation(obs)
        return self.theta.copy()

    def observe(self, obs: dict, reward: float, terminated: bool, truncated: bool, info: dict) -> None:
        """Learn from a finished trial: obs holds the measured r, e, y; info['theta'] (if present) the
        theta that was applied, info['cost'] the measured cost.

        Parameters
        ----------
        obs : dict
            The trial's observation (``r``, ``e``, ``y`` in m).
        reward : float
            The env's reward (unused).
        terminated, truncated : bool
            Episode flags (unused).
        info : dict
            The trial's info (``theta`` applied, ``cost`` in m^2).
        """
        r, e, y = check_observation(obs)
        self._check_trial_length(r.size)
        applied = np.asarray(info.get("theta", self.theta), dtype=float)
        start = time.perf_counter()
        if self._task is None or self._task.shape != r.shape or not np.array_equal(self._task, r):
            self._task = r.copy()
            self.safeguard.new_task()
            self._on_new_task(r)
        record: dict[str, Any] = {"rejected": False}
        if self.safeguard.rejects(trial_cost(e, info), applied):
            self.theta = self.safeguard.best_theta
            self.gain *= 0.5
            record.update(rejected=True, gain=self.gain, status="trial cost rose: back to best theta, gain halved")
        else:
            target, rec = self._update(r, e, y, applied, info)
            record.update(rec)
            step = self.gain * (target - applied)
            self.theta = applied + step
            record["gain"] = self.gain
        record["update_s"] = time.perf_counter() - start
        self.last_update = record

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
