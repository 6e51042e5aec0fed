"""Tests of the batched vector env ratff_gym.vector_env.FlexibleStageVectorEnv (through gym.make_vec)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from conftest import b_coefficients, rel_err

import ratff_gym
from ratff_gym import FreeSignal, Polynomial, plants
from ratff_gym.trial import DIVERGED_VALUE
from ratff_gym.vector_env import FlexibleStageVectorEnv

WAFER_ID = ratff_gym.ENV_ID
NUM_ENVS = 4
M = plants.WAFER.mass
TS = plants.WAFER_TS


def make_vec(num_envs=NUM_ENVS, **kwargs):
    return gym.make_vec(WAFER_ID, num_envs=num_envs, vectorization_mode="vector_entry_point", **kwargs)


def _pair(r, angle):
    return [r * np.exp(1j * angle), r * np.exp(-1j * angle)]


def thetas(basis_name: str) -> np.ndarray:
    """One action per sub-env: different masses and, for the rational basis, different denominators (one with an
    anti-stable pole, so that row needs stable inversion)."""
    masses = M * np.array([0.8, 1.0, 1.1, 1.3])
    if basis_name == "free_signal":
        n = gym.make(WAFER_ID).unwrapped.N
        return 30.0 * np.sin(np.outer(masses / M, np.linspace(0, 15, n)))
    if basis_name == "polynomial":
        return np.column_stack([np.zeros(4), masses, np.zeros(4), np.full(4, 1e-9), np.zeros(4)])
    poles = [[0.9, *_pair(0.6, 0.5)], [1.5, *_pair(0.6, 0.5)], [0.95, 0.5, -0.2], [0.8, *_pair(0.7, 1.0)]]
    rows = [[0.0, m, 0.0, 0.0, *b_coefficients(p, TS)] for m, p in zip(masses, poles, strict=True)]
    return np.array(rows)


BASES = {"rational": None, "polynomial": Polynomial(), "free_signal": FreeSignal()}
OPTIONS = {
    "plain": {},
    "noise": {"noise_std": 1e-8},
    "noise_disturbance": {"noise_std": 1e-8, "disturbance": True},
    "random_reference_noise": {"reference": "random", "noise_std": 1e-8},
}


@pytest.mark.parametrize("options", OPTIONS)
@pytest.mark.parametrize("basis_name", BASES)
def test_sub_env_i_equals_the_single_env_seeded_with_seed_plus_i(basis_name, options):
    kwargs = dict(OPTIONS[options], basis=BASES[basis_name])
    venv = make_vec(**kwargs)
    assert isinstance(venv.unwrapped, FlexibleStageVectorEnv)
    seed = 40
    actions = thetas(basis_name)
    obs_v, _ = venv.reset(seed=seed)
    steps_v = [venv.step(actions), venv.step(actions)]  # a second trial continues each sub-env's rng
    env = gym.make(WAFER_ID, **kwargs)
    for i in range(NUM_ENVS):
        obs, _ = env.reset(seed=seed + i)
        np.testing.assert_array_equal(obs["r"], obs_v["r"][i])
        for obs_b, reward_b, *_ in steps_v:
            obs_s, reward_s, *_ = env.step(actions[i])
            assert reward_b[i] == pytest.approx(reward_s, rel=1e-12)
            assert rel_err(obs_b["e"][i], obs_s["e"]) < 1e-12
            np.testing.assert_array_equal(obs_b["r"][i], obs_s["r"])
    venv.close()


def test_rows_are_independent_trials():
    venv = make_vec(noise_std=1e-8)
    venv.reset(seed=0)
    same = np.repeat(thetas("rational")[:1], NUM_ENVS, axis=0)
    obs, reward, *_ = venv.step(same)
    # same action, different seeds: the noise differs between rows
    assert np.max(np.abs(obs["e"][0] - obs["e"][1])) > 1e-10
    quiet = make_vec()
    quiet.reset(seed=0)
    obs_q, reward_q, *_ = quiet.step(same)
    np.testing.assert_array_equal(obs_q["e"][0], obs_q["e"][3])
    assert np.all(reward_q == reward_q[0])


def test_spaces_shapes_and_flags():
    venv = make_vec()
    n = venv.unwrapped.N
    assert venv.num_envs == NUM_ENVS
    assert venv.action_space.shape == (NUM_ENVS, 7)
    assert venv.single_action_space.shape == (7,)
    obs, info = venv.reset(seed=0)
    for key in ("r", "e", "y"):
        assert obs[key].shape == (NUM_ENVS, n) and obs[key].dtype == np.float64
    np.testing.assert_array_equal(obs["e"], 0.0)
    assert info["feedback_cost"].shape == (NUM_ENVS,)
    obs, reward, terminated, truncated, info = venv.step(thetas("rational"))
    assert reward.shape == (NUM_ENVS,) and reward.dtype == np.float64
    assert terminated.dtype == bool and np.all(terminated)
    assert truncated.dtype == bool and not np.any(truncated)
    np.testing.assert_array_equal(obs["y"], obs["r"] - obs["e"])
    np.testing.assert_allclose(reward, -np.sum(obs["e"] ** 2, axis=1) / info["feedback_cost"], rtol=1e-12)
    assert venv.unwrapped.Ts == TS and venv.unwrapped.basis.Ts == TS
    assert venv.unwrapped.controller.dt == TS


@pytest.mark.parametrize(
    "actions",
    [np.zeros((NUM_ENVS - 1, 7)), np.zeros((NUM_ENVS, 6)), np.zeros((NUM_ENVS, 8)), np.zeros(7),
     np.zeros((NUM_ENVS, 7, 1))],
    ids=["too_few_rows", "too_few_params", "too_many_params", "single_action", "3d"],
)
def test_action_shape_errors_raise(actions):
    venv = make_vec()
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        venv.step(actions)
    assert venv.step(thetas("rational"))[1].shape == (NUM_ENVS,)  # still usable


@pytest.mark.parametrize("num_envs", [0, -1, 2.5, "3", True, None])
def test_bad_num_envs_is_refused(num_envs):
    with pytest.raises(ValueError, match="num_envs must be a positive integer"):
        make_vec(num_envs=num_envs)


def test_string_actions_and_non_dict_options_are_refused():
    venv = make_vec()
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="actions must be numeric"):
        venv.step([["a"] * 7] * NUM_ENVS)
    with pytest.raises(ValueError, match="reset options must be a dict"):
        venv.reset(options=["reset_mask"])
    assert venv.step(thetas("rational"))[1].shape == (NUM_ENVS,)


def test_a_row_whose_inverse_has_a_unit_circle_pole_is_named():
    venv = make_vec()
    venv.reset(seed=0)
    actions = thetas("rational")
    actions[2] = 1e300
    with np.errstate(over="ignore"), pytest.raises(ValueError, match=r"actions row 2 \(theta\) cannot be applied"):
        venv.step(actions)  # B's coefficients overflow on the way: that is the point
    assert venv.step(thetas("rational"))[1].shape == (NUM_ENVS,)


def test_non_finite_action_raises():
    venv = make_vec()
    venv.reset(seed=0)
    actions = thetas("rational")
    actions[2, 5] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        venv.step(actions)


def test_divergence_without_stable_inversion_is_per_row():
    venv = make_vec(stable_inversion=False)
    venv.reset(seed=0)
    obs, reward, *_, info = venv.step(thetas("rational"))  # row 1 has a pole at z = 1.5
    assert info["diverged"].tolist() == [False, True, False, False]
    assert reward[1] == -DIVERGED_VALUE
    assert np.all(np.isfinite(reward)) and np.all(reward[[0, 2, 3]] > -1.0)
    assert np.all(np.isfinite(obs["e"]))


def test_reset_with_references_per_row(wafer_loop):
    venv = make_vec()
    n = venv.unwrapped.N
    base = venv.reset(seed=0)[0]["r"][0]
    R = np.stack([base * s for s in (1.0, -0.5, 0.3, 2.0)])
    obs, info = venv.reset(seed=0, options={"reference": R})
    np.testing.assert_array_equal(obs["r"], R)
    obs, reward, *_ = venv.step(np.zeros((NUM_ENVS, 7)))
    np.testing.assert_allclose(reward, -1.0, rtol=1e-14)
    assert rel_err(obs["e"][1], wafer_loop.S.apply(R[1])) < 1e-12
    with pytest.raises(ValueError):
        venv.reset(options={"reference": np.zeros((NUM_ENVS, n - 1))})
    with pytest.raises(ValueError):
        venv.reset(seed=[1, 2])


def test_explicit_seed_list():
    venv = make_vec(noise_std=1e-8)
    venv.reset(seed=[5, 6, 7, 8])
    a = venv.step(thetas("rational"))[0]["e"]
    venv.reset(seed=5)
    b = venv.step(thetas("rational"))[0]["e"]
    np.testing.assert_array_equal(a, b)


# ---------------------------------------------------------------- Gymnasium 1.x conventions


def _sync(num_envs=NUM_ENVS, **kwargs):
    return gym.make_vec(WAFER_ID, num_envs=num_envs, vectorization_mode="sync", **kwargs)


def _assert_same_step(a, b):
    """Two batched step results agree to float rounding, with the same info keys, masks and dtypes."""
    obs_a, reward_a, term_a, trunc_a, info_a = a
    obs_b, reward_b, term_b, trunc_b, info_b = b
    for key in ("r", "e", "y"):
        np.testing.assert_allclose(obs_a[key], obs_b[key], rtol=1e-12, atol=1e-300)
    np.testing.assert_allclose(reward_a, reward_b, rtol=1e-12)
    np.testing.assert_array_equal(term_a, term_b)
    np.testing.assert_array_equal(trunc_a, trunc_b)
    assert set(info_a) == set(info_b)
    for key, value in info_b.items():
        assert np.asarray(info_a[key]).dtype == np.asarray(value).dtype, key
        if key.startswith("_") or np.asarray(value).dtype == bool or np.asarray(value).dtype.kind == "i":
            np.testing.assert_array_equal(info_a[key], value, err_msg=key)
        else:
            np.testing.assert_allclose(info_a[key], value, rtol=1e-12, atol=1e-300, err_msg=key)


@pytest.mark.parametrize("options", ["noise", "noise_disturbance", "random_reference_noise"])
def test_equals_sync_vector_env_over_the_single_env(options):
    """Seeded once, then reset(seed=None) between trials: the batched env and SyncVectorEnv over the single
    env give the same references, errors, rewards and info (keys, masks, dtypes)."""
    kwargs = dict(OPTIONS[options])
    batched, sync = make_vec(**kwargs), _sync(**kwargs)
    actions = thetas("rational")
    obs_b, info_b = batched.reset(seed=11)
    obs_s, info_s = sync.reset(seed=11)
    np.testing.assert_array_equal(obs_b["r"], obs_s["r"])
    assert set(info_b) == set(info_s) == {"feedback_cost", "_feedback_cost"}
    np.testing.assert_allclose(info_b["feedback_cost"], info_s["feedback_cost"], rtol=1e-12)
    first = None
    for _ in range(3):
        step_b, step_s = batched.step(actions), sync.step(actions)
        _assert_same_step(step_b, step_s)
        first = step_b[0]["e"].copy() if first is None else first
        obs_b, _ = batched.reset()  # seed=None: the rows keep their generators
        obs_s, _ = sync.reset()
        np.testing.assert_array_equal(obs_b["r"], obs_s["r"])
    assert not np.allclose(batched.step(actions)[0]["e"], first)  # new noise after reset(seed=None)


def test_reset_without_seed_keeps_each_rows_generator():
    venv = make_vec(noise_std=1e-8)
    venv.reset(seed=5)
    a = venv.step(thetas("rational"))[0]["e"].copy()
    venv.reset()
    b = venv.step(thetas("rational"))[0]["e"].copy()
    venv.reset(seed=5)
    np.testing.assert_array_equal(venv.step(thetas("rational"))[0]["e"], a)
    venv.reset()
    np.testing.assert_array_equal(venv.step(thetas("rational"))[0]["e"], b)
    assert not np.allclose(a, b)


def test_np_random_seed_reflects_the_seed():
    venv = make_vec()
    venv.reset(seed=42)
    assert venv.unwrapped.np_random_seed == (42, 43, 44, 45)  # one seed per row, as in SyncVectorEnv
    venv.reset()
    assert venv.unwrapped.np_random_seed == (42, 43, 44, 45)
    assert len(venv.unwrapped.np_random) == NUM_ENVS


def test_reset_mask_resets_only_the_masked_rows():
    venv = make_vec(reference="random", noise_std=1e-8)
    single = gym.make(WAFER_ID, reference="random", noise_std=1e-8).unwrapped
    obs0, _ = venv.reset(seed=[20, 21, 22, 23])
    step_obs = venv.step(thetas("rational"))[0]
    mask = np.array([True, False, True, False])
    obs, info = venv.reset(seed=[30, 31, 32, 33], options={"reset_mask": mask})
    np.testing.assert_array_equal(info["_feedback_cost"], mask)
    for i in range(NUM_ENVS):
        if mask[i]:  # a new task, drawn from the row's new seed, and a fresh observation
            r_single = single.reset(seed=30 + i)[0]["r"]
            np.testing.assert_array_equal(obs["r"][i], r_single)
            np.testing.assert_array_equal(obs["e"][i], 0.0)
            assert info["feedback_cost"][i] == pytest.approx(single.feedback_cost, rel=1e-14)
        else:  # untouched: same task, last step's observation, generator continues
            np.testing.assert_array_equal(obs["r"][i], obs0["r"][i])
            np.testing.assert_array_equal(obs["e"][i], step_obs["e"][i])
            assert info["feedback_cost"][i] == 0.0
    # the unmasked rows continue their generators: their next trial equals the single env's second trial
    e_next = venv.step(thetas("rational"))[0]["e"]
    single.reset(seed=21)
    single.step(thetas("rational")[1])
    np.testing.assert_allclose(e_next[1], single.step(thetas("rational")[1])[0]["e"], rtol=1e-12, atol=1e-300)


@pytest.mark.parametrize("mask", [
    [True, False, True, False],  # a list, not an array
    np.array([True, False]),  # wrong length
    np.array([[True, False, True, False]]),  # wrong shape
    np.array([1, 0, 1, 0]),  # wrong dtype
    np.zeros(NUM_ENVS, dtype=bool),  # nothing to reset
], ids=["list", "short", "2d", "int", "all_false"])
def test_malformed_reset_masks_are_refused(mask):
    venv = make_vec()
    venv.reset(seed=0)
    with pytest.raises((TypeError, ValueError), match="reset_mask"):
        venv.reset(options={"reset_mask": mask})
    assert venv.step(thetas("rational"))[1].shape == (NUM_ENVS,)  # still usable


def test_unknown_reset_options_raise_like_the_single_env():
    venv = make_vec()
    with pytest.raises(ValueError, match="unknown reset options"):
        venv.reset(options={"refrence": None})
    with pytest.raises(ValueError, match="unknown reset options"):
        gym.make(WAFER_ID).reset(options={"refrence": None})


def test_render_mode_is_refused_with_a_clear_error():
    with pytest.raises(ValueError, match="does not render"):
        make_vec(render_mode="rgb_array")


def test_step_info_has_every_single_env_key_with_masks():
    venv = make_vec(noise_std=1e-8)
    venv.reset(seed=0)
    info = venv.step(thetas("rational"))[4]
    env = gym.make(WAFER_ID, noise_std=1e-8)
    env.reset(seed=0)
    single_info = env.step(thetas("rational")[0])[4]
    for key in single_info:
        assert key in info and f"_{key}" in info, key
        assert np.all(info[f"_{key}"]) and info[f"_{key}"].shape == (NUM_ENVS,)
        assert np.asarray(info[key]).shape[0] == NUM_ENVS
    assert info["f"].shape == (NUM_ENVS, venv.unwrapped.N)
    assert info["needs_stable_inversion"].tolist() == [False, True, False, False]


def test_a_step_never_overwrites_arrays_the_caller_still_holds():
    """Buffers are reused only once nobody else refers to them: held observations, views and info arrays
    keep their values through later steps."""
    venv = make_vec(noise_std=1e-8)
    venv.reset(seed=0)
    obs, _, _, _, info = venv.step(thetas("rational"))
    e, y, f = obs["e"].copy(), obs["y"].copy(), info["f"].copy()
    view = obs["e"][2]
    view_copy = view.copy()
    del obs["y"]  # partly released: still not reused while e and f are held
    for _ in range(3):
        venv.step(thetas("rational") * 1.01)
    np.testing.assert_array_equal(obs["e"], e)
    np.testing.assert_array_equal(info["f"], f)
    np.testing.assert_array_equal(view, view_copy)
    del obs, info, view
    first = venv.step(thetas("rational"))[0]
    address = first["e"].ctypes.data
    del first
    second = venv.step(thetas("rational") * 1.02)[0]  # released: written into the same memory, new values
    assert second["e"].ctypes.data == address
    assert not np.allclose(second["e"], e)
    np.testing.assert_array_equal(second["y"], second["r"] - second["e"])
    assert y.shape == second["y"].shape
