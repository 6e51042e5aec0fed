"""RL on the iterative-tuning env: the SB3 wrapper that gives a policy the features of the last trial, and
the agent that runs a policy on these features through the shared loop (``learners.iterative``).

Both use :class:`learners.rl_features.TaskFeatures`, so a policy trained in the wrapper acts the same way
when the agent runs it on the raw env, next to IV and the other learners. Per task the first trial is
feedback only (theta = 0); from then on the policy's action is a step in the task's search coordinates
(see :mod:`learners.rl_features`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from .agent import check_observation
from .rl_features import FeatureOptions, TaskFeatures

__all__ = ["FeaturePolicyAgent", "IterativeFeatures", "is_iterative_env"]


def is_iterative_env(env) -> bool:
    """True when ``env`` (any wrapper of it) is a ``ratff_gym/IterativeTuning-v0`` env.

    Parameters
    ----------
    env : gymnasium.Env
        The env, possibly wrapped.

    Returns
    -------
    bool
        Whether ``env.unwrapped`` is an ``IterativeTuningEnv``.
    """
    from ratff_gym.iterative_env import IterativeTuningEnv

    return isinstance(getattr(env, "unwrapped", env), IterativeTuningEnv)


class IterativeFeatures(gym.Wrapper):
    """The iterative-tuning env as an SB3 algorithm needs it; the env itself is not changed.

    - Reset runs the task's first trial, feedback only (theta = 0), inside the wrapper and sets up the task's
      coordinates from it (:meth:`learners.rl_features.TaskFeatures.start`); an episode therefore has
      ``trials - 1`` steps, and SB3's timesteps count the trials the policy chose.
    - Action: a float32 step a in [-1, 1]^n (n = basis.n_params) in the task's search coordinates.
    - Observation: the float32 features of :class:`learners.rl_features.TaskFeatures` in [-5, 5].
    - Reward: the env's -log10(J/J_fb) of the trial, unchanged (it survives SB3's ``Monitor``).
    - Info: the env's (``cost``, ``normalized_cost``, ``theta``, ...); after reset also ``feedback_trial``,
      the info of the feedback-only trial.

    Parameters
    ----------
    env : gymnasium.Env
        A ``ratff_gym/IterativeTuning-v0`` env with at least two trials per task.
    **options
        :class:`learners.rl_features.FeatureOptions` (``step_scale``, ``mass_factor``, ``n_windows``,
        ``n_bands``).
    """

    def __init__(self, env: gym.Env, **options):
        super().__init__(env)
        if not is_iterative_env(env):
            raise ValueError(f"IterativeFeatures needs a ratff_gym/IterativeTuning-v0 env, got "
                             f"{type(env.unwrapped).__name__}")
        if env.unwrapped.trials < 2:
            raise ValueError(f"the env has trials={env.unwrapped.trials}; the policy needs at least 2 trials per "
                             "task (the first is feedback only)")
        self.options = FeatureOptions.from_dict(options)
        n = int(env.unwrapped.basis.n_params)
        self.n_params = n
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(n,), dtype=np.float32)
        self.observation_space = self.options.space(n)
        self.task: TaskFeatures | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start a task: reset the env, run its feedback-only first trial and set up the task's coordinates.


        Parameters
        ----------
        seed : int or None
            Seed passed to the env's reset.
        options : dict or None
            Reset options passed to the env.

        Returns
        -------
        tuple of (numpy.ndarray, dict)
            The float32 features after the first trial and the reset info plus ``feedback_trial`` (that trial's info).
        """
        _, info = self.env.reset(seed=seed, options=options)
        self.task = TaskFeatures.for_env(self.env, self.options)
        obs, _, _, _, first = self.env.step(np.zeros(self.n_params))
        self.task.start(obs["r"], obs["e"], obs["y"])
        return self.task.features(), {**info, "feedback_trial": first}

    def step(self, action):
        """Run one trial with the theta of a step ``action`` in the task's search coordinates.


        Parameters
        ----------
        action : array_like
            Step in [-1, 1]^n_params (dimensionless).

        Returns
        -------
        tuple
            (features, reward, terminated, truncated, info); the reward is the env's -log10(J/J_fb).

        Raises
        ------
        RuntimeError
            If called before :meth:`reset`.
        """
        if self.task is None:
            raise RuntimeError("call reset() before step()")
        theta = self.task.theta_of(action)
        obs, reward, terminated, truncated, info = self.env.step(theta)
        self.task.observe(obs["e"])
        return self.task.features(), float(reward), bool(terminated), bool(truncated), info


