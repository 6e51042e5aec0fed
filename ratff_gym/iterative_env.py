"""The iterative-tuning environment: one episode is one task of K trials on one stage.

The one-trial env (:class:`ratff_gym.env.FlexibleStageEnv`) makes every trial an episode, so a policy acts
knowing only the reference. Here the policy sees what an iterative learner (IV, ILC) knows before choosing
the next theta - the last trial's measured error and output and the theta that produced them - so RL and
black-box agents get the same information as IV and every learner runs through the same loop.

The env wraps a ``FlexibleStageEnv`` built from the same keyword arguments (stage, plant/controller,
basis, noise, reference, ...), so any stage the single env accepts, including a stage family drawn at
each reset (``plant_seed``), works here unchanged.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .env import FlexibleStageEnv

#: Trials per task (episode length) by default.
DEFAULT_TRIALS = 10
#: The normalised cost J/J_fb is clipped to this range before the reward -log10(J/J_fb) is formed: the
#: reward lies in [-3, 12] (0: feedback only; a diverged trial gets -3).
REWARD_RATIO_RANGE = (1e-12, 1e3)
#: The observed theta lies in a Box of this many times the action bounds (a theta outside it, which the
#: action Box allows, is clipped in the observation; ``info["theta"]`` keeps the applied value).
THETA_OBS_FACTOR = 1e6
#: Reset options this env handles itself; every other key is refused.
RESET_OPTIONS = ("reference", "plant_seed")


def log_cost_reward(normalized_cost: float, diverged: bool = False) -> float:
    """The reward of one trial: -log10 of its normalised cost J/J_fb clipped to ``REWARD_RATIO_RANGE``.

    Parameters
    ----------
    normalized_cost : float
        The trial's ||e||_W^2 divided by the task's noise-free feedback-only cost.
    diverged : bool
        True for a diverged trial (it gets the worst reward, -3).

    Returns
    -------
    float
        The reward: 0 for feedback only, 1 per decade of improvement, at most 12.
    """
    lo, hi = REWARD_RATIO_RANGE
    ratio = float(normalized_cost)
    if diverged or not np.isfinite(ratio):
        ratio = hi
    return float(-np.log10(np.clip(ratio, lo, hi)))


class IterativeTuningEnv(gym.Env):
    """Iterative feedforward tuning: one episode is one task of ``trials`` trials on one stage.

    ## Stage
    Every keyword argument other than ``trials`` and ``plant_seeds`` builds the inner
    :class:`ratff_gym.env.FlexibleStageEnv` (``stage``, ``plant``, ``controller``, ``basis``, ``noise_std``,
    ``reference``, ...), which runs the trials; it is public as ``stage_env`` (for evaluation, e.g.
    ``learners.oracle(env.unwrapped.stage_env)``). With ``reference="random"`` each episode gets a new move.
    ``plant_seeds``: a non-empty sequence of non-negative integers (e.g. ``range(1000)``); at each reset one is
    drawn from the env's generator and passed to the inner env as ``reset(options={"plant_seed": k})``, so with
    ``stage="random"`` every episode is a new stage of the random family. ``reset(options={"plant_seed": k})``
    chooses one directly. An inner env that does not support ``plant_seed`` makes reset raise ValueError.

    ## Action
    theta of the next trial, exactly as in the one-trial env (float64 Box of ``basis.n_params``,
    physical units, bounds from priors; a finite theta outside them is applied as given).

    ## Observation
    What an iterative learner knows before choosing theta, a Dict of float64 arrays: ``r`` (N, m) the task's
    reference, ``e`` and ``y`` (N, m) the previous trial's measured error and output (zeros before the first
    trial), ``theta`` (n_params) the theta that trial applied (zeros before the first trial), ``trial`` (1,)
    the number of trials run in this episode (0 after reset, ``trials`` in the last observation).

    ## Reward
    ``-log10(J/J_fb)`` per trial (see :func:`log_cost_reward`): J the trial's measured ||e||_W^2 and J_fb the
    task's noise-free feedback-only cost, the ratio clipped to [1e-12, 1e3], so the reward lies in [-3, 12]:
    0 for feedback only, +1 per decade of improvement, -3 for a diverged trial. Unlike the one-trial env's
    raw -J/J_fb (about -1e-8 for a good learner), it survives the 6-decimal rounding of SB3's ``Monitor``
    and gives every decade of improvement the same weight. The raw ratio stays in ``info``.

    ## Episode end
    ``terminated`` is always False (there is no goal state); ``truncated=True`` after ``trials`` trials.
    Stepping again before ``reset`` raises RuntimeError.

    ## Info
    After reset: ``feedback_cost`` (m^2), ``plant_seed`` (or None). After step: everything the one-trial env
    reports (``cost``, ``normalized_cost``, ``theta``, ``f``, ``diverged``, ...) plus ``raw_reward`` (the
    one-trial env's -J/J_fb), ``trial`` (index of the trial just run, from 0) and ``plant_seed``.

    ## Vector envs
    ``gym.make_vec`` gives a ``SyncVectorEnv`` (or ``AsyncVectorEnv``) of these envs; row i seeded with
    ``seed + i`` reproduces the single env with that seed. The rows of a batch may be different stages, so
    their trials are run one by one.
    """

    metadata = FlexibleStageEnv.metadata

    def __init__(self, trials: int = DEFAULT_TRIALS, plant_seeds: Sequence[int] | None = None, **stage_kwargs):
        if isinstance(trials, bool) or not isinstance(trials, int | np.integer) or trials < 1:
            raise ValueError(f"trials must be a positive integer (trials per task), got {trials!r}")
        self.trials = int(trials)
        self.plant_seeds = _check_plant_seeds(plant_seeds)
        self.stage_env = FlexibleStageEnv(**stage_kwargs)
        self.render_mode = self.stage_env.render_mode
        inner = self.stage_env
        self.action_space = inner.action_space
        n = inner.basis.n_params
        self._theta_bound = THETA_OBS_FACTOR * np.asarray(inner.action_space.high, dtype=np.float64)
        self.observation_space = spaces.Dict({
            **{k: inner.observation_space[k] for k in ("r", "e", "y")},
            "theta": spaces.Box(-self._theta_bound, self._theta_bound, shape=(n,), dtype=np.float64),
            "trial": spaces.Box(0.0, float(self.trials), shape=(1,), dtype=np.float64),
        })
        self._trial: int | None = None
        self._plant_seed: int | None = None
        self._obs: dict[str, np.ndarray] | None = None

    # ------------------------------------------------------------------ what learners may read
    @property
    def Ts(self) -> float:
        """Sample time (s)."""
        return self.stage_env.Ts

    @property
    def N(self) -> int:
        """Trial length (samples)."""
        return self.stage_env.N

    @property
    def basis(self):
        """The feedforward basis (bound to Ts)."""
        return self.stage_env.basis

    @property
    def controller(self):
        """The feedback controller C_fb (discrete python-control system at Ts)."""
        return self.stage_env.controller

    @property
    def weight(self):
        """W of the cost ||e||_W^2."""
        return self.stage_env.weight

    @property
    def reference(self) -> np.ndarray:
        """The current task's reference r (m), read-only."""
        return self.stage_env.reference

    @property
    def feedback_cost(self) -> float:
        """Noise-free feedback-only cost of the current task (m^2)."""
        return self.stage_env.feedback_cost

    @property
    def plant_seed(self) -> int | None:
        """The plant seed of the current episode (None when none was given)."""
        return self._plant_seed

    # ------------------------------------------------------------------ Gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode: a task of ``trials`` trials on the stage env (reset with the same seed and options).

        Parameters
        ----------
        seed : int or None, optional
            Seed passed to the stage env's reset.
        options : dict or None, optional
            ``"reference"`` (m) and ``"plant_seed"``, as the stage env takes them; without ``"plant_seed"`` one
            is drawn from ``plant_seeds`` when given. Other keys are refused.

        Returns
        -------
        dict
            Observation: "r", "e", "y" (m; e and y zero), "theta" (zeros, shape (n_params,)) and "trial" ([0]).
        dict
            The stage env's info with "plant_seed" (None when none was used).

        Raises
        ------
        ValueError
            For an unknown option, or a plant seed the stage env refuses.
        """
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - set(RESET_OPTIONS)
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; supported: {list(RESET_OPTIONS)}")
        self._trial = None
        if "plant_seed" not in options and self.plant_seeds is not None:
            options["plant_seed"] = int(self.plant_seeds[int(self.np_random.integers(len(self.plant_seeds)))])
        plant_seed = options.get("plant_seed")
        try:
            obs, info = self.stage_env.reset(seed=seed, options=options or None)
        except ValueError as exc:
            if plant_seed is None:
                raise
            raise ValueError(f"the stage env refused reset option plant_seed={plant_seed!r} ({exc}); "
                             "plant seeds need a FlexibleStageEnv that supports them (stage='random')") from exc
        self._plant_seed = None if plant_seed is None else int(plant_seed)
        self._trial = 0
        self._obs = {**obs, "theta": np.zeros(self.basis.n_params), "trial": np.zeros(1)}
        return _copy(self._obs), {**info, "plant_seed": self._plant_seed}

    def step(self, action):
        """Run the next trial of the episode with feedforward parameters ``action``.

        Parameters
        ----------
        action : numpy.ndarray
            Feedforward parameters theta, shape (n_params,), in the basis' units.

        Returns
        -------
        dict
            Observation: this trial's "r", "e", "y" (m), the applied "theta" (clipped to the observation Box)
            and "trial" (trials done).
        float
            Reward :func:`log_cost_reward` of the trial's normalised cost.
        bool
            terminated, always False.
        bool
            truncated, True after the episode's last trial.
        dict
            The stage env's info with "raw_reward", "trial" (index of this trial) and "plant_seed".

        Raises
        ------
        RuntimeError
            Before ``reset`` or after the episode's last trial.
        ValueError
            For an invalid action (as the stage env).
        """
        if self._trial is None:
            raise RuntimeError("call reset() before step()")
        if self._trial >= self.trials:
            raise RuntimeError(f"the episode ended after {self.trials} trials; call reset() to start a new task")
        obs, raw_reward, _, _, info = self.stage_env.step(action)
        info = {**info, "raw_reward": float(raw_reward), "trial": self._trial, "plant_seed": self._plant_seed}
        reward = log_cost_reward(info["normalized_cost"], bool(info.get("diverged", False)))
        self._trial += 1
        theta = np.clip(np.asarray(info["theta"], dtype=np.float64), -self._theta_bound, self._theta_bound)
        self._obs = {**obs, "theta": theta,
                     "trial": np.array([float(self._trial)])}
        return _copy(self._obs), reward, False, bool(self._trial >= self.trials), info

    def render(self):
        return self.stage_env.render()

    def close(self):
        self.stage_env.close()


def _copy(obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {k: np.array(v, dtype=np.float64) for k, v in obs.items()}


def _check_plant_seeds(plant_seeds) -> Sequence[int] | None:
    if plant_seeds is None:
        return None
    if isinstance(plant_seeds, int | np.integer | str | bytes):
        raise ValueError(f"plant_seeds must be a sequence of seeds such as range(100), got {plant_seeds!r} "
                         "(for one fixed plant pass plant_seed= to the stage, or reset(options={'plant_seed': k}))")
    seeds = plant_seeds if isinstance(plant_seeds, range) else tuple(plant_seeds)
    if len(seeds) == 0:
        raise ValueError("plant_seeds is empty; give at least one seed")
    if not isinstance(seeds, range):
        for k in seeds:
            if isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 0:
                raise ValueError(f"plant_seeds must be non-negative integers, got {k!r}")
        seeds = tuple(int(k) for k in seeds)
    elif seeds.start < 0 or seeds[-1] < 0:
        raise ValueError(f"plant_seeds must be non-negative integers, got {plant_seeds!r}")
    return seeds


__all__ = ["DEFAULT_TRIALS", "IterativeTuningEnv", "REWARD_RATIO_RANGE", "log_cost_reward"]
