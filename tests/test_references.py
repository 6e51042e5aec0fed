"""Tests of the snap-limited (make4) reference trajectories in ratff_gym.references."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ratff_gym.references import (
    Move,
    default_move,
    fourth_order_reference,
    make4,
    make4_rounded_together,
    padding_for,
    profile,
    random_move,
    validate_reference,
)
from ratff_gym.tasks import TASKS

WEIGHTS = np.array([8.0, 4.0, 2.0, 1.0])  # T = 8 t1 + 4 t2 + 2 t3 + t4
HAND = (0.1, 0.5, 5.0, 200.0, 1e5)  # p, v, a, j, d of the hand-checkable case


def closed_forms(t: np.ndarray, d: float) -> tuple[float, float, float, float]:
    """Peak jerk, acceleration, velocity and the distance for durations t and snap d."""
    t1, t2, t3, t4 = t
    jerk = d * t1
    acc = jerk * (t1 + t2)
    vel = acc * (2 * t1 + t2 + t3)
    return jerk, acc, vel, vel * (4 * t1 + 2 * t2 + t3 + t4)


def random_bounds(rng: np.random.Generator) -> tuple[float, float, float, float, float]:
    """Bounds (p, v, a, j, d) drawn log-uniformly over wide ranges so that every bound sometimes limits."""
    lo = np.log([1e-4, 1e-2, 0.5, 10.0, 1e3])
    hi = np.log([1.0, 2.0, 50.0, 1e4, 1e6])
    return tuple(float(x) for x in np.exp(rng.uniform(lo, hi)))


BOUND_SETS = [random_bounds(np.random.default_rng(seed)) for seed in range(12)]


def close(x: float, y: float, rtol: float = 1e-9) -> bool:
    """Relative closeness used for 'bound met with equality'."""
    return abs(x - y) <= rtol * abs(y)


def assert_bounds_active(t: np.ndarray, bounds: tuple[float, ...]) -> None:
    """Each positive duration is limited by some bound (time optimality of the stepwise construction)."""
    p, v, a, j, d = bounds
    t1, t2, t3, t4 = t
    jerk, acc, vel, dist = closed_forms(t, d)
    assert close(dist, p)
    vel_or_p = close(vel, v) or t4 == 0.0  # t3 is limited by v or, when t4 == 0, by p
    acc_or_next = close(acc, a) or (t3 == 0.0 and vel_or_p)
    assert close(jerk, j) or (t2 == 0.0 and acc_or_next), "t1 not limited by any bound"
    if t2 > 0:
        assert acc_or_next, "t2 not limited by any bound"
    if t3 > 0:
        assert vel_or_p, "t3 not limited by any bound"
    if t4 > 0:
        assert close(vel, v), "t4 > 0 but the velocity bound is not reached"


# ------------------------------------------------------------------------------------------------------
# make4, continuous time
# ------------------------------------------------------------------------------------------------------


def test_hand_checkable_case() -> None:
    t, d_used = make4(*HAND)
    np.testing.assert_allclose(t, [0.002, 0.023, 0.073, 0.073], rtol=1e-12)
    assert WEIGHTS @ t == pytest.approx(0.327, rel=1e-12)
    assert d_used == HAND[4]


@pytest.mark.parametrize("bounds", BOUND_SETS)
def test_closed_forms_and_bounds_on_sampled_profile(bounds: tuple[float, ...]) -> None:
    p, v, a, j, d = bounds
    t, d_used = make4(*bounds)
    assert d_used == d
    jerk, acc, vel, dist = closed_forms(t, d)
    assert dist == pytest.approx(p, rel=1e-12)
    assert jerk <= j * (1 + 1e-12) and acc <= a * (1 + 1e-12) and vel <= v * (1 + 1e-12)
    assert_bounds_active(t, bounds)

    Ts = WEIGHTS @ t / 20000
    prof = profile(t, d, Ts)
    # sampled peaks lie below the closed forms by at most (Lipschitz constant) * Ts
    for key, peak, slope in (("j", jerk, d), ("a", acc, jerk), ("v", vel, acc)):
        sampled_peak = np.max(np.abs(prof[key]))
        assert peak - slope * Ts <= sampled_peak <= peak * (1 + 1e-12), key
    assert np.max(np.abs(prof["s"])) <= d
    assert np.max(np.abs(prof["j"])) <= j * (1 + 1e-9)
    assert np.max(np.abs(prof["a"])) <= a * (1 + 1e-9)
    assert np.max(np.abs(prof["v"])) <= v * (1 + 1e-9)
    assert prof["x"][-1] == pytest.approx(p, rel=1e-12)


# name: (p, v, a, j, d), which durations must be zero, which bound limits t1
LIMIT_CASES = {
    "j-a-v (hand)": ((0.1, 0.5, 5.0, 200.0, 1e5), [], "j"),
    "a limits t1 -> t2 = 0": ((0.1, 0.5, 5.0, 1e4, 1e5), [1], "a"),
    "v limits t1 -> t2 = t3 = 0": ((0.1, 0.05, 100.0, 1e4, 1e5), [1, 2], "v"),
    "p limits t1 -> t2 = t3 = t4 = 0": ((1e-6, 10.0, 100.0, 1e4, 1e5), [1, 2, 3], "p"),
    "v limits t2 -> t3 = 0": ((0.1, 0.05, 5.0, 200.0, 1e5), [2], "j"),
    "p limits t2 -> t3 = t4 = 0": ((1e-4, 0.5, 5.0, 200.0, 1e5), [2, 3], "j"),
    "p limits t3 -> t4 = 0": ((0.03, 0.5, 5.0, 200.0, 1e5), [3], "j"),
}


@pytest.mark.parametrize("case", list(LIMIT_CASES), ids=list(LIMIT_CASES))
def test_each_bound_limiting(case: str) -> None:
    bounds, zero, t1_by = LIMIT_CASES[case]
    p, v, a, j, d = bounds
    t, _ = make4(*bounds)
    for i in range(4):
        if i in zero:
            assert t[i] == 0.0, f"t{i + 1} should be 0, got {t[i]}"
        else:
            assert t[i] > 1e-6, f"t{i + 1} should be > 0, got {t[i]}"
    expected_t1 = {"p": (p / (8 * d)) ** 0.25, "v": (v / (2 * d)) ** (1 / 3), "a": (a / d) ** 0.5, "j": j / d}
    assert t[0] == pytest.approx(expected_t1[t1_by], rel=1e-12)
    assert_bounds_active(t, bounds)
    jerk, acc, vel, dist = closed_forms(t, d)
    assert jerk <= j * (1 + 1e-12) and acc <= a * (1 + 1e-12) and vel <= v * (1 + 1e-12)
    assert dist == pytest.approx(p, rel=1e-12)


def test_negative_distance_uses_magnitude() -> None:
    t_pos, _ = make4(*HAND)
    t_neg, d_neg = make4(-HAND[0], *HAND[1:])
    np.testing.assert_array_equal(t_pos, t_neg)
    assert d_neg > 0


# ------------------------------------------------------------------------------------------------------
# make4, sampled
# ------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("Ts", [1e-3, 1 / 2500, 1e-4])
@pytest.mark.parametrize("bounds", BOUND_SETS[:6] + [HAND])
def test_sampled_durations(bounds: tuple[float, ...], Ts: float) -> None:
    p, v, a, j, d = bounds
    t_cont, _ = make4(*bounds)
    t, d_used = make4_rounded_together(*bounds, Ts=Ts)
    counts = t / Ts
    np.testing.assert_allclose(counts, np.round(counts), rtol=0, atol=1e-9)
    assert np.all(t >= t_cont * (1 - 1e-12))
    assert np.all(t - t_cont < Ts * (1 + 1e-9))
    assert 0 < d_used <= d
    jerk, acc, vel, dist = closed_forms(t, d_used)
    assert dist == pytest.approx(p, rel=1e-12)
    assert jerk <= j * (1 + 1e-12) and acc <= a * (1 + 1e-12) and vel <= v * (1 + 1e-12)

    prof = profile(t, d_used, Ts)
    assert prof["x"].size == round(WEIGHTS @ t / Ts) + 1
    assert prof["x"][-1] == pytest.approx(p, rel=1e-12)
    assert np.max(np.abs(prof["v"])) <= v * (1 + 1e-9)
    assert np.max(np.abs(prof["a"])) <= a * (1 + 1e-9)
    assert np.max(np.abs(prof["j"])) <= j * (1 + 1e-9)


def test_sampled_hand_case_is_already_on_grid() -> None:
    t, d_used = make4(*HAND, Ts=1e-3)
    np.testing.assert_allclose(t, [0.002, 0.023, 0.073, 0.073], rtol=1e-12)
    assert d_used == pytest.approx(HAND[4], rel=1e-12)


# ------------------------------------------------------------------------------------------------------
# profile
# ------------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def sampled_default() -> tuple[dict[str, np.ndarray], np.ndarray, float, float]:
    """Profile of the default move at 2500 Hz: (profile, durations, d_used, Ts)."""
    m = default_move()
    Ts = 1 / 2500
    t, d_used = make4_rounded_together(m.p, m.v, m.a, m.j, m.d, Ts=Ts)
    return profile(t, d_used, Ts), t, d_used, Ts


def test_boundary_conditions(sampled_default) -> None:
    prof, _, _, _ = sampled_default
    assert prof["x"][0] == 0.0
    assert prof["x"][-1] == default_move().p
    for key in ("v", "a", "j"):
        assert abs(prof[key][0]) == 0.0
        assert abs(prof[key][-1]) < 1e-12 * np.max(np.abs(prof[key]))


def test_antisymmetry_and_monotonicity(sampled_default) -> None:
    prof, _, _, _ = sampled_default
    x, p = prof["x"], default_move().p
    np.testing.assert_allclose(x[::-1], p - x, rtol=0, atol=1e-13)
    np.testing.assert_allclose(prof["v"][::-1], prof["v"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(prof["a"][::-1], -prof["a"], rtol=0, atol=1e-10)
    assert np.all(np.diff(x) >= 0)
    assert np.all(prof["v"] >= 0)


def test_snap_sign_pattern(sampled_default) -> None:
    prof, t, d_used, Ts = sampled_default
    s = prof["s"][:-1]
    runs = [s[0]] + [s[i] for i in range(1, s.size) if s[i] != s[i - 1]]
    expected = d_used * np.array([1, 0, -1, 0, -1, 0, 1, 0, -1, 0, 1, 0, 1, 0, -1])
    np.testing.assert_array_equal(runs, expected)  # default move has all durations > 0
    counts = np.round(t / Ts).astype(int)
    assert np.count_nonzero(s == d_used) == 4 * counts[0]


def test_exact_discrete_integration(sampled_default) -> None:
    """With durations on the sample grid every sample step lies in one polynomial piece, so these hold."""
    prof, _, _, Ts = sampled_default
    x, v, a, j, s = (prof[k] for k in ("x", "v", "a", "j", "s"))
    np.testing.assert_allclose(np.diff(j), Ts * s[:-1], rtol=0, atol=1e-10 * np.max(np.abs(j)))
    np.testing.assert_allclose(np.diff(a), Ts * (j[1:] + j[:-1]) / 2, rtol=0, atol=1e-12 * np.max(np.abs(a)))
    dv = Ts * (a[1:] + a[:-1]) / 2 - Ts**3 / 12 * s[:-1]
    np.testing.assert_allclose(np.diff(v), dv, rtol=0, atol=1e-12 * np.max(np.abs(v)))
    dx = Ts * (v[1:] + v[:-1]) / 2 - Ts**2 / 12 * np.diff(a)
    np.testing.assert_allclose(np.diff(x), dx, rtol=0, atol=1e-12 * np.max(np.abs(x)))


def test_finite_difference_velocity_off_grid() -> None:
    """Durations not on the grid: trapezoid error bound |dx/Ts - mean(v)| <= Ts^2 max|j| / 12."""
    t, d = make4(*HAND)
    Ts = 1.37e-4
    prof = profile(t, d, Ts)
    x, v = prof["x"], prof["v"]
    err = np.diff(x) / Ts - (v[1:] + v[:-1]) / 2
    assert np.max(np.abs(err)) <= Ts**2 * HAND[3] / 12 * (1 + 1e-6) + 1e-12


def test_profile_holds_after_end_and_truncates() -> None:
    t, d = make4_rounded_together(*HAND, Ts=1e-3)
    full = profile(t, d, 1e-3)
    n = full["x"].size
    longer = profile(t, d, 1e-3, n_samples=n + 50)
    np.testing.assert_array_equal(longer["x"][:n], full["x"])
    np.testing.assert_array_equal(longer["x"][n - 1 :], full["x"][-1])
    assert full["x"][-1] == pytest.approx(HAND[0], rel=1e-15)
    for key in ("v", "a", "j", "s"):
        np.testing.assert_array_equal(longer[key][n:], 0.0)
    shorter = profile(t, d, 1e-3, n_samples=10)
    np.testing.assert_array_equal(shorter["x"], full["x"][:10])
    mirrored = profile(t, -d, 1e-3)
    np.testing.assert_allclose(mirrored["x"], -full["x"], rtol=0, atol=1e-15)


def test_profile_large_n_is_fast_enough() -> None:
    t, d = make4(*HAND)
    prof = profile(t, d, 1e-6, n_samples=200_000)
    assert prof["x"].shape == (200_000,)
    assert np.all(np.diff(prof["x"]) >= -1e-15)


# ------------------------------------------------------------------------------------------------------
# references
# ------------------------------------------------------------------------------------------------------


def test_fourth_order_reference_padding() -> None:
    m, Ts = default_move(), 1 / 2500
    t, d_used = make4_rounded_together(m.p, m.v, m.a, m.j, m.d, Ts=Ts)
    move_x = profile(t, d_used, Ts)["x"]
    n_move = move_x.size
    r = fourth_order_reference(m, Ts, pre=7, post=11, dwell=5)
    assert r.dtype == np.float64
    assert r.shape == (7 + n_move + 5 + 11,)
    np.testing.assert_array_equal(r[:7], 0.0)
    np.testing.assert_allclose(r[7 : 7 + n_move], move_x, rtol=0, atol=1e-15)
    assert r[7 + n_move - 1] == m.p
    np.testing.assert_array_equal(r[7 + n_move :], m.p)
    assert fourth_order_reference(m, Ts).shape == (n_move,)


def test_negative_move_is_mirrored() -> None:
    m = default_move()
    back = dataclasses.replace(m, p=-m.p)
    r_fwd = fourth_order_reference(m, 1 / 2500, pre=3, post=4)
    r_back = fourth_order_reference(back, 1 / 2500, pre=3, post=4)
    np.testing.assert_array_equal(r_back, -r_fwd)
    assert r_back[-1] == -m.p


def test_reference_pair() -> None:
    Ts = 1 / 2500
    r1, r2 = TASKS["wafer"].pair(Ts)
    pre = padding_for(Ts, TASKS["wafer"].pre_s)
    assert r1.shape == r2.shape
    np.testing.assert_array_equal(r1[:pre], 0.0)
    np.testing.assert_array_equal(r2[:pre], 0.0)
    assert r1[-1] == default_move().p
    assert 0.5 * r1[-1] < r2[-1] < 0.7 * r1[-1]
    np.testing.assert_array_equal(r1[-30:], r1[-1])
    np.testing.assert_array_equal(r2[-30:], r2[-1])
    # different shapes, not just scaled copies
    assert not np.allclose(r2 / r2[-1], r1 / r1[-1], atol=1e-3)


def test_default_move_duration() -> None:
    m = default_move()
    t, _ = make4_rounded_together(m.p, m.v, m.a, m.j, m.d, Ts=1 / 2500)
    assert 0.15 < WEIGHTS @ t < 0.5
    assert np.all(t > 0)


def test_random_move_reproducible_and_within_spread() -> None:
    a1 = random_move(np.random.default_rng(5))
    a2 = random_move(np.random.default_rng(5))
    b = random_move(np.random.default_rng(6))
    assert a1 == a2
    assert a1 != b
    base = Move(p=-0.2, v=0.8, a=10.0, j=1000.0, d=1e5)
    rng = np.random.default_rng(0)
    for _ in range(50):
        m = random_move(rng, base=base, spread=0.25)
        assert m.p < 0
        for name in ("p", "v", "a", "j", "d"):
            ratio = abs(getattr(m, name)) / abs(getattr(base, name))
            assert 0.75 <= ratio <= 1.25
    assert random_move(np.random.default_rng(1), base=base, spread=0.0) == base


def test_padding_for() -> None:
    assert padding_for(1 / 2500, 0.1) == 250
    assert padding_for(1e-3, 0.0105) == 11
    assert padding_for(1e-3, 0.0) == 0
    assert padding_for(0.1, 3 * 0.1) == 3  # 0.30000000000000004 / 0.1 > 3 in floating point


def test_on_grid_durations_are_not_rounded_up_by_float_noise() -> None:
    """A continuous duration of exactly k samples must round to k samples, not k + 1."""
    for Ts in (0.1, 1 / 2500, 1e-4):
        for k in range(1, 40):
            t1 = k * Ts  # often k * Ts / Ts > k in floating point
            t, _ = make4(8.0 * 1e3 * t1**4, 1e9, 1e9, 1e9, 1e3, Ts=Ts)
            assert round(t[0] / Ts) == k, (Ts, k, t)
            np.testing.assert_array_equal(t[1:], 0.0)


def test_validate_reference() -> None:
    r = [0.0, 1.0, 2.0]
    out = validate_reference(r)
    assert out.dtype == np.float64 and out.shape == (3,)
    src = np.arange(4.0)
    out = validate_reference(src)
    out[0] = 99.0
    assert src[0] == 0.0  # copy
    with pytest.raises(ValueError, match="shape"):
        validate_reference(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="length"):
        validate_reference([1.0])
    with pytest.raises(ValueError, match="index 2"):
        validate_reference([0.0, 1.0, np.nan, 3.0])
    with pytest.raises(ValueError, match="index 1"):
        validate_reference([0.0, np.inf])


# ------------------------------------------------------------------------------------------------------
# bad inputs
# ------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"p": 0.0}, "p"),
        ({"p": np.nan}, "p"),
        ({"v": -1.0}, "v"),
        ({"a": 0.0}, "a"),
        ({"j": np.inf}, "j"),
        ({"d": np.nan}, "d"),
        ({"Ts": 0.0}, "Ts"),
        ({"Ts": -1e-3}, "Ts"),
    ],
)
def test_make4_bad_inputs(kwargs: dict, name: str) -> None:
    args = dict(zip("pvajd", HAND, strict=True)) | {"Ts": None} | kwargs
    with pytest.raises(ValueError, match=rf"^{name} "):
        make4(**args)


def test_other_bad_inputs() -> None:
    t, d = make4(*HAND)
    with pytest.raises(ValueError, match="Ts"):
        profile(t, d, 0.0)
    with pytest.raises(ValueError, match="t must"):
        profile(t[:3], d, 1e-3)
    with pytest.raises(ValueError, match="t must"):
        profile(np.array([0.0, 0.1, 0.1, 0.1]), d, 1e-3)
    with pytest.raises(ValueError, match="d "):
        profile(t, 0.0, 1e-3)
    with pytest.raises(ValueError, match="n_samples"):
        profile(t, d, 1e-3, n_samples=-1)
    with pytest.raises(ValueError, match="v "):
        Move(p=0.1, v=-1.0, a=1.0, j=1.0, d=1.0)
    with pytest.raises(ValueError, match="p "):
        Move(p=0.0, v=1.0, a=1.0, j=1.0, d=1.0)
    with pytest.raises(ValueError, match="pre"):
        fourth_order_reference(default_move(), 1e-3, pre=-1)
    with pytest.raises(ValueError, match="Ts"):
        fourth_order_reference(default_move(), 0.0)
    with pytest.raises(ValueError, match="spread"):
        random_move(np.random.default_rng(0), spread=1.0)
    with pytest.raises(ValueError, match="seconds"):
        padding_for(1e-3, -1.0)
    with pytest.raises(ValueError, match="Ts"):
        padding_for(0.0, 1.0)


# ------------------------------------------------------------------------------------------------------
# make4.m's discrete rule (make4) against the tasks' rule (make4_rounded_together)
# ------------------------------------------------------------------------------------------------------


def test_make4_gives_make4m_durations_for_the_default_move() -> None:
    """make4.m (the published MATLAB implementation, run under GNU Octave) gives the default wafer move at
    Ts = 0.4 ms the durations t/Ts = [5, 8, 57, 357]."""
    m = default_move()
    Ts = 4e-4
    t, d_used = make4(m.p, m.v, m.a, m.j, m.d, Ts=Ts)
    np.testing.assert_array_equal(np.round(t / Ts), [5, 8, 57, 357])
    np.testing.assert_allclose(t / Ts, np.round(t / Ts), atol=1e-9)
    assert closed_forms(t, d_used)[3] == pytest.approx(m.p, rel=1e-12)
    t_tasks, _ = make4_rounded_together(m.p, m.v, m.a, m.j, m.d, Ts=Ts)
    assert round(WEIGHTS @ t / Ts) == 543 and round(WEIGHTS @ t_tasks / Ts) == 546


#: Bounds (p, v, a, j, d), Ts and make4.m's durations in samples (run under GNU Octave), where a rule that
#: takes the tightest bound of each duration before rounding up gives other durations: make4.m rounds the
#: distance-bound duration up first and checks the later bounds with the snap that rounding lowered.
MAKE4M_SEQUENTIAL_CASES = [
    ((0.014212072225106944, 0.06164197827534315, 2.7359268649897914, 132.8893865947385, 916927.441952399),
     1e-3, [1, 21, 0, 185]),
    ((0.012238667432952002, 0.06548385821226771, 0.3470266603919281, 324.9101372205868, 435064.24561495514),
     4e-4, [3, 0, 461, 0]),
    ((0.0013083757689812637, 0.14868965817045626, 3.2931662633802965, 1850.1914782978338, 90384.67718579815),
     1e-3, [7, 1, 0, 0]),
]


@pytest.mark.parametrize(("bounds", "Ts", "samples"), MAKE4M_SEQUENTIAL_CASES)
def test_make4_checks_the_later_bounds_after_rounding_as_make4m_does(bounds, Ts, samples) -> None:
    t, d_used = make4(*bounds, Ts=Ts)
    np.testing.assert_array_equal(np.round(t / Ts), samples)
    assert closed_forms(t, d_used)[3] == pytest.approx(bounds[0], rel=1e-12)
    jerk, acc, vel, _ = closed_forms(t, d_used)
    assert jerk <= bounds[3] * (1 + 1e-12) and acc <= bounds[2] * (1 + 1e-12) and vel <= bounds[1] * (1 + 1e-12)


@pytest.mark.parametrize("Ts", [1e-3, 1 / 2500, 1e-4])
@pytest.mark.parametrize("bounds", BOUND_SETS + [HAND])
def test_make4_discrete_rule_respects_every_bound_and_is_not_longer(bounds, Ts) -> None:
    p, v, a, j, d = bounds
    t, d_used = make4(*bounds, Ts=Ts)
    np.testing.assert_allclose(t / Ts, np.round(t / Ts), rtol=0, atol=1e-9)
    assert t[0] > 0 and np.all(t >= 0) and 0 < d_used <= d
    jerk, acc, vel, dist = closed_forms(t, d_used)
    assert dist == pytest.approx(p, rel=1e-12)
    assert jerk <= j * (1 + 1e-12) and acc <= a * (1 + 1e-12) and vel <= v * (1 + 1e-12)
    t_tasks, _ = make4_rounded_together(*bounds, Ts=Ts)
    assert WEIGHTS @ t <= WEIGHTS @ t_tasks + 1e-9 * Ts  # the sequential rule is never longer here


def test_make4_does_not_add_a_sample_for_a_round_off_residue() -> None:
    """make4.m's bug: ceil(t/Ts) of a duration that is a whole number of samples up to 1e-19 s adds a
    sample. A distance-limited move whose t1 is exactly 3 samples keeps t1 = 3 samples."""
    for Ts in (1e-3, 4e-4, 1e-4):
        t1 = 3 * Ts
        t, d_used = make4(8.0 * 1e3 * t1**4, 1e9, 1e9, 1e9, 1e3, Ts=Ts)
        assert round(t[0] / Ts) == 3 and np.all(t[1:] == 0)
        assert d_used == pytest.approx(1e3, rel=1e-9)
    t, d_used = make4(*HAND, Ts=1e-3)  # continuous durations already on the grid
    np.testing.assert_allclose(t, [0.002, 0.023, 0.073, 0.073], rtol=1e-12)
    assert d_used == pytest.approx(HAND[4], rel=1e-12)


def test_continuous_make4_rules_agree() -> None:
    for bounds in BOUND_SETS:
        np.testing.assert_array_equal(make4(*bounds)[0], make4_rounded_together(*bounds)[0])


def test_tasks_keep_the_rounded_together_rule() -> None:
    """The built-in stages' default tasks (and every README figure) use make4_rounded_together."""
    m = default_move()
    Ts = 1 / 2500
    t, d = make4_rounded_together(m.p, m.v, m.a, m.j, m.d, Ts=Ts)
    np.testing.assert_array_equal(fourth_order_reference(m, Ts), fourth_order_reference(m, Ts, rule="rounded_together"))
    x = fourth_order_reference(m, Ts)
    assert x.size == 547 and x[-1] == m.p
    np.testing.assert_allclose(x[:-1], profile(t, d, Ts)["x"][:-1], rtol=0, atol=1e-15)
    assert fourth_order_reference(m, Ts, rule="make4").size == 544
    with pytest.raises(ValueError, match="rule"):
        fourth_order_reference(m, Ts, rule="ceil")
