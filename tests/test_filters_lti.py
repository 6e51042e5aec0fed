"""Tests of the pole-zero filters (ratff_gym.filters) and the LTI helpers (ratff_gym.lti)."""

from __future__ import annotations

import control as ct
import numpy as np
import pytest
from conftest import rel_err
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal

from ratff_gym import filters, lti, plants
from ratff_gym.filters import CHUNK, ZpkFilter, shift, sosfilt_flushed, zpk_from_roots


def _conj_pair(r, angle):
    return [r * np.exp(1j * angle), r * np.exp(-1j * angle)]


# (zeros, poles, gain, delay): order <= 3, real and complex roots, an unstable pole, FIR and all-pole.
ZPK_CASES = {
    "first_order": ([0.5], [0.9], 2.0, 0),
    "second_order_real": ([0.5, -0.8], [0.9, -0.3], -1.5, 0),
    "complex_pair_delay": (_conj_pair(0.7, 1.1), [*_conj_pair(0.8, 0.4), 0.1], 0.7, 3),
    "third_order_mixed": ([-0.2], [0.95, *_conj_pair(0.6, 2.0)], 3.0, 1),
    "unstable_pole": ([0.3, 0.4], [1.2], 0.5, 0),
    "fir_only": ([1.5, -2.0], [], 3.0, 2),
    "all_pole": ([], [*_conj_pair(0.9, 0.3), -0.5], 1.0, 0),
}


def _tf_coefficients(zeros, poles, gain):
    b = gain * np.real(np.poly(zeros)) if len(zeros) else np.array([gain])
    a = np.real(np.poly(poles)) if len(poles) else np.array([1.0])
    return b, a


@pytest.mark.parametrize("case", ZPK_CASES)
def test_zpk_filter_matches_lfilter(case):
    zeros, poles, gain, delay = ZPK_CASES[case]
    x = np.random.default_rng(0).standard_normal(400)
    b, a = _tf_coefficients(zeros, poles, gain)
    expected = signal.lfilter(b, a, x)
    expected = np.concatenate([np.zeros(delay), expected[: x.size - delay]])
    got = ZpkFilter(zeros, poles, gain, delay).apply(x)
    assert got.shape == x.shape
    assert rel_err(got, expected) < 1e-12


@pytest.mark.parametrize("case", ZPK_CASES)
def test_zpk_freqresp_matches_scipy_freqz(case):
    zeros, poles, gain, delay = ZPK_CASES[case]
    w = np.array([0.01, 0.3, 1.0, 2.0, 3.1])
    b, a = _tf_coefficients(zeros, poles, gain)
    _, h = signal.freqz(b, a, worN=w)
    got = ZpkFilter(zeros, poles, gain, delay).freqresp(np.exp(1j * w))
    np.testing.assert_allclose(got, h * np.exp(-1j * w * delay), rtol=1e-12)


@pytest.mark.parametrize("case", [c for c in ZPK_CASES if c != "unstable_pole"])
def test_zpk_apply_in_steady_state_is_its_freqresp(case):
    """A stable filter driven by a sinusoid settles to |H| cos(w n + arg H): apply and freqresp agree."""
    zeros, poles, gain, delay = ZPK_CASES[case]
    filt = ZpkFilter(zeros, poles, gain, delay)
    w = 0.37
    n = np.arange(3000)
    y = filt.apply(np.cos(w * n))
    h = complex(filt.freqresp(np.exp(1j * w)))
    steady = np.abs(h) * np.cos(w * n + np.angle(h))
    np.testing.assert_allclose(y[2000:], steady[2000:], atol=1e-10 * max(1.0, abs(h)))


