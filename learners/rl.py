"""Reinforcement-learning baseline: stable-baselines3 wrappers for the env and an agent around a trained model.

The env itself is not changed. ``wrap_for_sb3(env)`` stacks three wrappers that give an SB3 algorithm what it
needs, each documented below:

- :class:`NormalizedThetaAction`: a float32 action ``a`` in [-1, 1]^n, mapped to theta by :class:`ThetaMap`,
  whose scales come from physical priors only (a mass range, a resonance range and the basis' Ts), never
  from a solution found by another learner.
- :class:`TrialFeatures`: a small float32 feature vector instead of the Dict of three length-N signals.
- :class:`LogCostReward`: the learning reward ``-log10(normalized_cost)``, clipped to a bounded range; the
  raw reward and cost stay in ``info`` so that the comparison loop keeps reporting raw costs.

One trial is one episode and the policy acts at reset, before anything of this task has been measured. With
a fixed task (the default stage) the observation at reset is therefore constant and the problem is a
continuous-armed bandit: the agent learns one theta. With ``reference="random"`` the reset observation
describes the task (the features of r) and the policy learns a map from task to theta.

:class:`RLAgent` puts a trained SB3 model behind the shared agent interface (act, observe, reset, predict) so
that ``learners.run`` compares it trial by trial with IV, ILC and CMA-ES on the raw env.
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .agent import Learner, check_observation
from .coordinates import prior_ranges
from .rl_algos import ALGORITHMS, algorithm_class

#: Default physical priors of the action map: the total moving mass lies between 1 kg and 100 kg and the
#: flexible dynamics that feedforward should handle lie between 50 Hz and 1 kHz. These describe a class of
#: precision motion stages (the built-in wafer stage has 15 kg and 180/220 Hz); they are not fitted to it.
DEFAULT_MASS_RANGE = (1.0, 100.0)
DEFAULT_RESONANCE_RANGE_HZ = (50.0, 1000.0)

#: Bounds of the learning reward -log10(normalized cost): cost ratios are clipped to [1e-12, 1e3], so the
#: reward lies in [-3, 12] (0: feedback only; a diverged trial gets -3).
REWARD_RATIO_RANGE = (1e-12, 1e3)

#: Typical magnitudes of a precision stage's move (m, m/s, m/s^2, m/s^3, m/s^4) that normalise the reference
#: features: peak |xi^k r| / typical is reported on a log10 scale.
TYPICAL_MOVE = (1.0, 1.0, 10.0, 1e3, 1e5)
#: RMS error (m) that maps to error feature 0; one unit of the feature is three decades.
TYPICAL_ERROR = 1e-6
#: Floor of the RMS error (m) in the features: an unmeasured (zero) error maps to (log10(floor) + 6) / 3 = -3.
ERROR_FLOOR = 1e-15
#: Bound of every feature (the Box is [-5, 5]); features are clipped to it.
FEATURE_BOUND = 5.0

# ---------------------------------------------------------------------------------------------- action map
@dataclass(frozen=True)
class ThetaMap:
    """The map a in [-1, 1]^n -> theta (physical units) of the RL and black-box baselines.

    For each parameter the physical priors give a smallest and a largest plausible magnitude, ``low`` and
    ``high``: ``basis.parameter_scale(M, w, w)`` (typical magnitude M w^(2-p) of a xi^p numerator term and
    w^-q of a xi^q denominator term) evaluated at the four corners of mass in ``mass_range`` (kg) and w in
    2 pi ``resonance_range_hz`` (rad/s); the smallest value over the corners is ``low``, the largest
    ``high``. No learner's solution enters.

    - The mass-like coefficient (numerator power 2, ``positive_mass=True``): a rigid-body feedforward mass
      is positive and lies in the mass range, so a maps log-uniformly onto [low, high]:
      theta = low (high/low)^((a + 1)/2). a = 0 is the geometric mean of the mass range.
    - Every other coefficient may have either sign and may be zero: a symmetric "symlog" map
      theta = sign(a) low (exp(|a| L) - 1) with L = ln(1 + high/low). theta(+-1) = +-high, theta(0) = 0; the
      map is linear (slope low L) where |theta| < low and logarithmic above, so each decade between the
      smallest and the largest plausible magnitude gets about the same share of the action range.

    a = 0 therefore means: a rigid-body feedforward with the geometric-mean mass and nothing else. With
    ``positive_mass=True`` theta = 0 (feedback only) is not reachable (the mass is at least the range's
    lower end); with ``positive_mass=False`` every coefficient is symlog-mapped and a = 0 is theta = 0.
    """

    low: np.ndarray
    high: np.ndarray
    positive: np.ndarray
    names: tuple[str, ...]
    mass_range: tuple[float, float]
    resonance_range_hz: tuple[float, float]

    @classmethod
    def for_basis(cls, basis, mass_range: Sequence[float] = DEFAULT_MASS_RANGE,
                  resonance_range_hz: Sequence[float] = DEFAULT_RESONANCE_RANGE_HZ,
                  positive_mass: bool = True) -> ThetaMap:
        """The map for a bound ``Rational``/``Polynomial`` basis from a mass range (kg) and a frequency
        range (Hz) of the plant's dynamics.

        Parameters
        ----------
        basis : Rational or Polynomial
            The env's bound basis (it has ``numerator``, ``n_b``, ``names`` and ``parameter_scale``).
        mass_range : sequence of float
            (lowest, highest) plausible moving mass, kg.
        resonance_range_hz : sequence of float
            (lowest, highest) frequency of the dynamics feedforward should handle, Hz.
        positive_mass : bool
            Map the mass-like coefficient (numerator power 2) log-uniformly onto its positive range.

        Returns
        -------
        ThetaMap
            The map with ``low``/``high`` magnitudes per parameter (each in that parameter's physical units).

        Raises
        ------
        ValueError
            If ``basis`` is not a Rational or Polynomial basis (e.g. a FreeSignal).
        """
        (m_lo, m_hi), (f_lo, f_hi) = prior_ranges(mass_range, resonance_range_hz)
        if not hasattr(basis, "numerator"):
            raise ValueError(f"the RL/black-box action map needs a Rational or Polynomial basis, got "
                             f"{type(basis).__name__} (a FreeSignal theta has one entry per sample)")
        corners = [basis.parameter_scale(m, w, w) for m in (m_lo, m_hi)
                   for w in (2 * np.pi * f_lo, 2 * np.pi * f_hi)]
        low, high = np.min(corners, axis=0), np.max(corners, axis=0)
        positive = np.array([p == 2 for p in basis.numerator] + [False] * basis.n_b) & bool(positive_mass)
        return cls(low, high, positive, tuple(basis.names), (m_lo, m_hi), (f_lo, f_hi))

    @property
    def n_params(self) -> int:
        """Length of theta (and of a)."""
        return int(self.low.size)

    @property
    def _decades(self) -> np.ndarray:
        return np.log1p(self.high / self.low)

    def to_theta(self, action) -> np.ndarray:
        """theta (float64, physical units) of an action; the action is clipped to [-1, 1] first.

        Parameters
        ----------
        action : array_like
            Normalised action, ``n_params`` entries (values outside [-1, 1] are clipped).

        Returns
        -------
        numpy.ndarray
            theta, shape (n_params,), float64, each entry in its parameter's physical units.

        Raises
        ------
        ValueError
            If the action does not have ``n_params`` entries.
        """
        a = np.clip(np.asarray(action, dtype=float).reshape(-1), -1.0, 1.0)
        if a.shape != (self.n_params,):
            raise ValueError(f"action must have {self.n_params} entries ({list(self.names)}), got {a.size}")
        theta = np.sign(a) * self.low * np.expm1(np.abs(a) * self._decades)
        p = self.positive
        theta[p] = self.low[p] * (self.high[p] / self.low[p]) ** ((a[p] + 1.0) / 2.0)
        return theta

    def to_action(self, theta) -> np.ndarray:
        """The action (float64) whose theta is ``theta``, clipped to [-1, 1] where theta lies outside the
        priors (a non-positive mass maps to -1).

        Parameters
        ----------
        theta : array_like
            Feedforward parameters, ``n_params`` entries, in physical units.

        Returns
        -------
        numpy.ndarray
            The action, shape (n_params,), float64, in [-1, 1].

        Raises
        ------
        ValueError
            If theta does not have ``n_params`` entries.
        """
        th = np.asarray(theta, dtype=float).reshape(-1)
        if th.shape != (self.n_params,):
            raise ValueError(f"theta must have {self.n_params} entries, got {th.size}")
        a = np.sign(th) * np.log1p(np.abs(th) / self.low) / self._decades
        p = self.positive
        if np.any(p):
            safe = np.where(th[p] > 0, th[p], self.low[p] * 1e-300)
            with np.errstate(divide="ignore", invalid="ignore"):  # a mass range of one value: 0/0
                a[p] = 2.0 * np.log(safe / self.low[p]) / np.log(self.high[p] / self.low[p]) - 1.0
        return np.clip(np.nan_to_num(a, nan=-1.0), -1.0, 1.0)


# ---------------------------------------------------------------------------------------------- features
@dataclass(frozen=True)
class ObservationFeatures:
    """Feature transform of an observation (r, e, y): a pure function of the observation and Ts.

    Features (float32, each clipped to [-5, 5]):

    - 5 task features from r: (log10(peak |xi^k r| / typical_k)) / 2 for k = 1..4 (velocity, acceleration,
      jerk, snap; typical 1 m/s, 10 m/s^2, 1e3 m/s^3, 1e5 m/s^4) and the signed distance r[-1] - r[0] (m).
      They describe the task, which is all the policy can know when it acts (at reset).
    - ``n_windows`` error features: (log10(RMS of e in each of n_windows equal time windows) + 6) / 3, so
      1 um is 0 and a decade is 1/3; an unmeasured (zero) error is -3. At reset they are all -3; after the
      step they describe the outcome (the terminal observation, which SB3 stores but, the episode having
      ended, never bootstraps from).
    - 1 flag: 0 at reset, 1 after a trial.

    y = r - e adds nothing to r and e, so it is not used. The full signals (N = 2433 samples) would give
    the networks thousands of inputs that are constant for a fixed task and, for e, only known after the
    action: a few dozen log-scale summaries keep the policy small and the input well scaled.
    """

    Ts: float
    n_windows: int = 8

    @property
    def size(self) -> int:
        """Number of features."""
        return 5 + self.n_windows + 1

    def space(self) -> spaces.Box:
        """The observation Box."""
        return spaces.Box(-FEATURE_BOUND, FEATURE_BOUND, shape=(self.size,), dtype=np.float32)

    def __call__(self, obs: dict) -> np.ndarray:
        r, e, _ = check_observation(obs)
        out = np.empty(self.size)
        x = r
        for k in range(1, 5):
            x = np.diff(x) / self.Ts
            out[k - 1] = np.log10(max(float(np.max(np.abs(x))) if x.size else 0.0, 1e-30) / TYPICAL_MOVE[k]) / 2
        out[4] = (r[-1] - r[0]) / TYPICAL_MOVE[0]
        windows = np.array_split(e, self.n_windows)
        rms = np.array([np.sqrt(np.mean(w * w)) if w.size else 0.0 for w in windows])
        out[5 : 5 + self.n_windows] = (np.log10(np.maximum(rms, ERROR_FLOOR)) - np.log10(TYPICAL_ERROR)) / 3
        out[-1] = float(np.any(e != 0))
        return np.clip(out, -FEATURE_BOUND, FEATURE_BOUND).astype(np.float32)



# ---------------------------------------------------------------------------------------------- wrappers
class NormalizedThetaAction(gym.ActionWrapper):
    """Actions a in a float32 [-1, 1]^n Box, applied as theta = ``theta_map.to_theta(a)`` (float64)."""

    def __init__(self, env: gym.Env, theta_map: ThetaMap):
        super().__init__(env)
        self.theta_map = theta_map
        self.action_space = spaces.Box(-1.0, 1.0, shape=(theta_map.n_params,), dtype=np.float32)

    def action(self, action):
        """theta (float64, physical units) of a normalised action, via ``theta_map.to_theta``.


        Parameters
        ----------
        action : array_like
            Normalised action in [-1, 1]^n (clipped).

        Returns
        -------
        numpy.ndarray
            theta, shape (n_params,), in physical units.
        """
        return self.theta_map.to_theta(action)


class TrialFeatures(gym.ObservationWrapper):
    """Observations as the float32 feature vector of :class:`ObservationFeatures`."""

    def __init__(self, env: gym.Env, n_windows: int = 8):
        super().__init__(env)
        self.features = ObservationFeatures(float(env.unwrapped.Ts), int(n_windows))
        self.observation_space = self.features.space()

    def observation(self, observation):
        """The float32 feature vector of a raw observation.


        Parameters
        ----------
        observation : dict
            The env's observation (the trial's signals r, e, u).

        Returns
        -------
        numpy.ndarray
            Features, float32, each clipped to [-FEATURE_BOUND, FEATURE_BOUND] (dimensionless).
        """
        return self.features(observation)


class LogCostReward(gym.Wrapper):
    """Learning reward -log10(normalized cost), the cost ratio clipped to ``ratio_range`` (a diverged trial
    gets the worst value). The raw reward is kept in ``info["raw_reward"]``; ``info["cost"]`` and
    ``info["normalized_cost"]`` pass through unchanged.

    Why: the raw reward -J/J_fb lies in [-1, 0] and a good trial differs from a perfect one by 1e-8, which
    no critic resolves; on a log scale each decade of improvement is worth the same (the reward is 0 for
    feedback only and about 8.4 at the default stage's basis optimum).
    """

    def __init__(self, env: gym.Env, ratio_range: Sequence[float] = REWARD_RATIO_RANGE):
        super().__init__(env)
        lo, hi = (float(v) for v in ratio_range)
        if not 0 < lo < hi:
            raise ValueError(f"ratio_range must be 0 < low < high, got {tuple(ratio_range)}")
        self.ratio_range = (lo, hi)

    def transform(self, info: dict) -> float:
        """The learning reward of a trial's info.

        Parameters
        ----------
        info : dict
            The env's step info; ``normalized_cost`` (J / J_feedback, dimensionless) and ``diverged`` are read.

        Returns
        -------
        float
            -log10 of the clipped cost ratio (dimensionless); a missing, non-finite or diverged cost
            gets the worst value.
        """
        ratio = float(info.get("normalized_cost", np.inf))
        if not np.isfinite(ratio) or info.get("diverged", False):
            ratio = self.ratio_range[1]
        return float(-np.log10(np.clip(ratio, *self.ratio_range)))

    def step(self, action):
        """Step the env and replace its reward by the learning reward of :meth:`transform`.


        Parameters
        ----------
        action : array_like
            The action passed on to the wrapped env.

        Returns
        -------
        tuple
            (obs, learning reward, terminated, truncated, info); ``info["raw_reward"]`` holds the env's reward.
        """
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = dict(info)
        info["raw_reward"] = float(reward)
        return obs, self.transform(info), bool(terminated), bool(truncated), info


@dataclass(frozen=True)
class WrapperOptions:
    """The options of :func:`wrap_for_sb3` (saved with a trained model so that it can be restored)."""

    mass_range: tuple[float, float] = DEFAULT_MASS_RANGE
    resonance_range_hz: tuple[float, float] = DEFAULT_RESONANCE_RANGE_HZ
    positive_mass: bool = True
    n_windows: int = 8
    ratio_range: tuple[float, float] = REWARD_RATIO_RANGE

    @classmethod
    def from_dict(cls, options: dict | None) -> WrapperOptions:
        """From keyword options; unknown keys raise ValueError.

        Parameters
        ----------
        options : dict or None
            Keyword options (field names of this class); None means all defaults.

        Returns
        -------
        WrapperOptions
            The options, range entries converted to tuples of float.

        Raises
        ------
        ValueError
            If a key is not a field of this class.
        """
        options = dict(options or {})
        known = set(cls.__dataclass_fields__)
        unknown = set(options) - known
        if unknown:
            raise ValueError(f"unknown wrap_for_sb3 options {sorted(unknown)}; known: {sorted(known)}")
        for key in ("mass_range", "resonance_range_hz", "ratio_range"):
            if key in options:
                options[key] = tuple(float(v) for v in options[key])
        return cls(**options)

    def to_dict(self) -> dict:
        """JSON-friendly form."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    def theta_map(self, env) -> ThetaMap:
        """The action map of these options for env's basis.

        Parameters
        ----------
        env : gymnasium.Env
            The env (possibly wrapped); its ``unwrapped.basis`` is mapped.

        Returns
        -------
        ThetaMap
            The action map from ``mass_range`` (kg), ``resonance_range_hz`` (Hz) and ``positive_mass``.
        """
        return ThetaMap.for_basis(env.unwrapped.basis, self.mass_range, self.resonance_range_hz, self.positive_mass)


def theta_map_for(env, **options) -> ThetaMap:
    """The :class:`ThetaMap` that ``wrap_for_sb3(env, **options)`` uses (also used by ``BlackBoxAgent``).

    Parameters
    ----------
    env : gymnasium.Env
        The env whose ``unwrapped.basis`` is mapped.
    **options
        Options of :class:`WrapperOptions` (``mass_range`` in kg, ``resonance_range_hz`` in Hz, ...).

    Returns
    -------
    ThetaMap
        The action map.
    """
    return WrapperOptions.from_dict(options).theta_map(env)


def wrap_for_sb3(env: gym.Env, **options) -> gym.Env:
    """The env as an SB3 algorithm needs it, without changing the env itself.

    Stack (outermost first): :class:`LogCostReward` -> :class:`TrialFeatures` -> :class:`NormalizedThetaAction`
    -> env. Options (:class:`WrapperOptions`): ``mass_range`` (kg, default (1, 100)), ``resonance_range_hz``
    (Hz, default (50, 1000)), ``positive_mass`` (default True), ``n_windows`` (error features, default 8),
    ``ratio_range`` (clip range of the cost ratio in the reward, default (1e-12, 1e3)). The action Box is
    float32 [-1, 1]^n; the observation a float32 Box of 5 + n_windows + 1 features; the reward
    -log10(normalized cost) in [-3, 12]. ``info`` keeps the env's raw ``cost``, ``normalized_cost`` and,
    as ``raw_reward``, its raw reward.

    Parameters
    ----------
    env : gymnasium.Env
        The raw ratff env (not changed).
    **options
        Options of :class:`WrapperOptions` (listed above); unknown keys raise ValueError.

    Returns
    -------
    gymnasium.Env
        The wrapped env.
    """
    opts = WrapperOptions.from_dict(options)
    wrapped = NormalizedThetaAction(env, opts.theta_map(env))
    wrapped = TrialFeatures(wrapped, opts.n_windows)
    return LogCostReward(wrapped, opts.ratio_range)


# ---------------------------------------------------------------------------------------------- agent
def load_model(path: str | Path, algo: str | None = None):
    """A saved SB3 model, on the CPU. Security: the zip is loaded with (cloud)pickle, which runs code of
    whoever wrote it; load only models you trust.

    Parameters
    ----------
    path : str or Path
        The model zip (the ``.zip`` suffix may be left off).
    algo : str or None
        The SB3 algorithm; None detects it with :func:`detect_algo`.

    Returns
    -------
    stable_baselines3.common.base_class.BaseAlgorithm
        The loaded model.
    """
    path = Path(path)
    if not path.exists() and path.with_suffix(".zip").exists():
        path = path.with_suffix(".zip")
    return algorithm_class(algo or detect_algo(path)).load(str(path), device="cpu")


def detect_algo(path: str | Path) -> str:
    """The SB3 algorithm ('sac', 'td3', ...) of a saved model zip: the name ``ratff train-rl`` stores with the
    model, else the module of its policy class (which does not tell PPO from A2C).

    Parameters
    ----------
    path : str or Path
        The saved model zip.

    Returns
    -------
    str
        The algorithm's lower-case name, a key of ``ALGORITHMS``.

    Raises
    ------
    ValueError
        If the policy is a shared on-policy one (PPO or A2C) or not a stable-baselines3 policy at all.
    """
    with zipfile.ZipFile(path) as zf:
        data = json.loads(zf.read("data").decode())
    if str(data.get("ratff_algo", "")).lower() in ALGORITHMS:
        return str(data["ratff_algo"]).lower()
    module = str(data.get("policy_class", {}).get("__module__", ""))
    for algo in ALGORITHMS:
        if f".{algo}." in module or module.endswith(f".{algo}"):
            return algo
    if ".common." in module:  # PPO and A2C share the common on-policy policies
        raise ValueError(f"cannot tell the algorithm of {path} from its policy ({module}); pass algo=")
    raise ValueError(f"{path} does not look like a stable-baselines3 model (policy module {module!r})")


class RLAgent(Learner):
    """A trained SB3 model behind the shared agent interface, acting on the raw env.

    ``act(obs)`` turns the raw observation into the wrapper's features, asks the policy for an action
    (deterministic by default: the mean of the policy, no exploration) and returns theta through the same
    :class:`ThetaMap` as in training. The policy is frozen: ``observe`` records the trial's cost but does
    not learn (training is ``ratff train-rl``); ``reset`` only clears that record. So in ``learners.run``
    the agent shows what the trained policy does, trial by trial, next to the iterative learners.
    """

    name = "rl"

    def __init__(self, model, env, deterministic: bool = True, **options):
        saved = getattr(model, "ratff_wrapper", None)
        opts = WrapperOptions.from_dict({**(saved or {}), **options})
        self.model = model
        self.options = opts
        self.theta_map = opts.theta_map(env)
        self.features = ObservationFeatures(float(env.unwrapped.Ts), opts.n_windows)
        n = getattr(model, "action_space", None)
        if n is not None and n.shape != (self.theta_map.n_params,):
            raise ValueError(f"model acts on {n.shape} but env's basis has {self.theta_map.n_params} parameters")
        self.deterministic = bool(deterministic)
        self.name = f"rl-{type(model).__name__.lower()}"
        self.reset()

    @classmethod
    def load(cls, path: str | Path, env, algo: str | None = None, deterministic: bool = True, **options) -> RLAgent:
        """Restore a model saved by ``ratff train-rl`` (or ``model.save``) for the raw ``env``; the wrapper
        options saved with the model are used unless overridden. Security: the zip is loaded with
        (cloud)pickle, which runs code of whoever wrote it; load only models you trust.

        Parameters
        ----------
        path : str or Path
            The model zip (the ``.zip`` suffix may be left off).
        env : gymnasium.Env
            The raw env the agent acts in.
        algo : str or None
            The SB3 algorithm; None detects it with :func:`detect_algo`.
        deterministic : bool
            Act with the policy's mean (no exploration noise).
        **options
            :class:`WrapperOptions` fields that override the saved ones.

        Returns
        -------
        RLAgent
            The agent around the loaded (CPU) model.
        """
        return cls(load_model(path, algo), env, deterministic, **options)

    def reset(self) -> None:
        """Clear the record of the last trial (the policy itself is not changed)."""
        self.last_update: dict[str, Any] = {}

    def action(self, obs: dict) -> np.ndarray:
        """The policy's normalised action in [-1, 1]^n for a raw observation.

        Parameters
        ----------
        obs : dict
            The raw env observation.

        Returns
        -------
        numpy.ndarray
            The action, shape (n_params,), float64, dimensionless.
        """
        a, _ = self.model.predict(self.features(obs), deterministic=self.deterministic)
        return np.asarray(a, dtype=float).reshape(-1)

    def act(self, obs: dict) -> np.ndarray:
        """theta (physical units) for the next trial.

        Parameters
        ----------
        obs : dict
            The raw env observation.

        Returns
        -------
        numpy.ndarray
            theta, shape (n_params,), float64, in physical units.
        """
        return self.theta_map.to_theta(self.action(obs))

    def observe(self, obs: dict, reward: float, terminated: bool, truncated: bool, info: dict) -> None:
        """Record the trial (no learning: the policy is frozen).

        Parameters
        ----------
        obs : dict
            The observation after the trial.
        reward : float
            The env's raw reward (unused).
        terminated, truncated : bool
            Episode flags (unused).
        info : dict
            The trial's info (unused).
        """
        check_observation(obs)
        self.last_update = {"learning": False}


__all__ = ["DEFAULT_MASS_RANGE", "DEFAULT_RESONANCE_RANGE_HZ", "LogCostReward", "NormalizedThetaAction",
           "ObservationFeatures", "RLAgent", "ThetaMap", "TrialFeatures", "WrapperOptions", "detect_algo", "load_model",
           "theta_map_for", "wrap_for_sb3"]
