"""Hyperparameters of ``ratff train-rl``: the packaged YAML, command-line overrides, SB3 keyword arguments.

The YAML (``learners/config/rl_hyperparams.yaml``) maps algorithm -> env id (or ``default``) -> entry, in
the style of rl-baselines3-zoo; its header comment documents the special keys. Every error names the
file or the key and says what would be valid.
"""

from __future__ import annotations

import copy
import inspect
import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ratff_gym import ENV_ID as DEFAULT_ENV_ID
from ratff_gym import ITERATIVE_ENV_ID

from .rl_algos import algorithm_class

__all__ = ["DEFAULT_ENV_ID", "ENV_ALIASES", "ITERATIVE_ENV_ID", "SPECIAL_KEYS", "algorithm_kwargs",
           "default_config_path", "load_hyperparams", "parse_override", "resolve_env_id"]

#: Short names of ``--env``: ``trial`` the one-trial env (the default), ``iterative`` the iterative-tuning env
#: (one episode = one task of K trials; with the YAML's env_kwargs, a new stage of the random family per task).
ENV_ALIASES = {"trial": DEFAULT_ENV_ID, "iterative": ITERATIVE_ENV_ID}
#: Keys of a YAML entry that are not keyword arguments of the algorithm.
SPECIAL_KEYS = ("n_timesteps", "n_envs", "noise_type", "noise_std", "wrapper_kwargs", "env_kwargs")
#: Keyword arguments of the algorithm that train-rl sets itself (not hyperparameters).
RESERVED = frozenset({"env", "seed", "device", "tensorboard_log", "verbose"})


def resolve_env_id(env: str) -> str:
    """The Gymnasium id of ``--env``: an alias of :data:`ENV_ALIASES` or an env id, returned as given.

    Parameters
    ----------
    env : str
        The ``--env`` value.

    Returns
    -------
    str
        The Gymnasium id.
    """
    return ENV_ALIASES.get(str(env), str(env))


def default_config_path() -> Path:
    """The packaged YAML of hyperparameters (``learners/config/rl_hyperparams.yaml``)."""
    return Path(str(resources.files("learners").joinpath("config", "rl_hyperparams.yaml")))


def load_hyperparams(algo: str, env_id: str = DEFAULT_ENV_ID, path: str | os.PathLike | None = None) -> dict:
    """The hyperparameters of ``algo`` for ``env_id``: the algorithm's ``default`` entry updated with the
    env id's entry (mappings merged one level deep).

    Parameters
    ----------
    algo : str
        SB3 algorithm name (a top-level key of the YAML).
    env_id : str
        Gymnasium id whose entry overrides ``default``.
    path : str or os.PathLike or None
        The YAML file; None: the packaged default config.

    Returns
    -------
    dict
        The merged hyperparameters.

    Raises
    ------
    ValueError
        The file is not valid YAML, is not a mapping of algorithms to mappings, or has no entry for
        ``algo`` (or neither ``env_id`` nor ``default`` under it).
    """
    import yaml

    path = Path(path) if path is not None else default_config_path()
    try:
        with open(path) as fh:
            data = yaml.safe_load(fh)
    except yaml.YAMLError as exc:
        raise ValueError(f"config {path} is not valid YAML: {_one_line(exc)}") from None
    data = {} if data is None else data
    if not isinstance(data, dict):
        raise ValueError(f"config {path} must map algorithm names to entries (e.g. 'sac: {{default: {{...}}}}'), "
                         f"got {type(data).__name__} {str(data)[:40]!r}")
    if algo not in data:
        raise ValueError(f"{path} has no entry for algorithm {algo!r} (has {sorted(map(str, data))})")
    section = data[algo] or {}
    if not isinstance(section, dict):
        raise ValueError(f"{path}: the entry of {algo!r} must map env ids (or 'default') to hyperparameters, "
                         f"got a {type(section).__name__}")
    if env_id not in section and "default" not in section:
        raise ValueError(f"{path} has neither {env_id!r} nor 'default' under {algo!r}")
    merged: dict[str, Any] = {}
    for key in ("default", env_id):
        entry = section.get(key) or {}
        if not isinstance(entry, dict):
            raise ValueError(f"{path}: {algo}.{key} must be a mapping of hyperparameters, got "
                             f"{type(entry).__name__}")
        for k, v in entry.items():
            merged[k] = {**merged[k], **v} if isinstance(v, dict) and isinstance(merged.get(k), dict) else v
    return merged