def test_delay_shifts_the_undelayed_output_and_adds_in_series():
    x = np.random.default_rng(1).standard_normal(200)
    base = ZpkFilter([0.5], [0.9, 0.2], 1.3)
    delayed = ZpkFilter([0.5], [0.9, 0.2], 1.3, 4)
    y = delayed.apply(x)
    np.testing.assert_array_equal(y[:4], 0.0)
    np.testing.assert_array_equal(y[4:], base.apply(x)[:-4])
    # series connection: delays add, and the product equals applying one after the other
    other = ZpkFilter([-0.4], [0.7], 2.0, 3)
    series = delayed * other
    assert series.delay == 7 and series.order == 3
    assert rel_err(series.apply(x), other.apply(delayed.apply(x))) < 1e-12
    z = np.exp(1j * np.array([0.2, 1.4]))
    np.testing.assert_allclose(series.freqresp(z), delayed.freqresp(z) * other.freqresp(z), rtol=1e-12)


def test_delay_must_be_an_integer():
    with pytest.raises(ValueError, match="integer"):
        ZpkFilter([0.5], [0.9], 1.0, 1.5)


def test_shift_advance_holds_or_zero_fills_the_end():
    x = np.arange(1.0, 7.0)
    np.testing.assert_array_equal(shift(x, -2), [3, 4, 5, 6, 0, 0])
    np.testing.assert_array_equal(shift(x, -2, hold_end=True), [3, 4, 5, 6, 6, 6])
    np.testing.assert_array_equal(shift(x, 2), [0, 0, 1, 2, 3, 4])
    np.testing.assert_array_equal(shift(x, 10), np.zeros(6))


def test_unpaired_complex_roots_are_refused():
    with pytest.raises(ValueError, match="conjugation"):
        ZpkFilter([], [0.5 + 0.3j], 1.0)
    with pytest.raises(ValueError, match="non-finite"):
        ZpkFilter([], [np.nan], 1.0)
    with pytest.raises(ValueError, match="gain"):
        ZpkFilter([], [0.5], np.inf)


def test_nearly_conjugate_pairs_with_equal_real_parts_are_accepted():
    # Each pair is conjugate to 1e-15 (well inside the documented rtol=1e-8), but the real parts of the two
    # pairs tie up to rounding, so sorting the upper and the mirrored lower roots orders them differently.
    poles = [0.5 + 0.3j, 0.5 + 1e-15 - 0.3j, 0.5 + 1e-15 + 0.6j, 0.5 - 0.6j]
    filt = ZpkFilter([], poles, 1.0)
    def by_imag(x):
        x = np.asarray(x, dtype=complex)
        return x[np.argsort(x.imag)]

    np.testing.assert_allclose(by_imag(filt.poles), by_imag(poles), atol=1e-14)


# ---------------------------------------------------------------------- root order does not matter
#: Points on the unit circle where the responses are compared (0 < w < pi rad/sample).
_W_TEST = np.exp(1j * np.array([0.01, 0.2, 0.7, 1.3, 2.2, 3.1]))
_X_TEST = np.random.default_rng(7).standard_normal(300)


def _root_set(data: st.DataObject, label: str) -> list[complex]:
    """A conjugate-closed root set inside |z| < 0.95: real roots (some with a 1e-14 imaginary round-off)
    and complex pairs (some only nearly conjugate: the lower root off by ~1e-12 relative), listed
    pair-by-pair side by side."""
    roots: list[complex] = []
    for _ in range(data.draw(st.integers(0, 2), label=f"{label}: real roots")):
        x = data.draw(st.floats(-0.95, 0.95), label=f"{label}: real root")
        fuzz = data.draw(st.sampled_from([0.0, 1e-14, -1e-14]), label=f"{label}: imaginary round-off")
        roots.append(complex(x, fuzz * max(1.0, abs(x))))
    for _ in range(data.draw(st.integers(1, 3), label=f"{label}: complex pairs")):
        radius = data.draw(st.floats(0.1, 0.95), label=f"{label}: radius")
        angle = data.draw(st.floats(0.05, np.pi - 0.05), label=f"{label}: angle")
        upper = radius * np.exp(1j * angle)
        off = data.draw(st.sampled_from([0.0, 1e-12, -1e-12, 1e-12j]), label=f"{label}: conjugate mismatch")
        roots += [upper, np.conj(upper) * (1.0 + off)]
    return roots


