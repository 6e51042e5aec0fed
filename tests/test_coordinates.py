"""Physical and well-conditioned search coordinates of theta (learners.coordinates)."""

from __future__ import annotations

import functools

import control as ct
import gymnasium as gym
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from learners_common import WAFER_ID, oracle_result

from experiments.blackbox_coordinates import gauss_newton_hessian
from learners.coordinates import FORMS, PhysicalCoordinates, SearchCoordinates, _prior_box
from learners.rl import theta_map_for
from ratff_gym import FreeSignal, Polynomial, Rational, plants
from ratff_gym.loop import UnstableLoopError, close_loop

TS = plants.WAFER_TS
W0 = 2 * np.pi * np.sqrt(50.0 * 1000.0)
BASES = {
    "default rational": Rational(),
    "polynomial": Polynomial(),
    "rational 1..2 / 1..2": Rational((1, 2), (1, 2)),
    "rational 0..4 / 1..4": Rational((0, 1, 2, 3, 4), (1, 2, 3, 4)),
    "rational gaps": Rational((1, 2, 4), (1, 3)),
    "bolder tau=1": Rational((1, 2), (1, 2), tau=1.0),
}


def _scaled(phys: PhysicalCoordinates, theta: np.ndarray) -> np.ndarray:
    """theta in dimensionless units: a_p / (m0 w^(2-p)) and b_q w^q (w = w0 in xi units)."""
    b = phys.basis
    w = phys._w
    return np.concatenate([theta[: b.n_a] / (phys.mass * w ** (2.0 - np.array(b.numerator))),
                           theta[b.n_a :] * w ** np.array(b.denominator, dtype=float)])


def _assert_round_trip(phys: PhysicalCoordinates, theta: np.ndarray) -> None:
    back = phys.to_theta(phys.to_physical(theta))
    err = np.abs(_scaled(phys, back) - _scaled(phys, theta))
    assert np.max(err) <= 1e-12 * (1.0 + np.linalg.norm(_scaled(phys, theta))), (theta, back)


def _phys(name: str, form: str) -> PhysicalCoordinates:
    return PhysicalCoordinates(BASES[name].bind(TS), W0, 10.0, form)


@functools.cache
def _rl_map(name: str):
    return theta_map_for(gym.make(WAFER_ID, basis=BASES[name]))


@pytest.mark.parametrize("form", FORMS)
@pytest.mark.parametrize("name", list(BASES))
@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_theta_to_physical_to_theta_round_trips_to_1e12(name, form, data):
    """theta drawn as the image of physical quantities up to three times beyond the prior box (zeta up to
    +-3: real root pairs), then theta -> phi -> theta."""
    phys = _phys(name, form)
    lo, hi = _prior_box(phys, (1.0, 100.0), (50.0, 1000.0))
    mid, half = (lo + hi) / 2, 3 * (hi - lo) / 2
    unit = np.array(data.draw(st.lists(st.floats(-1, 1), min_size=phys.n_params, max_size=phys.n_params)))
    theta = phys.to_theta(mid + half * unit)
    try:
        phys.to_physical(theta)
    except ValueError as exc:  # a degenerate draw (e.g. a pair whose roots became mixed in sign)
        assert any(word in str(exc) for word in ("positive", "factor", "pair", "degree", "infinity")), str(exc)
        assume(False)
    _assert_round_trip(phys, theta)


@pytest.mark.parametrize("form", FORMS)
@pytest.mark.parametrize("name", list(BASES))
def test_physical_coordinates_cover_most_of_the_prior_box_and_round_trip_there(name, form):
    phys = _phys(name, form)
    m = _rl_map(name)
    rng = np.random.default_rng(0)
    inside = 0
    for _ in range(300):
        theta = m.to_theta(rng.uniform(-1, 1, m.n_params))
        try:
            phys.to_physical(theta)
        except ValueError as exc:
            assert any(word in str(exc) for word in ("positive", "factor", "pair", "degree", "infinity")), str(exc)
            continue
        inside += 1
        _assert_round_trip(phys, theta)
    assert inside >= 25  # each log-frequency coordinate takes one sign of its term: up to 1/8 of the box here


