"""The envs ``ratff train-rl`` trains and evaluates on: SB3's own vectorised env of the raw env, wrapped
for SB3 by :func:`learners.rl.wrap_for_sb3` (the one-trial env) or :class:`learners.rl_iterative.IterativeFeatures`
(the iterative-tuning env), with an optional record of the raw cost of every trial.

Env ids follow Gymnasium's rules: ``"module:EnvName-v0"`` imports ``module`` first (running its code) so
that it can register the env.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gymnasium as gym

from .rl import WrapperOptions, wrap_for_sb3

__all__ = ["CostMemory", "EnvFactory", "check_env_id", "is_iterative_id", "make_kwargs", "make_vec",
           "wrapper_options"]


def is_iterative_id(env_id: str) -> bool:
    """True when ``env_id`` names an iterative-tuning env (its entry point is ``IterativeTuningEnv``).

    Parameters
    ----------
    env_id : str
        A Gymnasium id, optionally ``module:name``.

    Returns
    -------
    bool
        Whether the id's entry point is ``IterativeTuningEnv``.
    """
    import ratff_gym  # noqa: F401  (registers the envs)

    entry = gym.spec(env_id.rpartition(":")[2]).entry_point
    return entry == "ratff_gym.iterative_env:IterativeTuningEnv" or getattr(entry, "__name__", "") == \
        "IterativeTuningEnv"


def wrapper_options(env_id: str, options: dict | None) -> dict:
    """The checked, JSON-friendly SB3 wrapper options for ``env_id``: those of :class:`learners.rl.WrapperOptions`
    for the one-trial env, of :class:`learners.rl_features.FeatureOptions` for the iterative-tuning env.

    Parameters
    ----------
    env_id : str
        The Gymnasium id.
    options : dict or None
        Wrapper options; None: defaults.

    Returns
    -------
    dict
        All options of that wrapper, JSON-friendly.

    Raises
    ------
    TypeError
        For an unknown option of the one-trial env's wrapper.
    ValueError
        For an unknown option of the iterative-tuning env's features.
    """
    from .rl_features import FeatureOptions

    if is_iterative_id(env_id):
        return FeatureOptions.from_dict(options).to_dict()
    return WrapperOptions.from_dict(options).to_dict()


def make_kwargs(env_kwargs: dict) -> dict:
    """The ``gym.make`` keyword arguments of YAML/JSON env_kwargs: ``plant_seeds`` given as a mapping
    ``{start: a, stop: b}`` becomes ``range(a, b)`` (a list of 100,000 seeds would not be readable).

    Parameters
    ----------
    env_kwargs : dict
        Env keyword arguments as read from YAML/JSON.

    Returns
    -------
    dict
        A copy for ``gym.make``.

    Raises
    ------
    ValueError
        If ``plant_seeds`` is a mapping whose keys are not exactly ``start`` and ``stop``.
    """
    kwargs = dict(env_kwargs)
    seeds = kwargs.get("plant_seeds")
    if isinstance(seeds, dict):
        if set(seeds) != {"start", "stop"}:
            raise ValueError(f"env_kwargs plant_seeds as a mapping must be {{start: a, stop: b}}, got {seeds!r}")
        kwargs["plant_seeds"] = range(int(seeds["start"]), int(seeds["stop"]))
    return kwargs


def check_env_id(env_id: str) -> None:
    """ValueError (naming the id and the registered ratff ids) unless Gymnasium can make ``env_id``.

    Parameters
    ----------
    env_id : str
        A Gymnasium id, optionally ``module:name`` (the module is imported).

    Raises
    ------
    ValueError
        If Gymnasium cannot find the env.
    """
    import importlib

    import ratff_gym  # noqa: F401  (registers the envs)

    module, _, name = env_id.rpartition(":")
    try:
        if module:  # Gymnasium's convention: import the module that registers the env (runs its code)
            importlib.import_module(module)
        gym.spec(name)
    except (gym.error.Error, ModuleNotFoundError) as exc:
        ours = sorted(k for k in gym.registry if k.startswith("ratff_gym/"))
        raise ValueError(f"--env {env_id!r} is not a registered Gymnasium env ({' '.join(str(exc).split())}); "
                         f"ratff envs: {ours}") from None


@dataclass(frozen=True)
class EnvFactory:
    """A picklable ``gym.make(env_id, **env_kwargs)`` (for SubprocVecEnv)."""

    env_id: str
    env_kwargs: dict = field(default_factory=dict)

    def __call__(self) -> gym.Env:
        import ratff_gym  # noqa: F401  (registers the envs in subprocesses)

        return gym.make(self.env_id, **make_kwargs(self.env_kwargs))


class CostMemory(gym.Wrapper):
    """Remembers the raw cost of every finished trial (read by the evaluation log)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.costs: list[tuple[float, float, float]] = []

    def step(self, action):
        """Step the env and remember the trial's (cost m^2, normalised cost, reward).


        Parameters
        ----------
        action : array_like
            The action passed on to the wrapped env.

        Returns
        -------
        tuple
            The wrapped env's (obs, reward, terminated, truncated, info), unchanged.
        """
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.costs.append((float(info["cost"]), float(info["normalized_cost"]), float(reward)))
        return obs, reward, terminated, truncated, info

    def pop_costs(self) -> list[tuple[float, float, float]]:
        """The (cost m^2, normalised cost, reward) of the trials since the last call."""
        out, self.costs = self.costs, []
        return out


@dataclass(frozen=True)
class SB3Wrap:
    """The picklable ``wrapper_class`` of :func:`make_vec`: SB3's wrappers (those of the iterative-tuning env for
    it), then optionally a CostMemory."""

    options: dict
    memory: bool = False

    def __call__(self, env: gym.Env) -> gym.Env:
        from .rl_iterative import IterativeFeatures, is_iterative_env

        if is_iterative_env(env):
            wrapped = IterativeFeatures(env, **self.options)
        else:
            wrapped = wrap_for_sb3(env, **self.options)
        return CostMemory(wrapped) if self.memory else wrapped


def make_vec(env_id: str, env_kwargs: dict, wrapper_kwargs: dict, n_envs: int, seed: int | None,
             vec_env: str = "dummy", memory: bool = False):
    """SB3's own vectorised env: ``make_vec_env`` of the raw env, each copy in a ``Monitor`` (which sees
    the raw reward; the iterative env's reward is already the learning reward) and then the SB3 wrappers
    (:class:`SB3Wrap`); copy i is seeded with seed + i.

    Parameters
    ----------
    env_id : str
        Gymnasium id of the raw env.
    env_kwargs : dict
        Its keyword arguments (as for :func:`make_kwargs`).
    wrapper_kwargs : dict
        Options of the SB3 wrappers.
    n_envs : int
        Number of env copies.
    seed : int or None
        Seed of copy 0 (None: unseeded).
    vec_env : str
        ``"dummy"`` (one process) or ``"subproc"``.
    memory : bool
        Wrap each copy in a :class:`CostMemory`.

    Returns
    -------
    stable_baselines3.common.vec_env.VecEnv
        The vectorised env.

    Raises
    ------
    ValueError
        If ``vec_env`` is not ``"dummy"`` or ``"subproc"``.
    """
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    classes = {"dummy": DummyVecEnv, "subproc": SubprocVecEnv}
    if vec_env not in classes:
        raise ValueError(f"vec_env must be one of {sorted(classes)}, got {vec_env!r}")
    return make_vec_env(EnvFactory(env_id, dict(env_kwargs)), n_envs=n_envs, seed=seed,
                        vec_env_cls=classes[vec_env], wrapper_class=SB3Wrap(dict(wrapper_kwargs), memory))