def _assert_same_filter(got: ZpkFilter, ref: ZpkFilter) -> None:
    np.testing.assert_allclose(got.freqresp(_W_TEST), ref.freqresp(_W_TEST), rtol=1e-10, atol=0)
    assert rel_err(got.apply(_X_TEST), ref.apply(_X_TEST)) < 1e-10


@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_any_order_of_a_conjugate_closed_root_set_gives_the_same_filter(data):
    """Conjugates are paired by distance, not by position: permuting the zeros and the poles (a user may
    list them in any order, e.g. sorted by magnitude) changes neither the response nor the output."""
    zeros, poles = _root_set(data, "zeros"), _root_set(data, "poles")
    ref = ZpkFilter(zeros, poles, 1.7, 1)
    shuffled_zeros = data.draw(st.permutations(zeros), label="zero order")
    shuffled_poles = data.draw(st.permutations(poles), label="pole order")
    _assert_same_filter(ZpkFilter(shuffled_zeros, shuffled_poles, 1.7, 1), ref)
    _assert_same_filter(ZpkFilter([], shuffled_poles, 1.7), ZpkFilter([], poles, 1.7))  # the all-pole path


@pytest.mark.parametrize("mismatch", [0.0, 1e-12, -3e-12j], ids=["exact", "nearly-1e-12", "nearly-3e-12j"])
def test_mirrored_root_order_gives_the_same_filter(mismatch):
    """[a, b, conj(b), conj(a)]: the order np.roots-like tools and hand-written lists produce."""
    def orders(a, b):
        side_by_side = [a, np.conj(a) * (1 + mismatch), b, np.conj(b) * (1 + mismatch)]
        mirrored = [a, b, np.conj(b) * (1 + mismatch), np.conj(a) * (1 + mismatch)]
        return side_by_side, mirrored

    zeros, zeros_mirrored = orders(0.9 * np.exp(0.5j), 0.3 * np.exp(2.5j))
    poles, poles_mirrored = orders(0.8 * np.exp(0.3j), 0.6 * np.exp(1.9j))
    _assert_same_filter(ZpkFilter(zeros_mirrored, poles_mirrored, 0.4, 2), ZpkFilter(zeros, poles, 0.4, 2))
    _assert_same_filter(ZpkFilter([], poles_mirrored, 0.4), ZpkFilter([], poles, 0.4))


def test_sosfilt_flushed_equals_sosfilt_on_a_long_signal_with_a_zero_tail():
    rng = np.random.default_rng(2)
    n = 6 * CHUNK + 123
    x = np.zeros((2, n))
    x[:, :3000] = rng.standard_normal((2, 3000))
    sos = ZpkFilter([0.5, -0.9], [*_conj_pair(0.9, 0.3), 0.7], 1.0).sos
    plain = signal.sosfilt(sos, x, axis=-1)
    tiny = np.finfo(float).tiny
    # precondition: without flushing the decaying tail does go subnormal
    assert np.any((plain != 0) & (np.abs(plain) < tiny))
    flushed = sosfilt_flushed(sos, x)
    assert flushed.shape == x.shape
    assert rel_err(flushed, plain) < 1e-12
    assert not np.any((flushed != 0) & (np.abs(flushed) < tiny))
    # a signal active across every chunk boundary: the state is carried over between chunks
    busy = rng.standard_normal(n)
    assert rel_err(sosfilt_flushed(sos, busy), signal.sosfilt(sos, busy)) < 1e-12
    # short signals take the unchunked path and are identical
    np.testing.assert_array_equal(sosfilt_flushed(sos, x[:, :500]), plain[:, :500])