def test_default_optimum_reads_as_physical_quantities():
    theta, _ = oracle_result("rational")
    phys = PhysicalCoordinates(Rational().bind(TS), W0, 10.0, "factors")
    phi = dict(zip(phys.names, phys.to_physical(theta), strict=True))
    assert np.exp(phi["log_mass"]) == pytest.approx(plants.WAFER.mass, rel=0.01)  # m1 + m2
    resonance_hz = W0 * np.exp(phi["log_w1_w0"]) / (2 * np.pi)
    assert 150 < resonance_hz < 250  # B's second-order factor near the stage's 180/220 Hz modes
    _assert_round_trip(phys, theta)


def test_bad_input_is_refused_with_the_reason():
    phys = _phys("default rational", "factors")
    with pytest.raises(ValueError, match="mass coefficient a2"):
        phys.to_physical(np.array([0.0, -1.0, 0, 0, 0, 0, 0]))
    with pytest.raises(ValueError, match="second-order factor"):  # B = 1 has no resonance form
        phys.to_physical(np.array([0.0, 10.0, 0, 0, 0, 0, 0]))
    with pytest.raises(ValueError, match="a4 .* must be positive"):
        _phys("default rational", "coefficients").to_physical(np.array([0.0, 10.0, -1e-6, 0, 0, 1e-6, 0]))
    with pytest.raises(ValueError, match="phi must have 7"):
        phys.to_theta(np.zeros(3))
    with pytest.raises(ValueError, match="non-finite"):
        phys.to_theta(np.full(7, np.nan))
    with pytest.raises(ValueError, match="form"):
        PhysicalCoordinates(Rational().bind(TS), W0, 10.0, "roots")
    with pytest.raises(ValueError, match="FreeSignal"):
        PhysicalCoordinates(FreeSignal(10, TS), W0, 10.0)
    env = gym.make(WAFER_ID)
    with pytest.raises(ValueError, match="mass_range"):
        SearchCoordinates.for_env(env, mass_range=(0.0, 10.0))
    with pytest.raises(ValueError, match="stabilises no rigid body of the prior mass_range"):
        SearchCoordinates.for_env(gym.make("ratff_gym/BolderMotion-v0"), mass_range=(1e3, 1e5))
    with pytest.raises(ValueError, match="u_best must have 7"):
        SearchCoordinates.for_env(env).restart_point(np.random.default_rng(0), np.zeros(3))


# ---------------------------------------------------------------------------------------------- search coordinates
def test_search_coordinates_round_trip_and_the_nominal_is_a_rigid_body_of_the_prior_mass():
    env = gym.make(WAFER_ID)
    sc = SearchCoordinates.for_env(env)
    lower, upper = sc.bounds
    assert np.all(lower < 0) and np.all(upper > 0)  # the nominal u = 0 lies inside the prior box
    w = W0  # tau = Ts: xi units are rad/s
    np.testing.assert_allclose(sc.to_theta(np.zeros(7)), [0.0, 10.0, 10.0 / w**2, 0, 0, 1.0 / w**2, 0], rtol=1e-12,
                               atol=1e-300)
    rng = np.random.default_rng(1)
    for _ in range(50):
        u = rng.uniform(lower, upper)
        np.testing.assert_allclose(sc.to_coordinates(sc.to_theta(u)), u, rtol=1e-9, atol=1e-12)


def test_search_coordinates_come_from_priors_only():
    """The same basis, controller, Ts and reference with another plant give the same coordinates."""
    default = SearchCoordinates.for_env(gym.make(WAFER_ID))
    other_plant = plants.WAFER.perturbed(mass=1.3, stiffness=0.7, damping=2.0).plant()
    other = SearchCoordinates.for_env(gym.make(WAFER_ID, plant=other_plant, controller=plants.wafer_stage_controller()))
    np.testing.assert_array_equal(default.scale, other.scale)
    np.testing.assert_array_equal(default.center, other.center)
    np.testing.assert_array_equal(default.lower, other.lower)