class FeaturePolicyAgent:
    """A policy on the features of :class:`IterativeFeatures` behind the shared agent interface, on the raw
    iterative-tuning env: trial 0 feedback only, then theta = the step the policy chooses.

    The agent holds what an engineer knows of one stage (basis, controller, Ts, weight, trials per task) and
    reads r, e and y from the observations; a new reference per task is fine, a new stage needs a new agent
    (``learners.iterative.compare(..., rebuild=True)``). A batched observation (a VecEnv's, rows on the same
    stage) gets one task per row.

    Parameters
    ----------
    basis, controller, Ts, weight, trials
        The stage as :class:`learners.rl_features.TaskFeatures` takes it.
    policy : callable
        ``policy(features, task) -> action`` in [-1, 1]^n.
    options : FeatureOptions or None
        The feature options (those the policy was trained with).
    name : str
        Name in tables.
    """

    def __init__(self, basis, controller, Ts: float, weight, trials: int, policy,
                 options: FeatureOptions | None = None, name: str = "feature policy"):
        self.stage = (basis, controller, float(Ts), weight, int(trials))
        self.policy = policy
        self.options = options or FeatureOptions()
        self.name = name
        self.reset()

    @classmethod
    def for_env(cls, env, policy, options: FeatureOptions | None = None, name: str = "feature policy"):
        """The agent for env's current stage (its public basis, controller, Ts, weight and trials only).

        Parameters
        ----------
        env : gymnasium.Env
            A ``ratff_gym/IterativeTuning-v0`` env (possibly wrapped).
        policy : callable
            ``policy(features, task) -> action`` in [-1, 1]^n_params.
        options : FeatureOptions or None
            Feature options; None: defaults.
        name : str
            Name of the agent in comparisons.

        Returns
        -------
        FeaturePolicyAgent
            The agent.

        Raises
        ------
        ValueError
            If ``env`` is not an iterative-tuning env.
        """
        if not is_iterative_env(env):
            raise ValueError(f"FeaturePolicyAgent acts on the raw ratff_gym/IterativeTuning-v0 env, got "
                             f"{type(getattr(env, 'unwrapped', env)).__name__}")
        u = env.unwrapped
        return cls(u.basis, u.controller, u.Ts, u.weight, u.trials, policy, options, name)

    @classmethod
    def gauss_newton(cls, env, **options) -> FeaturePolicyAgent:
        """The deterministic rule the features suggest: the prior model's Gauss-Newton step (the ``gn``
        features, clipped to the action box). No learning: the baseline an RL policy has to beat.

        Parameters
        ----------
        env : gymnasium.Env
            A ``ratff_gym/IterativeTuning-v0`` env.
        **options
            :class:`learners.rl_features.FeatureOptions` fields.

        Returns
        -------
        FeaturePolicyAgent
            The agent.
        """
        return cls.for_env(env, _gauss_newton, FeatureOptions.from_dict(options), "prior-model Gauss-Newton")

    @classmethod
    def rigid_body(cls, env, **options) -> FeaturePolicyAgent:
        """The rigid-body feedforward of the fitted mass in every trial after the first (u = 0: action 0, no
        step): what the coordinates give before any policy acts.

        Parameters
        ----------
        env : gymnasium.Env
            A ``ratff_gym/IterativeTuning-v0`` env.
        **options
            :class:`learners.rl_features.FeatureOptions` fields.

        Returns
        -------
        FeaturePolicyAgent
            The agent.
        """
        return cls.for_env(env, _no_step, FeatureOptions.from_dict(options), "fitted rigid body")

    @classmethod
    def from_model(cls, model, env, deterministic: bool = True, name: str | None = None) -> FeaturePolicyAgent:
        """An SB3 model trained on :class:`IterativeFeatures` (its saved feature options are used).

        Parameters
        ----------
        model : stable_baselines3.common.base_class.BaseAlgorithm
            The trained model.
        env : gymnasium.Env
            A ``ratff_gym/IterativeTuning-v0`` env.
        deterministic : bool
            Act with the policy's mean (no exploration noise).
        name : str or None
            Name of the agent; None: the model's class name.

        Returns
        -------
        FeaturePolicyAgent
            The agent.

        Raises
        ------
        ValueError
            If the model's observation space does not match the iterative features of env's basis.
        """
        options = FeatureOptions.from_dict(getattr(model, "ratff_wrapper", None))
        space = getattr(model, "observation_space", None)
        n = int(env.unwrapped.basis.n_params)
        if space is not None and space.shape != options.space(n).shape:
            raise ValueError(f"the model observes {space.shape} features, the iterative features of this basis "
                             f"are {options.space(n).shape}: was it trained with --env iterative?")
        return cls.for_env(env, _ModelPolicy(model, deterministic), options, name or type(model).__name__)

    @classmethod
    def load(cls, path: str | Path, env, algo: str | None = None, deterministic: bool = True,
             name: str | None = None) -> FeaturePolicyAgent:
        """Restore a model saved by ``ratff train-rl --env iterative``. Security: the zip is loaded with
        (cloud)pickle, which runs code of whoever wrote it; load only models you trust.

        Parameters
        ----------
        path : str or Path
            The model zip (the ``.zip`` suffix may be left off).
        env : gymnasium.Env
            A ``ratff_gym/IterativeTuning-v0`` env.
        algo : str or None
            The SB3 algorithm; None detects it with :func:`learners.rl.detect_algo`.
        deterministic : bool
            Act with the policy's mean (no exploration noise).
        name : str or None
            Name of the agent; None: the model's class name.

        Returns
        -------
        FeaturePolicyAgent
            The agent around the loaded (CPU) model.
        """
        from .rl import load_model

        return cls.from_model(load_model(path, algo), env, deterministic, name)

    def reset(self) -> None:
        """Forget the tasks (the policy is not changed)."""
        self.tasks: dict[int, TaskFeatures] = {}
        self.last_update: dict[str, Any] = {}

    def act(self, obs: dict, row: int = 0) -> np.ndarray:
        """theta of the next trial for one raw observation (of VecEnv row ``row``).

        Parameters
        ----------
        obs : dict
            Raw observation with ``r``, ``e``, ``y`` (m) and ``trial``.
        row : int
            VecEnv row (each row has its own task).

        Returns
        -------
        numpy.ndarray
            theta, shape (n_params,), in the basis' physical units (zeros in a task's first trial).

        Raises
        ------
        ValueError
            If the observation lacks ``trial`` or a trial arrives without its task's first trial.
        """
        r, e, y = check_observation(obs)
        if "trial" not in obs:
            raise ValueError("observation lacks 'trial': FeaturePolicyAgent acts on ratff_gym/IterativeTuning-v0")
        trial = int(np.asarray(obs["trial"]).reshape(-1)[0])
        basis, controller, Ts, weight, trials = self.stage
        if trial == 0:
            self.tasks[row] = TaskFeatures(basis, controller, Ts, weight, trials, self.options)
            return np.zeros(int(basis.n_params))
        task = self.tasks.get(row)
        if task is None:
            raise ValueError(f"observation of trial {trial} without the task's first trial: reset the env and "
                             "the agent together")
        if trial == 1:
            task.start(r, e, y)
        else:
            task.observe(e)
        return task.theta_of(self.policy(task.features(), task))

    def observe(self, obs: dict, reward: float, terminated: bool, truncated: bool, info: dict) -> None:
        """Record the trial (no learning: the policy is frozen).

        Parameters
        ----------
        obs : dict
            The observation after the trial.
        reward : float
            The trial's reward (unused).
        terminated, truncated : bool
            Episode flags (unused).
        info : dict
            The trial's info (unused).
        """
        check_observation(obs)
        self.last_update = {"learning": False}

    def predict(self, observation: dict, state=None, episode_start=None, deterministic: bool = True):
        """stable-baselines3 policy interface on the raw env: (theta, state); a batched observation (a
        VecEnv's, ``'r'`` of shape (n_envs, N)) gets one row of theta per env, each row its own task.

        Parameters
        ----------
        observation : dict
            Raw observation, single or batched.
        state : object
            Recurrent state, returned unchanged.
        episode_start : object
            Unused (tasks start at ``trial == 0``).
        deterministic : bool
            Unused (set when the agent is built).

        Returns
        -------
        tuple of (numpy.ndarray, object)
            theta, shape (n_params,) or (n_envs, n_params), and ``state``.
        """
        r = np.asarray(observation["r"])
        if r.ndim == 2:
            rows = [{k: np.asarray(v)[i] for k, v in observation.items()} for i in range(r.shape[0])]
            return np.stack([self.act(o, i) for i, o in enumerate(rows)]), state
        return self.act(observation), state


def _gauss_newton(features: np.ndarray, task: TaskFeatures) -> np.ndarray:
    return task.gauss_newton_action()


def _no_step(features: np.ndarray, task: TaskFeatures) -> np.ndarray:
    return np.zeros(task.n)


class _ModelPolicy:
    """An SB3 model's (deterministic) action for a feature vector."""

    def __init__(self, model, deterministic: bool):
        self.model, self.deterministic = model, bool(deterministic)

    def __call__(self, features: np.ndarray, task: TaskFeatures) -> np.ndarray:
        action, _ = self.model.predict(features, deterministic=self.deterministic)
        return np.asarray(action, dtype=float).reshape(-1)