def test_flush_threshold_is_far_below_physical_signals():
    assert filters.FLUSH_THRESHOLD < 1e-100


def _with_similarity(sys: ct.StateSpace, seed: int = 3) -> ct.StateSpace:
    """The same system in a random state basis (zeros are invariant, the matrices are not trivial)."""
    n = sys.nstates
    T = np.random.default_rng(seed).standard_normal((n, n)) + 3 * np.eye(n)
    Ti = np.linalg.inv(T)
    return ct.ss(T @ sys.A @ Ti, T @ sys.B, sys.C @ Ti, sys.D, sys.dt)


@pytest.mark.parametrize(
    ("zeros", "poles", "gain", "dt"),
    [
        ([0.5, -0.3], [0.9, 0.2, -0.1], 2.0, 1e-3),  # strictly proper, discrete
        ([0.5, -0.2], [0.9, 0.1], 1.5, 1e-3),  # biproper (D != 0)
        (_conj_pair(0.8, 0.7), [0.95, *_conj_pair(0.5, 0.2), 0.3], 1.0, 1e-3),  # complex zero pair
        ([2.5], [0.4, 0.6], -1.0, 1e-3),  # zero outside the unit circle
        ([-3.0, 40.0], [-1.0, -2.0, -5.0, -7.0], 10.0, 0),  # continuous, right-half-plane zero
    ],
)
def test_transmission_zeros_recovers_known_zeros(zeros, poles, gain, dt):
    sys = _with_similarity(ct.ss(ct.tf(gain * np.real(np.poly(zeros)), np.real(np.poly(poles)), dt)))
    got = lti.transmission_zeros(sys)
    assert got.size == len(zeros)
    np.testing.assert_allclose(np.sort_complex(got), np.sort_complex(np.array(zeros, dtype=complex)), rtol=1e-8)


@pytest.mark.parametrize("sensor", [0.0, 1.3])
def test_transmission_zeros_of_the_two_mass_plant(sensor):
    """y/F of the two-mass plant has numerator (1 - sensor) m2 s^2 + c s + k (stiff, badly scaled system)."""
    tm = plants.TwoMass(plants.WAFER.m1, plants.WAFER.m2, plants.WAFER.k, plants.WAFER.c, sensor)
    expected = np.roots([(1 - sensor) * tm.m2, tm.c, tm.k])
    got = lti.transmission_zeros(tm.plant())
    np.testing.assert_allclose(np.sort_complex(got), np.sort_complex(expected), rtol=1e-8)


def test_zpk_of_reproduces_the_state_space_response():
    Pd, poles = lti.discretize(plants.WAFER.plant(), plants.WAFER_TS, "plant")
    filt = lti.zpk_of(Pd, poles)
    for w in (0.01, 0.3, 0.8, 2.9):
        z = np.exp(1j * w)
        ref = complex(ct.evalfr(Pd, z))
        assert abs(complex(filt.freqresp(z)) - ref) < 1e-8 * abs(ref)
        assert abs(lti.evalfr(Pd, z) - ref) < 1e-10 * abs(ref)


def test_zpk_from_roots_refuses_inaccurate_roots():
    # the response of a filter with a pole at 0.5 cannot be reproduced by a pole at 0.6 and a real gain
    ref = ZpkFilter([], [0.5], 1.0, 1)
    with pytest.raises(ValueError, match="inaccurate"):
        zpk_from_roots([], [0.6 + 0.0j], np.exp(0.37j), complex(ref.freqresp(np.exp(0.37j))))