def parse_override(text: str) -> tuple[str, Any]:
    """``"KEY=VALUE"`` (VALUE in YAML) -> (key, value); ValueError naming the text otherwise.

    Parameters
    ----------
    text : str
        The ``-p`` argument.

    Returns
    -------
    tuple of (str, object)
        The key and the YAML-parsed value.

    Raises
    ------
    ValueError
        If there is no ``=``, no key, or the value is not YAML.
    """
    import yaml

    if "=" not in text:
        raise ValueError(f"hyperparameter override must be KEY=VALUE, got {text!r}")
    key, value = text.split("=", 1)
    key = key.strip()
    if not key:
        raise ValueError(f"hyperparameter override {text!r} has no key")
    try:
        return key, yaml.safe_load(value)
    except yaml.YAMLError as exc:
        raise ValueError(f"hyperparameter {key}: {value!r} is not a YAML value ({_one_line(exc)})") from None


def _one_line(exc: Exception) -> str:
    return " ".join(str(exc).split())


@dataclass(frozen=True)
class LinearSchedule:
    """The zoo's ``"lin_<x>"``: a value that decays linearly from ``start`` to 0 over training."""

    start: float

    def __call__(self, progress_remaining: float) -> float:
        return progress_remaining * self.start


def _schedule(key: str, value):
    """A number, or the zoo's ``"lin_<x>"`` (linear decay to 0), for hyperparameter ``key``."""
    if callable(value):  # a schedule given from code
        return value
    text = value[4:] if isinstance(value, str) and value.startswith("lin_") else value
    if isinstance(text, bool) or not isinstance(text, int | float | str):
        raise ValueError(f"hyperparameter {key} must be a number or 'lin_<number>', got {value!r}")
    try:
        number = float(text)
    except ValueError:
        raise ValueError(f"hyperparameter {key} must be a number or 'lin_<number>', got {value!r}") from None
    if not np.isfinite(number) or number < 0:
        raise ValueError(f"hyperparameter {key} must be a finite number >= 0, got {value!r}")
    return LinearSchedule(number) if isinstance(value, str) and value.startswith("lin_") else number


def algorithm_kwargs(algo: str, hyperparams: dict, n_actions: int) -> dict:
    """Keyword arguments of the SB3 algorithm from a YAML entry (special keys removed, action noise and
    learning-rate schedules built).

    Parameters
    ----------
    algo : str
        SB3 algorithm name.
    hyperparams : dict
        The merged YAML entry (:func:`load_hyperparams` plus overrides).
    n_actions : int
        Size of the action space (for the action noise).

    Returns
    -------
    dict
        Keyword arguments of the algorithm's constructor.

    Raises
    ------
    ValueError
        A key that is neither a keyword argument of the algorithm nor a special key (naming the key and
        the valid ones), a bad learning rate or clip range, or a bad action noise.
    """
    cls = algorithm_class(algo)
    reserved = sorted(k for k in hyperparams if k in RESERVED)
    if reserved:
        raise ValueError(f"hyperparameter(s) {reserved} are set by train-rl itself (use --seed, --verbose, "
                         "--no-tensorboard); remove them from -p/the YAML")
    accepted = {k for k in inspect.signature(cls.__init__).parameters if not k.startswith("_")} - RESERVED - {"self"}
    unknown = sorted(k for k in hyperparams if k not in accepted and k not in SPECIAL_KEYS)
    if unknown:
        raise ValueError(f"unknown hyperparameter(s) {unknown} for {cls.__name__}; valid keys: "
                         f"{sorted(accepted | set(SPECIAL_KEYS))}")
    kwargs = copy.deepcopy({k: v for k, v in hyperparams.items() if k not in SPECIAL_KEYS})  # SB3 edits dicts
    kwargs.setdefault("policy", "MlpPolicy")
    for key in ("learning_rate", "clip_range"):
        if key in kwargs:
            kwargs[key] = _schedule(key, kwargs[key])
    noise_type = hyperparams.get("noise_type")
    if noise_type is not None:
        if algo not in ("td3", "ddpg"):
            raise ValueError(f"noise_type is for TD3/DDPG, not {algo}")
        from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

        std = float(hyperparams.get("noise_std", 0.1)) * np.ones(n_actions)
        if noise_type == "normal":
            kwargs["action_noise"] = NormalActionNoise(np.zeros(n_actions), std)
        elif noise_type == "ornstein-uhlenbeck":
            kwargs["action_noise"] = OrnsteinUhlenbeckActionNoise(np.zeros(n_actions), std)
        else:
            raise ValueError(f"unknown noise_type {noise_type!r}; use 'normal' or 'ornstein-uhlenbeck'")
    return kwargs
