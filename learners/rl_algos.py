"""The stable-baselines3 algorithms of the project: one registry for training and for loading.

``ratff train-rl`` trains the algorithms of :data:`TRAINABLE` (those with an entry in the packaged
hyperparameter YAML); :class:`learners.rl.RLAgent` loads a model of any algorithm in :data:`ALGORITHMS`.
"""

from __future__ import annotations

__all__ = ["ALGORITHMS", "OFF_POLICY", "TRAINABLE", "algorithm_class"]

#: Lower-case name -> the SB3 class name, of every algorithm a saved model may use.
ALGORITHMS = {"sac": "SAC", "td3": "TD3", "ppo": "PPO", "a2c": "A2C", "ddpg": "DDPG"}
#: The algorithms ``ratff train-rl`` trains.
TRAINABLE = ("sac", "td3", "ppo")
#: The algorithms with a replay buffer (saved with each checkpoint).
OFF_POLICY = frozenset({"sac", "td3", "ddpg"})


def algorithm_class(algo: str):
    """The SB3 class of ``algo`` (case-insensitive), or ValueError naming the supported ones.

    Parameters
    ----------
    algo : str
        Algorithm name, a key of ``ALGORITHMS``.

    Returns
    -------
    type
        The stable-baselines3 algorithm class.

    Raises
    ------
    ValueError
        If ``algo`` is not supported.
    """
    import stable_baselines3 as sb3

    name = str(algo).lower()
    if name not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algo!r}; supported: {list(ALGORITHMS)}")
    return getattr(sb3, ALGORITHMS[name])