def test_discretize_continuous_plant_matches_zoh_sampling():
    Ts = plants.WAFER_TS
    P = plants.WAFER.plant()
    Pd, poles = lti.discretize(P, Ts, "plant")
    assert lti.sample_time_of(Pd) == Ts
    # equal to exp(Ts * eig(A)) up to the rigid-body eigenvalues, which LAPACK returns as +-1e-5 rad/s
    np.testing.assert_allclose(np.sort_complex(poles), np.sort_complex(np.exp(Ts * np.linalg.eigvals(P.A))),
                               rtol=0, atol=1e-8)
    ref = ct.sample_system(P, Ts, method="zoh")
    np.testing.assert_allclose(np.sort_complex(poles), np.sort_complex(np.linalg.eigvals(ref.A)), atol=1e-7)
    for w in (0.01, 1.0):
        z = np.exp(1j * w)
        expected = complex(ct.evalfr(ref, z))
        assert abs(lti.evalfr(Pd, z) - expected) < 1e-10 * abs(expected)


@pytest.mark.parametrize("stage", ["wafer", "bolder"])
def test_discretize_keeps_the_rigid_body_poles_exactly_at_one(stage_systems, stage):
    P, _, Ts = stage_systems[stage]
    _, poles = lti.discretize(P, Ts, "plant")
    assert np.sum(np.abs(poles - 1.0) < 1e-12) == 2  # the double integrator (module doc: "exactly at z = 1")
    assert np.all(np.abs(poles) <= 1.0)  # a passive mechanical plant has no pole outside the unit circle


def test_discretize_accepts_a_discrete_system_at_the_same_or_unspecified_ts():
    Ts = 1e-3
    for dt in (Ts, True):
        sysd, poles = lti.discretize(ct.tf([1.0, -0.5], [1.0, -0.9, 0.2], dt), Ts, "controller")
        assert sysd.dt == Ts
        np.testing.assert_allclose(np.sort(poles.real), [0.4, 0.5])


@pytest.mark.parametrize(
    ("sys", "match"),
    [
        (ct.ss(-np.eye(2), np.eye(2), np.eye(2), np.zeros((2, 2))), "SISO"),
        (ct.tf([1.0, 0.0, 0.0], [1.0, 1.0]), "improper"),
        (ct.tf([1.0, 0.0, 0.0], [1.0, 0.5], 1e-3), "improper"),
        (ct.tf([1.0], [1.0, -0.5], 2e-3), "mismatch"),
        (ct.ss([[np.nan]], [[1.0]], [[1.0]], [[0.0]]), "non-finite"),
        (ct.ss([[-1.0]], [[np.inf]], [[1.0]], [[0.0]]), "non-finite"),
        (ct.ss([[-1.0]], [[1.0]], [[1.0]], [[np.nan]]), "non-finite"),
        ("not a system", "LTI"),
    ],
    ids=["mimo", "improper", "improper_discrete", "ts_mismatch", "nan_A", "inf_B", "nan_D", "not_lti"],
)
def test_discretize_refuses(sys, match):
    with pytest.raises(ValueError, match=match) as info:
        lti.discretize(sys, 1e-3, "plant")
    assert "plant" in str(info.value)  # the message names the offending system


def test_discretize_ts_mismatch_message_names_both_sample_times():
    with pytest.raises(ValueError, match="mismatch") as info:
        lti.discretize(ct.tf([1.0], [1.0, -0.5], 2e-3), 1e-3, "controller")
    msg = str(info.value)
    assert "controller" in msg and "0.002" in msg and "0.001" in msg


@pytest.mark.parametrize("Ts", [0.0, -1e-3, np.nan, np.inf])
def test_discretize_refuses_a_bad_sample_time(Ts):
    with pytest.raises(ValueError, match="Ts"):
        lti.discretize(ct.tf([1.0], [1.0, 1.0]), Ts, "plant")


@pytest.mark.filterwarnings("ignore")
def test_discretize_refuses_a_transfer_function_with_non_finite_coefficients():
    with pytest.raises(ValueError, match="non-finite"), np.errstate(all="ignore"):
        lti.discretize(ct.tf([1.0], [np.inf, 1.0]), 1e-3, "plant")


