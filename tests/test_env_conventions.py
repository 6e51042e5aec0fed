"""Gymnasium's and stable-baselines3's generic env checks that apply to one-step episodes, for every
registered id (``ratff_gym.ENV_IDS``), single env.

Ported from the peers' own suites: Gymnasium ``tests/envs/test_envs.py`` (checker without unexpected
warnings, passive checker, same-seed determinism rollout, pickle round trip), ``utils/env_checker``
(``np_random_seed``, reset semantics) and SB3 ``tests/test_env_checker.py``. The vector env has its own
tests (``tests/test_vector_env.py``).
"""

from __future__ import annotations

import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from gymnasium.utils.env_checker import data_equivalence
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from ratff_gym import ENV_IDS

IDS = sorted(ENV_IDS)
SEED = 0
NUM_STEPS = 4
#: Warnings Gymnasium's own suite ignores for every env, and the one it gives our physical theta Box.
EXPECTED_WARNINGS = ("we recommend using a symmetric and normalized space",)


def _unexpected(caught) -> list[str]:
    return [str(w.message) for w in caught if not any(s in str(w.message) for s in EXPECTED_WARNINGS)]


@pytest.fixture(scope="module", params=IDS)
def env_id(request):
    return request.param


def test_gymnasium_check_env_without_unexpected_warnings(env_id):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env = gym.make(env_id, render_mode="rgb_array").unwrapped
        gym_check_env(env)  # includes the render check for rgb_array
        env.close()
    assert _unexpected(caught) == []


def test_passive_env_checker_of_gym_make(env_id):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env = gym.make(env_id)
        env.reset(seed=SEED)
        env.step(env.action_space.sample())
        env.close()
    assert _unexpected(caught) == []


def test_sb3_check_env(env_id):
    env = gym.make(env_id).unwrapped
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_check_env(env, warn=True, skip_render_check=True)
    # SB3 asks for a float32 [-1, 1] action Box: theta spans 15 orders of magnitude and stays float64 in
    # physical units; the RL baseline wraps it in a rescaling float32 wrapper (learners.rl.wrap_for_sb3)
    allowed = ("symmetric and normalized Box action space", "action space has dtype float64")
    assert [str(w.message) for w in caught if not any(a in str(w.message) for a in allowed)] == []


@pytest.mark.parametrize("kwargs", [{}, {"noise_std": 1e-6}, {"reference": "random", "disturbance": True}],
                         ids=["noise-free", "noise", "random-task-disturbance"])
def test_determinism_rollout(env_id, kwargs):
    """Gymnasium's rollout check: two envs reset with the same seed give identical data step by step."""
    env_1 = gym.make(env_id, disable_env_checker=True, **kwargs)
    env_2 = gym.make(env_id, disable_env_checker=True, **kwargs)
    obs_1, info_1 = env_1.reset(seed=SEED)
    obs_2, info_2 = env_2.reset(seed=SEED)
    assert data_equivalence(obs_1, obs_2, exact=True) and data_equivalence(info_1, info_2, exact=True)
    env_1.action_space.seed(SEED)
    for _ in range(NUM_STEPS):
        action = env_1.action_space.sample()
        out_1, out_2 = env_1.step(action), env_2.step(action)
        assert data_equivalence(out_1, out_2, exact=True)
        assert env_1.observation_space.contains(out_1[0])
        if out_1[2] or out_1[3]:
            env_1.reset(seed=SEED)
            env_2.reset(seed=SEED)


def test_reset_without_seed_continues_the_generator(env_id):
    """reset(seed=None) keeps the generator: a run seeded once is reproducible, and its later trials
    differ from the first (noise continues)."""
    def run():
        env = gym.make(env_id, disable_env_checker=True, noise_std=1e-6)
        errors = []
        for k in range(3):
            env.reset(seed=7 if k == 0 else None)
            errors.append(env.step(np.zeros(env.action_space.shape))[0]["e"])
        return errors

    a, b = run(), run()
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not np.array_equal(a[0], a[1])


def test_np_random_seed_reflects_the_seed(env_id):
    env = gym.make(env_id, disable_env_checker=True).unwrapped
    env.reset(seed=42)
    assert env.np_random_seed == 42
    env.reset()
    assert env.np_random_seed == 42  # seed=None keeps the generator and its seed


def test_pickle_round_trip_gives_the_same_trials(env_id):
    env = gym.make(env_id, disable_env_checker=True, noise_std=1e-6).unwrapped
    env.reset(seed=SEED)
    clone = pickle.loads(pickle.dumps(env))
    action = env.action_space.sample()
    assert data_equivalence(env.step(action), clone.step(action), exact=True)
    assert data_equivalence(env.reset(seed=3), clone.reset(seed=3), exact=True)


@pytest.mark.parametrize("options", [{"foo": 1}, {"reference": None, "bar": 2}, {"reset_mask": [True]}])
def test_unknown_reset_options_raise(env_id, options):
    env = gym.make(env_id, disable_env_checker=True).unwrapped
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options=options)
    env.reset()  # still usable
    assert env.step(np.zeros(env.action_space.shape))[1] == pytest.approx(-1.0)


def test_render_rgb_array_is_an_image(env_id):
    env = gym.make(env_id, render_mode="rgb_array", disable_env_checker=True)
    env.reset(seed=SEED)
    before = env.render()
    env.step(np.zeros(env.action_space.shape))
    after = env.render()
    env.close()
    for image in (before, after):
        assert isinstance(image, np.ndarray) and image.dtype == np.uint8
        assert image.ndim == 3 and image.shape[2] == 3 and image.shape[0] > 100 and image.shape[1] > 100
    assert not np.array_equal(before, after)  # the trial's y, e and f are drawn


def test_unsupported_render_mode_is_refused_at_construction(env_id):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gym.make's own warning about the mode
        with pytest.raises(ValueError, match="render_mode"):
            gym.make(env_id, render_mode="ansi", disable_env_checker=True)


def test_one_step_episode_flags_and_types(env_id):
    env = gym.make(env_id, disable_env_checker=True).unwrapped
    obs, info = env.reset(seed=SEED)
    assert env.observation_space.contains(obs) and isinstance(info, dict)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert type(reward) is float and type(terminated) is bool and type(truncated) is bool
    assert terminated and not truncated
    assert env.observation_space.contains(obs)