def test_every_search_coordinate_matters_about_equally_at_the_default_optimum():
    env = gym.make(WAFER_ID, noise_std=0.0)
    theta, _ = oracle_result("rational")
    sc = SearchCoordinates.for_env(env)
    H = gauss_newton_hessian(env, sc.to_theta, sc.to_coordinates(theta))
    assert np.all(np.diag(H) > 0.2) and np.all(np.diag(H) < 5.0), np.diag(H)
    assert np.linalg.cond(H) < 1e3
    rl_map = theta_map_for(env)  # the RL action map of the same priors, for comparison
    H_rl = gauss_newton_hessian(env, rl_map.to_theta, rl_map.to_action(theta))
    assert np.linalg.cond(H_rl) > 1e6


def test_the_nominal_mass_is_one_the_known_controller_stabilises():
    """Random stage 0 (0.62 kg) has a controller that does not hold the 10 kg geometric mean of 0.5..200 kg:
    the nominal moves to the nearest mass of the range that it holds, and the coordinates still round trip."""
    env = gym.make(WAFER_ID, stage="random", plant_seed=0)
    sc = SearchCoordinates.for_env(env, mass_range=(0.5, 200.0), resonance_range_hz=(20.0, 0.45 / env.unwrapped.Ts))
    m0 = sc.to_theta(np.zeros(7))[1]
    assert 0.5 <= m0 < 10.0
    rigid_body = ct.ss([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0 / m0]], [[1.0, 0.0]], [[0.0]])
    loop = close_loop(rigid_body, env.unwrapped.controller, env.unwrapped.Ts)  # UnstableLoopError if not held
    assert np.max(np.abs(loop.closed_loop_poles)) < 1.0
    with pytest.raises(UnstableLoopError):  # the geometric mean of the range is not held
        close_loop(ct.ss([[0.0, 1.0], [0.0, 0.0]], [[0.0], [0.1]], [[1.0, 0.0]], [[0.0]]), env.unwrapped.controller,
                   env.unwrapped.Ts)
    u = np.random.default_rng(2).uniform(*sc.bounds)
    np.testing.assert_allclose(sc.to_coordinates(sc.to_theta(u)), u, rtol=1e-9, atol=1e-12)


def test_restart_points_are_rigid_bodies_of_the_best_mass_with_a_drawn_resonance():
    env = gym.make(WAFER_ID)
    sc = SearchCoordinates.for_env(env)
    lower, upper = sc.bounds
    u_best = np.random.default_rng(3).uniform(lower, upper)
    rng = np.random.default_rng(4)
    frequencies = []
    for _ in range(20):
        u = sc.restart_point(rng, u_best)
        assert np.all(u >= lower) and np.all(u <= upper)
        theta = sc.to_theta(u)
        phi = dict(zip(sc.names, sc.to_physical(u), strict=True))
        assert phi["log_mass"] == pytest.approx(sc.to_physical(u_best)[1], rel=1e-12)
        assert phi["log_wA4_w0"] == pytest.approx(phi["log_wB2_w0"], abs=1e-12)  # A's and B's terms cancel
        r = env.unwrapped.reference
        np.testing.assert_allclose(env.unwrapped.basis.apply(theta, r),
                                   env.unwrapped.basis.apply(np.r_[0.0, theta[1], 0, 0, 0, 0, 0], r),
                                   rtol=1e-9, atol=1e-12 * np.max(np.abs(env.unwrapped.basis.apply(theta, r))))
        frequencies.append(W0 * np.exp(phi["log_wB2_w0"]) / (2 * np.pi))
    assert 50.0 <= min(frequencies) and max(frequencies) <= 1000.0
    assert max(frequencies) / min(frequencies) > 5.0  # spread over the prior range, not stuck at w0