def test_apply_at_rest_starts_in_the_steady_state_of_the_first_sample():
    filt = ZpkFilter([0.5, -0.2], [0.9, *_conj_pair(0.6, 0.8)], 2.0, 2)
    dc = complex(filt.freqresp(1.0)).real
    np.testing.assert_allclose(filt.apply(np.full(60, 3.0), at_rest=True), 3.0 * dc, rtol=1e-12)
    X = np.stack([np.full(40, 1.0), np.full(40, -2.0)])
    np.testing.assert_allclose(filt.apply(X, at_rest=True), np.array([[1.0], [-2.0]]) * dc * np.ones(40),
                               rtol=1e-12)
    # linearity: at rest at x[0] = the zero-state response to x - x[0] plus the steady state of x[0]
    x = 1.5 + np.random.default_rng(5).standard_normal(300)
    expected = filt.apply(x - x[0]) + x[0] * dc
    assert rel_err(filt.apply(x, at_rest=True), expected) < 1e-12
    np.testing.assert_array_equal(filt.apply(x), filt.apply(x, at_rest=False))


def test_standard_form_has_the_same_response():
    filt = ZpkFilter([0.5], [0.9, -0.3, 0.2], 2.0, 1)
    zeros, poles, gain = lti.standard_form(filt)
    # 2 z^-1 (1 - 0.5 z^-1) / prod(1 - p z^-1) = 2 z (z - 0.5) / prod(z - p): relative degree = delay = 1
    assert poles.size == 3 and zeros.size == 2 and np.sum(zeros == 0) == 1
    z = np.exp(1j * np.array([0.2, 1.7]))
    ref = gain * np.prod(z[:, None] - zeros, axis=1) / np.prod(z[:, None] - poles, axis=1)
    np.testing.assert_allclose(filt.freqresp(z), ref, rtol=1e-13)


def test_ss_from_roots_is_a_minimal_realisation_with_these_roots():
    zeros = np.array([0.5, *_conj_pair(0.4, 0.9)])
    poles = np.array([0.9, 0.1, *_conj_pair(0.7, 1.0)])
    sys = lti.ss_from_roots(zeros, poles, 2.0)
    assert sys.nstates == poles.size
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(sys.A)), np.sort_complex(poles), atol=1e-12)
    np.testing.assert_allclose(np.sort_complex(lti.transmission_zeros(sys)), np.sort_complex(zeros), atol=1e-9)
    for z in np.exp(1j * np.array([0.1, 2.0])):
        expected = 2.0 * np.prod(z - zeros) / np.prod(z - poles)
        assert abs(lti.evalfr(sys, z) - expected) < 1e-12 * abs(expected)
    with pytest.raises(ValueError, match="improper"):
        lti.ss_from_roots(_conj_pair(0.4, 0.9), [0.5], 1.0)


@pytest.mark.parametrize(
    ("first", "second"),
    [
        (ZpkFilter([0.5], [0.9, -0.3], 2.0, 1), ZpkFilter([-0.2, 0.4], [0.7, 0.1], -1.0)),
        (ZpkFilter([0.5], [0.9, -0.3], 2.0, 1), ZpkFilter([0.5], _conj_pair(0.9, 0.3), 2.0, 3)),
        (ZpkFilter([], [0.95], 1.0, 2), ZpkFilter([0.3], [0.95], 0.5)),  # a shared pole
    ],
    ids=["real", "complex", "shared_pole"],
)
def test_add_filters_is_the_parallel_connection(first, second):
    total = lti.add_filters(first, second)
    x = np.random.default_rng(6).standard_normal(300)
    assert rel_err(total.apply(x), first.apply(x) + second.apply(x)) < 1e-10
    z = np.exp(1j * np.array([0.05, 0.9, 2.8]))
    np.testing.assert_allclose(total.freqresp(z), first.freqresp(z) + second.freqresp(z), rtol=1e-9)
    zero = ZpkFilter([], [], 0.0)
    assert lti.add_filters(first, zero) is first and lti.add_filters(zero, second) is second


