"""Gymnasium's generic vector-env checks that apply to one-step episodes, for every registered id
(``ratff_gym.ENV_IDS``) through the vector entry point (``gym.make_vec``'s default for these ids, the batched
``FlexibleStageVectorEnv``), and SB3's env checker on the env the RL baseline trains on.

Ported from Gymnasium's ``tests/vector`` suite: equality with ``SyncVectorEnv`` and ``AsyncVectorEnv`` step
by step (spaces, observations, rewards, flags, info keys, values and ``_key`` masks), seeding basics
(``np_random_seed`` after ``reset(seed=s)`` and ``reset(seed=None)``), partial resets with
``options={"reset_mask": mask}`` and the refusal of malformed masks, and observations inside the batched
observation space. One-step episodes: every step terminates, and the batched env does not autoreset
(``AutoresetMode.DISABLED``), so the per-env vector envs are built with that mode and every comparison
resets between steps. Rendering is refused by the batched env (render single envs); the single env's own
checks are in ``tests/test_env_conventions.py``.
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from learners.rl import wrap_for_sb3
from ratff_gym import ENV_IDS
from ratff_gym.vector_env import FlexibleStageVectorEnv

IDS = sorted(ENV_IDS)
NUM_ENVS = 3
#: Conditions under which the rows draw from their generators (noise, disturbance, random tasks).
CONDITIONS = {
    "noise": {"noise_std": 1e-8},
    "noise_disturbance_random_task": {"noise_std": 1e-8, "disturbance": True, "reference": "random"},
}


def batched(env_id: str, **kwargs) -> gym.vector.VectorEnv:
    venv = gym.make_vec(env_id, num_envs=NUM_ENVS, vectorization_mode="vector_entry_point", **kwargs)
    assert isinstance(venv.unwrapped, FlexibleStageVectorEnv)
    return venv


def per_env(env_id: str, mode: str, **kwargs) -> gym.vector.VectorEnv:
    """SyncVectorEnv or AsyncVectorEnv over the single env, without autoreset like the batched env."""
    return gym.make_vec(env_id, num_envs=NUM_ENVS, vectorization_mode=mode,
                        vector_kwargs={"autoreset_mode": AutoresetMode.DISABLED}, **kwargs)


def assert_same(a, b, path: str = "") -> None:
    """Batched results agree: same structure, keys and dtypes; bool and int entries (masks, flags, counts)
    equal, float entries equal to rounding (the batch filters rows together, in another order)."""
    if isinstance(b, dict):
        assert isinstance(a, dict) and set(a) == set(b), (path, sorted(a), sorted(b))
        for key in b:
            assert_same(a[key], b[key], f"{path}/{key}")
        return
    if isinstance(b, tuple):
        assert isinstance(a, tuple) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{path}[{i}]")
        return
    x, y = np.asarray(a), np.asarray(b)
    assert x.dtype == y.dtype and x.shape == y.shape, (path, x.dtype, y.dtype, x.shape, y.shape)
    if y.dtype.kind in "biu":
        np.testing.assert_array_equal(x, y, err_msg=path)
    else:
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-300, err_msg=path)


def sampled_actions(venv, seed: int) -> list[np.ndarray]:
    """Actions drawn from the batched action Box (as Gymnasium's checks draw them), and the same scaled
    down to 1e-3 (nearer the useful feedforward, where costs are near feedback-only)."""
    venv.action_space.seed(seed)
    return [sample for a in (venv.action_space.sample(), venv.action_space.sample()) for sample in (a, 1e-3 * a)]


@pytest.fixture(scope="module", params=IDS)
def env_id(request):
    return request.param


@pytest.mark.parametrize("mode", ["sync", "async"])
@pytest.mark.parametrize("condition", sorted(CONDITIONS))
def test_equals_the_per_env_vector_envs_step_by_step(env_id, mode, condition):
    """Gymnasium's sync/async equality check, with the resets one-step episodes need: seeded once, then
    partial and seedless resets; spaces, references, errors, rewards, flags, info and seeds agree."""
    kwargs = CONDITIONS[condition]
    venv, other = batched(env_id, **kwargs), per_env(env_id, mode, **kwargs)
    try:
        assert venv.num_envs == other.num_envs
        assert venv.action_space == other.action_space and venv.observation_space == other.observation_space
        assert venv.single_action_space == other.single_action_space
        assert venv.single_observation_space == other.single_observation_space
        assert_same(venv.reset(seed=11), other.reset(seed=11))
        assert venv.unwrapped.np_random_seed == other.np_random_seed == (11, 12, 13)
        mask = np.array([True, False, True])
        # every row is done after a step, so each round of resets covers all rows (in two parts for the masks)
        rounds = [[{"seed": [30, None, 32], "options": {"reset_mask": mask}},
                   {"seed": None, "options": {"reset_mask": ~mask}}],
                  [{"seed": None}], [{"seed": [5, 6, 7]}], []]
        for actions, resets in zip(sampled_actions(venv, 5), rounds, strict=True):
            step_b, step_o = venv.step(actions), other.step(actions)
            assert_same(step_b, step_o)
            assert step_b[0] in venv.observation_space
            for reset in resets:
                assert_same(venv.reset(**reset), other.reset(**reset))
                assert venv.unwrapped.np_random_seed == other.np_random_seed
    finally:
        venv.close()
        other.close()


def test_same_seed_same_trials_and_seedless_reset_continues(env_id):
    """Gymnasium's determinism check on the batch: two vector envs seeded alike give identical data;
    reset(seed=None) continues each row's generator (new noise, same sequence in both)."""
    kwargs = CONDITIONS["noise_disturbance_random_task"]
    a, b = batched(env_id, **kwargs), batched(env_id, **kwargs)
    actions = sampled_actions(a, 0)[1]
    runs = []
    for venv in (a, b):
        out = [venv.reset(seed=3), venv.step(actions), venv.reset(), venv.step(actions)]
        runs.append(out)
    assert data_equivalence(runs[0], runs[1], exact=True)
    first, second = runs[0][1][0]["e"], runs[0][3][0]["e"]
    assert not np.allclose(first, second)


def test_np_random_seed_follows_the_seeds(env_id):
    """Gymnasium's seeding basics: after reset(seed=s) the rows' seeds are s, s + 1, ...; reset(seed=None)
    keeps them; a list seeds row by row; before any seeding each row has its own seed."""
    venv = batched(env_id)
    unseeded = venv.unwrapped.np_random_seed
    assert len(unseeded) == NUM_ENVS and len(set(unseeded)) == NUM_ENVS
    venv.reset(seed=42)
    assert venv.unwrapped.np_random_seed == (42, 43, 44)
    venv.reset()
    assert venv.unwrapped.np_random_seed == (42, 43, 44)
    venv.reset(seed=[7, None, 9])
    assert venv.unwrapped.np_random_seed == (7, 43, 9)
    venv.reset(seed=[1, 2, 3], options={"reset_mask": np.array([False, True, False])})
    assert venv.unwrapped.np_random_seed == (7, 2, 9)
    assert len(venv.unwrapped.np_random) == NUM_ENVS


@pytest.mark.parametrize("mask", [
    [True, False, True],
    np.array([True, False]),
    np.array([[True, False, True]]),
    np.array([1, 0, 1]),
    np.array([1.0, 0.0, 1.0]),
    np.zeros(NUM_ENVS, dtype=bool),
], ids=["list", "short", "2d", "int", "float", "all_false"])
def test_malformed_reset_masks_are_refused_as_sync_refuses_them(env_id, mask):
    """Gymnasium's partial-reset failure check: the same exception type as SyncVectorEnv, naming
    reset_mask; the env stays usable."""
    venv, sync = batched(env_id), per_env(env_id, "sync")
    venv.reset(seed=0)
    sync.reset(seed=0)
    with pytest.raises((TypeError, ValueError)) as expected:
        sync.reset(options={"reset_mask": mask})
    with pytest.raises(expected.type, match="reset_mask"):
        venv.reset(options={"reset_mask": mask})
    actions = sampled_actions(venv, 1)[1]
    assert_same(venv.step(actions), sync.step(actions))
    sync.close()


@pytest.mark.parametrize("options", [{"foo": 1}, {"reference": None, "bar": 2}, {"plant_seed": 3}],
                         ids=["foo", "reference_and_bar", "plant_seed"])
def test_unknown_reset_options_raise_and_the_env_stays_usable(env_id, options):
    venv = batched(env_id)
    with pytest.raises(ValueError, match="unknown reset options|plant_seed"):
        venv.reset(options=options)
    venv.reset(seed=0)
    reward = venv.step(np.zeros(venv.action_space.shape))[1]
    np.testing.assert_allclose(reward, -1.0, rtol=1e-12)


def test_render_mode_is_refused_with_a_clear_error(env_id):
    with pytest.raises(ValueError, match="does not render.*vectorization_mode='sync'"):
        batched(env_id, render_mode="rgb_array")


def test_no_autoreset_a_step_repeats_the_trial_of_its_tasks(env_id):
    """AutoresetMode.DISABLED as declared: without noise, stepping again (no reset) runs the same tasks."""
    venv = batched(env_id)
    assert venv.metadata["autoreset_mode"] == AutoresetMode.DISABLED
    venv.reset(seed=0)
    actions = sampled_actions(venv, 2)[1]
    first = venv.step(actions)
    assert np.all(first[2]) and not np.any(first[3])
    assert data_equivalence(first, venv.step(actions), exact=True)
    venv.close()
    venv.close()  # closing twice is harmless


def test_sb3_check_env_on_the_rl_baselines_env(env_id):
    """SB3's checker on the env the RL baseline trains on (learners.rl.wrap_for_sb3): float32 [-1, 1]
    actions and float32 features, so no warning at all."""
    env = wrap_for_sb3(gym.make(env_id, disable_env_checker=True))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_check_env(env, warn=True, skip_render_check=True)
    assert [str(w.message) for w in caught] == []
