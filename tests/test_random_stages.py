"""The random stage family: deterministic, every drawn loop stable with the promised margins, and
usable through the env (single and vector) without special cases."""

import gymnasium as gym
import numpy as np
import pytest

import ratff_gym
from ratff_gym import plants
from ratff_gym.loop import close_loop

ENV_ID = ratff_gym.ENV_ID
SEEDS = range(20)


def test_same_seed_same_stage_and_different_seeds_differ():
    a, b = plants.random_stage(5), plants.random_stage(5)
    assert a.describe() == b.describe()
    assert np.array_equal(np.asarray(a.plant().A), np.asarray(b.plant().A))
    assert a.describe() != plants.random_stage(6).describe()


@pytest.mark.parametrize("seed", SEEDS)
def test_every_drawn_stage_keeps_its_promises(seed):
    st = plants.random_stage(seed)
    d = st.describe()
    assert 0.5 <= d["mass_kg"] <= 200
    assert 1 <= len(d["modes_hz"]) <= 3
    nyquist = 0.5 / d["Ts"]
    assert 20 <= d["modes_hz"][0] <= nyquist / 4 + 1e-9
    assert all(b > a for a, b in zip(d["modes_hz"], d["modes_hz"][1:], strict=False))
    assert max(d["modes_hz"]) < nyquist
    assert all(0.002 <= z <= 0.05 for z in d["zeta"])
    assert 1e-4 - 1e-12 <= d["Ts"] <= 1e-3 + 1e-12
    assert d["crossover_hz"] < d["modes_hz"][0]
    assert d["collocated"] == all(g > 0 for g in d["gamma"])
    # the checks are re-done independently: pole radius from close_loop, max|S| on a finer grid
    loop = close_loop(*st.system())
    assert np.max(np.abs(loop.closed_loop_poles)) < 1
    nu = [np.logspace(-5, 0, 20000)] + [np.linspace(0.95, 1.05, 2000) * 2 * hz * d["Ts"] for hz in d["modes_hz"]]
    w = np.exp(1j * np.pi * np.clip(np.concatenate(nu), 1e-6, 1))
    max_s = np.max(np.abs(loop.S.freqresp(w)))
    assert max_s <= 1.02 * plants.MAX_SENSITIVITY
    assert abs(max_s - d["max_sensitivity"]) <= 0.02 * max_s
    r = st.tasks.reference(st.tasks.first, st.Ts)
    assert r.size == d["N"] and r[0] == 0 and r[-1] == pytest.approx(d["stroke_m"])
    assert 1e-3 <= d["stroke_m"] <= 0.3


def test_family_covers_what_it_promises():
    stages = [plants.random_stage(s).describe() for s in range(60)]
    assert {d["collocated"] for d in stages} == {True, False}
    assert {len(d["modes_hz"]) for d in stages} == {1, 2, 3}
    assert len({d["Ts"] for d in stages}) >= 5


def test_a_design_outside_the_bound_is_redrawn():
    """A tighter bound on max|S| is honoured by retuning or redrawing (more redraws, smaller max|S|)."""
    loose, tight = plants.random_stage(3), plants.random_stage(3, max_sensitivity=1.7)
    assert tight.max_sensitivity <= 1.7 < loose.max_sensitivity or tight.redraws > loose.redraws


def test_unstable_design_is_detected():
    modal = plants.ModalPlant(1.0, (plants.Mode(50.0, 0.01, 1.0),))
    radius, max_s = plants._loop_checks(modal.plant(), plants.pid_lead_lowpass(60.0, 1.0, 1e-3), 1e-3)
    assert radius >= 1 and max_s == np.inf


def test_bad_plant_seed_is_refused():
    for bad in (-1, 1.5, "3", True):
        with pytest.raises(ValueError, match="seed .*plant_seed"):  # its own argument, and the env's name
            plants.random_stage(bad)
    with pytest.raises(ValueError, match="plant_seed"):
        gym.make(ENV_ID, stage="wafer", plant_seed=1)


def test_env_switches_plant_on_reset_without_a_new_process():
    env = gym.make(ENV_ID, stage="random", plant_seed=3)
    env.reset(seed=0)
    first = dict(env.unwrapped.stage_info)
    obs, _ = env.reset(options={"plant_seed": 7})
    u = env.unwrapped
    assert u.stage_info == plants.random_stage(7).describe() != first
    assert obs["r"].shape == (u.N,) == env.observation_space["r"].shape
    assert u.Ts == plants.random_stage(7).Ts
    fresh = gym.make(ENV_ID, stage="random", plant_seed=7)
    fresh.reset(seed=0)
    theta = np.zeros(u.basis.n_params)
    assert env.step(theta)[4]["cost"] == pytest.approx(fresh.step(theta)[4]["cost"], rel=1e-12)
    with pytest.raises(ValueError, match="plant_seed"):
        gym.make(ENV_ID).reset(options={"plant_seed": 1})


def test_vector_env_constructs_on_random_stages():
    vec = gym.make_vec(ENV_ID, num_envs=2, stage="random", plant_seed=4)
    obs, _ = vec.reset(seed=0)
    assert obs["r"].shape == (2, plants.random_stage(4).tasks.length(plants.random_stage(4).Ts))
    vec.close()


def test_random_stage_with_perturbed_model():
    st = plants.random_stage(2)
    model = st.modal.perturbed(mass=1.1, stiffness=0.9, damping=1.1)
    assert model.mass == pytest.approx(1.1 * st.modal.mass)
    assert model.modes[0].hz == pytest.approx(st.modal.modes[0].hz * np.sqrt(0.9 / 1.1))
    assert isinstance(ratff_gym.FlexibleStageEnv(stage="random", plant_seed=2).stage_info, dict)


def test_random_and_custom_envs_pickle_and_switch_after_unpickling():
    import pickle

    plant, controller, _ = plants.wafer_stage()
    custom = ratff_gym.FlexibleStageEnv(plant=plant, controller=controller)
    assert pickle.loads(pickle.dumps(custom)).N == custom.N
    env = ratff_gym.FlexibleStageEnv(stage="random", plant_seed=3)
    copy = pickle.loads(pickle.dumps(env))
    copy.reset(options={"plant_seed": 5})
    assert copy.stage_info == plants.random_stage(5).describe()


def test_a_bad_plant_seed_in_reset_options_is_refused_and_the_env_stays_on_its_stage():
    env = gym.make(ENV_ID, stage="random", plant_seed=3)
    env.reset(seed=0)
    before = dict(env.unwrapped.stage_info)
    for bad in (None, -1, 1.5, "2", True):
        with pytest.raises(ValueError, match="plant_seed"):
            env.reset(options={"plant_seed": bad})
    assert env.unwrapped.stage_info == before
    env.reset(seed=0)
    assert np.isfinite(env.step(np.zeros(env.action_space.shape))[4]["cost"])