def test_all_pole_filter_matches_lfilter():
    """The fast all-pole section builder (used for B^-1 in every trial) against lfilter."""
    poles = np.array([0.9 * np.exp(0.4j), 0.9 * np.exp(-0.4j), 0.5, -0.3, 0.7])
    x = np.random.default_rng(3).standard_normal(400)
    den = np.real(np.poly(poles))
    expected = signal.lfilter([2.5], den, x)
    np.testing.assert_allclose(ZpkFilter([], poles, 2.5).apply(x), expected, rtol=1e-10, atol=1e-12)


def test_flush_to_zero_leaves_results_and_fpu_state_unchanged():
    """The subnormal remedy: results equal plain sosfilt where no subnormal arises, and the FPU
    environment is restored after the block."""
    from ratff_gym import fpu

    sos = signal.butter(6, 0.2, output="sos")
    x = np.zeros(30_000)
    x[:50] = np.random.default_rng(0).standard_normal(50)
    ref = signal.sosfilt(sos, x)
    out = sosfilt_flushed(sos, x)
    big = np.abs(ref) > 1e-290
    np.testing.assert_allclose(out[big], ref[big], rtol=1e-12, atol=0)
    assert np.all(np.abs(out[~big]) <= 1e-290)
    with fpu.flush_denormals():
        pass
    assert np.float64(1e-310) * 1.0 != 0.0  # subnormals are back to normal behaviour outside the block


def test_add_filters_gives_the_same_sum_with_its_responses_kept():
    """The responses ``add_filters`` keeps with a filter (the controller, added to every theta's C_ff)
    change nothing: a second sum with the same filter object equals the first, to the bit, and equals the
    sum built from fresh copies of both filters."""
    first = ZpkFilter([0.5, 0.2], [0.9, -0.3, 0.99], 2.0, 1)
    second = ZpkFilter([-0.2, 0.4], [0.7, 0.1], -1.0)
    once = lti.add_filters(first, second)
    assert first._plan.get("responses")  # kept for the next sum
    again = lti.add_filters(first, second)
    fresh = lti.add_filters(ZpkFilter(first.zeros, first.poles, first.gain, first.delay),
                            ZpkFilter(second.zeros, second.poles, second.gain, second.delay))
    for other in (again, fresh):
        assert np.array_equal(other.zeros, once.zeros) and np.array_equal(other.poles, once.poles)
        assert other.gain == once.gain and other.delay == once.delay


def test_realisation_blocks_take_numpys_polynomial_coefficients():
    """``ss_from_roots``'s block polynomials (``lti._monic``) are ``np.real(np.poly(roots))`` to the bit for
    the blocks it forms (a conjugate pair, two real roots, one root, none), so the realisation is too."""
    rng = np.random.default_rng(12)
    for _ in range(3000):
        scale = 10 ** rng.uniform(-4, 4)
        z = complex(*rng.standard_normal(2)) * scale
        for roots in ([z, np.conj(z)], [float(v) for v in rng.standard_normal(2) * scale], [float(z.real)], []):
            expected = np.real(np.poly(roots)) if roots else np.array([1.0])
            got = lti._monic(roots)
            assert np.array_equal(got, expected) and np.array_equal(np.signbit(got), np.signbit(expected))
    zeros = np.concatenate([_conj_pair(0.4, 0.9), [0.3, -0.5]])
    poles = np.concatenate([_conj_pair(0.7, 0.2), _conj_pair(0.95, 0.05), [0.1, 0.6]])
    sys = lti.ss_from_roots(zeros, poles, 2.0)
    original = lti._monic
    try:
        lti._monic = lambda roots: np.real(np.poly(roots)) if len(roots) else np.array([1.0])
        reference = lti.ss_from_roots(zeros, poles, 2.0)
    finally:
        lti._monic = original
    for name in "ABCD":
        assert np.array_equal(getattr(sys, name), getattr(reference, name))
