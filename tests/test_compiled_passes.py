"""The compiled passes of the IV update give the numbers of the scipy / numpy paths to the bit: the
two-sided filter (``filters.two_sided_apply``) against ``NoncausalFilter.apply``, the one-pass
derivatives against repeated ``basis.differentiate``, and the IV learner's update with every compiled
pass on against the same update with them off (``RATFF_GYM_KERNEL=0``)."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from learners import IVFeedforward
from ratff_gym import FlexibleStageEnv, Polynomial, Rational, basis, filters, plants
from ratff_gym.filters import two_sided_apply
from ratff_gym.inversion import NoncausalFilter
from ratff_gym.references import default_move, fourth_order_reference


def _roots(count: int, low: float, high: float, rng: np.random.Generator) -> np.ndarray:
    """``count`` or ``count + 1`` conjugate-closed roots with moduli in [low, high)."""
    out: list[complex] = []
    while len(out) < count:
        r = rng.uniform(low, high)
        if rng.random() < 0.5:
            angle = rng.uniform(0.0, np.pi)
            out += [r * np.exp(1j * angle), r * np.exp(-1j * angle)]
        else:
            out.append(complex(r * rng.choice([-1.0, 1.0])))
    return np.array(out, dtype=complex)


def _compiled(filt: NoncausalFilter, x: np.ndarray, hold_end: bool) -> np.ndarray:
    out = two_sided_apply(filt.causal, filt.anticausal, filt.delay, filt.extension(x.shape[-1])[0], x, hold_end)
    assert out is not None, "the compiled path did not run (no flush-to-zero on this CPU?)"
    return out


def _scipy(filt: NoncausalFilter, x: np.ndarray, hold_end: bool = True) -> np.ndarray:
    """The reference timeline of ``NoncausalFilter.apply_reference`` with scipy's sosfilt in every pass."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("RATFF_GYM_KERNEL", "0")
        return filt.apply(x, hold_end=hold_end)


@pytest.mark.parametrize("seed", range(40))
def test_two_sided_pass_equals_noncausal_apply_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    zeros = _roots(int(rng.integers(0, 5)), 0.1, 1.6, rng)
    poles = np.concatenate([_roots(int(rng.integers(0, 4)), 0.1, 0.99, rng),
                            _roots(int(rng.integers(0, 3)), 1.002, 3.0, rng)])
    filt = NoncausalFilter(zeros, poles, rng.uniform(0.5, 2.0), int(rng.integers(-4, 5)))
    n = int(rng.choice([1, 2, 3, 7, 300, 5000]))
    shape = (n,) if seed % 2 else (int(rng.choice([2, 5, 15])), n)
    x = np.cumsum(rng.standard_normal(shape), axis=-1)
    for hold_end in (True, False):
        expected = _scipy(filt, x, hold_end)
        got = _compiled(filt, x, hold_end)
        assert got.shape == expected.shape and got.flags.c_contiguous
        np.testing.assert_array_equal(filt.apply(x, hold_end=hold_end), expected)
        np.testing.assert_array_equal(got, expected)


def test_two_sided_pass_on_the_learner_filters():
    """C^-1 with a pole of its anticausal part near the circle (a long continuation before the window)."""
    filt = NoncausalFilter(np.array([0.9, 0.5 + 0.3j, 0.5 - 0.3j, 1.3]),
                           np.array([0.99, 0.8 + 0.1j, 0.8 - 0.1j, 1.001, 1.5]), 2.0, -2)
    assert filt.extension(20_000)[0] > 20_000
    x = np.cumsum(np.random.default_rng(3).standard_normal((15, 20_000)), axis=-1)
    np.testing.assert_array_equal(_compiled(filt, x, True), _scipy(filt, x))
    np.testing.assert_array_equal(_compiled(filt, x[0], True), _scipy(filt, x[0]))


def test_two_sided_pass_is_off_with_the_kernel_switch(monkeypatch):
    filt = NoncausalFilter(np.zeros(0), np.array([0.5, 2.0]), 1.0)
    monkeypatch.setenv("RATFF_GYM_KERNEL", "0")
    assert two_sided_apply(filt.causal, filt.anticausal, 0, 10, np.ones(50)) is None


@pytest.mark.parametrize("make", [lambda: Rational(), lambda: Polynomial(),
                                  lambda: Rational(numerator=[0, 2, 3], denominator=[1, 4], tau=1.0)])
def test_compiled_derivatives_equal_repeated_differences(make, monkeypatch):
    b = make().bind(plants.WAFER_TS)
    rng = np.random.default_rng(0)
    x = np.cumsum(rng.standard_normal(basis.COMPILED_DERIVATIVE_SAMPLES + 17)) * 1e-3
    x[3], x[9] = -0.0, np.nan
    powers = [p for p in (b.numerator, b.denominator, (0,), (3, 1, 2)) if p]
    compiled = [(b._derivatives(x, p), b.derivative_rows(x, p)) for p in powers]
    monkeypatch.setattr(basis, "COMPILED_DERIVATIVE_SAMPLES", 10**12)
    for p, (columns, rows) in zip(powers, compiled, strict=True):
        np.testing.assert_array_equal(columns, b._derivatives(x, p))
        np.testing.assert_array_equal(rows, b.derivative_rows(x, p))
        assert columns.flags.c_contiguous and rows.flags.c_contiguous


@pytest.mark.parametrize("kind", ["rational", "polynomial"])
def test_iv_update_with_compiled_passes_equals_the_scipy_path(kind, monkeypatch):
    """Two updates (the second with the step check) on N = 6000: the same thetas with the compiled
    passes on and off."""
    x = fourth_order_reference(default_move(), plants.WAFER_TS, pre=500)
    r = np.concatenate([x, np.full(6000 - x.size, x[-1])])
    env = FlexibleStageEnv(reference=r, basis=Rational() if kind == "rational" else Polynomial(), noise_std=1e-8)
    learner = IVFeedforward.for_env(env)
    obs, _ = env.reset(seed=0)
    obs, reward, _, _, info = env.step(learner.act(obs))
    learner.observe(obs, reward, True, False, info)
    obs, reward, _, _, info = env.step(learner.act(obs))
    thetas = []
    for switch in ("1", "0"):
        monkeypatch.setenv("RATFF_GYM_KERNEL", switch)
        fresh = copy.deepcopy(learner)
        fresh.observe(obs, reward, True, False, info)
        thetas.append((fresh.theta.copy(), fresh.last_update["estimate"]))
    assert fresh.last_update["iterations"] >= 2
    np.testing.assert_array_equal(thetas[0][0], thetas[1][0])
    np.testing.assert_array_equal(thetas[0][1], thetas[1][1])  # Procedure 2's theta, before the step check


def _random_zpk(rng: np.random.Generator):
    zeros = _roots(int(rng.integers(0, 12)), 0.05, 2.5, rng)
    poles = _roots(int(rng.integers(1, 12)), 0.05, 0.999, rng)
    return zeros, poles, float(rng.uniform(0.1, 10.0)), int(rng.integers(-3, 4))


@pytest.mark.parametrize("seed", range(6))
def test_blocked_frequency_response_equals_one_block_bit_for_bit(seed, monkeypatch):
    """``zpk_response`` in blocks of points gives every point the numbers of one evaluation of them all."""
    rng = np.random.default_rng(seed)
    zeros, poles, gain, delay = _random_zpk(rng)
    m = int(rng.choice([filters.RESPONSE_BLOCK - 1, filters.RESPONSE_BLOCK + 1, 3 * filters.RESPONSE_BLOCK + 17]))
    z = np.exp(2j * np.pi * np.arange(m) / m)
    blocked = filters.zpk_response(zeros, poles, gain, delay, z)
    monkeypatch.setattr(filters, "RESPONSE_BLOCK", 10**9)
    whole = filters.zpk_response(zeros, poles, gain, delay, z)
    assert np.array_equal(blocked.view(float), whole.view(float))


@pytest.mark.parametrize("seed", range(6))
def test_compiled_power_response_equals_the_squared_response(seed):
    """``zpk_power_response`` (one compiled pass) against |``zpk_response``|^2, to rounding, on grids as the
    IV step check uses them (off the unit circle too)."""
    rng = np.random.default_rng(seed)
    zeros, poles, gain, delay = _random_zpk(rng)
    m = 1 << 15
    z = np.exp(2j * np.pi * np.arange(m) / m) * (1.0 if seed % 2 else 1.05)
    got = filters.zpk_power_response(zeros, poles, gain, delay, z)
    expected = np.abs(filters.zpk_response(zeros, poles, gain, delay, z)) ** 2
    assert got.shape == expected.shape and got.dtype == float
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=0)
    assert filters.zpk_power_response(zeros, poles, gain, delay, z[:10]).shape == (10,)  # short: numpy


@pytest.mark.parametrize("make", [lambda: Rational(), lambda: Polynomial(),
                                  lambda: Rational(numerator=[0, 2, 3], denominator=[1, 4], tau=1.0)])
@pytest.mark.parametrize("n", [basis.COMPILED_DERIVATIVE_SAMPLES + 17, 300])  # the compiled pass, numpy's
def test_derivatives_into_equal_columns_and_rows(make, n):
    """``derivatives_into`` (one pass writing columns and rows, rows negated or not) gives the numbers of
    ``_derivatives``, ``derivative_rows`` and ``numpy.negative`` of them."""
    b = make().bind(plants.WAFER_TS)
    rng = np.random.default_rng(1)
    x = np.cumsum(rng.standard_normal(n)) * 1e-3
    x[3] = -0.0
    for p in [p for p in (b.numerator, b.denominator, (3, 1, 2)) if p]:
        for negate in (False, True):
            columns, rows = np.full((n, len(p)), np.nan), np.full((len(p), n), np.nan)
            b.derivatives_into(x, p, columns=columns, rows=rows, negate_rows=negate)
            np.testing.assert_array_equal(columns, b._derivatives(x, p))
            expected = np.negative(b.derivative_rows(x, p)) if negate else b.derivative_rows(x, p)
            assert np.array_equal(np.signbit(rows), np.signbit(expected))  # -0.0 stays -0.0
            np.testing.assert_array_equal(rows, expected)
        only_rows = np.empty((len(p), n))
        b.derivatives_into(x, p, rows=only_rows)
        np.testing.assert_array_equal(only_rows, b.derivative_rows(x, p))
    with pytest.raises(ValueError, match="rows must be a float64 array of shape"):
        b.derivatives_into(x, b.numerator, rows=np.empty((len(b.numerator), n + 1)))
    with pytest.raises(ValueError, match="x must be one signal"):
        b.derivatives_into(np.ones((2, n)), b.numerator, rows=np.empty((len(b.numerator), n)))


@pytest.mark.parametrize("m", [1, 7, 1 << 15])
def test_unit_circle_grid_is_the_dft_points_and_their_reciprocals(m):
    """``unit_circle_grid`` keeps the numbers of the formulas it replaces, read-only, the same arrays on
    a second call; ``zpk_power_response`` with the kept reciprocals equals it without them."""
    z, zinv = filters.unit_circle_grid(m)
    assert np.array_equal(z.view(float), np.exp(2j * np.pi * np.arange(m) / m).view(float))
    assert np.array_equal(zinv.view(float), (1.0 / np.exp(2j * np.pi * np.arange(m) / m)).view(float))
    assert not z.flags.writeable and not zinv.flags.writeable
    again = filters.unit_circle_grid(m)
    assert again[0] is z and again[1] is zinv
    zeros, poles, gain, delay = _random_zpk(np.random.default_rng(m))
    assert np.array_equal(filters.zpk_power_response(zeros, poles, gain, delay, z, zinv),
                          filters.zpk_power_response(zeros, poles, gain, delay, z))
    with pytest.raises(ValueError, match="zinv must have the shape of z"):
        filters.zpk_power_response(zeros, poles, gain, delay, np.ones(1 << 13, dtype=complex), zinv[:1])
    with pytest.raises(ValueError, match="m must be a positive integer"):
        filters.unit_circle_grid(0)


def test_column_scales_equal_numpys_norm():
    """``linalg._scales`` (squares summed by the same reduction) equals ``np.linalg.norm(X, axis=0)`` to the
    bit on the layouts the IV iteration passes (rows seen as columns, C and F order), zero columns as 1."""
    from learners.linalg import _scales

    rng = np.random.default_rng(2)
    rows = rng.standard_normal((15, 20011)) * np.logspace(-12, 12, 15)[:, None]
    rows[4] = 0.0
    for X in (rows[:7].T, rows[8:].T, np.ascontiguousarray(rows.T), rows[::2].T):
        expected = np.linalg.norm(X, axis=0)
        expected[expected == 0] = 1.0
        assert np.array_equal(_scales(X), expected)


def test_two_sided_apply_into_a_kept_buffer_gives_the_same_numbers():
    """``two_sided_apply(..., out=buffer)`` writes the numbers of a new array into the buffer (rows and one
    row, anti-stable poles or not) and refuses a buffer of another shape or one that overlaps x."""
    rng = np.random.default_rng(5)
    for poles in (np.array([0.5, 0.9, 1.3, 0.7 + 0.2j, 0.7 - 0.2j]), np.array([0.3, 0.95])):
        filt = NoncausalFilter(np.array([0.2, -0.4]), poles, 1.7, -1)
        for x in (rng.standard_normal((5, 3001)), rng.standard_normal(3001)):
            ext = filt.extension(x.shape[-1])[0]
            fresh = _compiled(filt, x, True)
            buffer = np.full(x.shape, np.nan)
            got = two_sided_apply(filt.causal, filt.anticausal, filt.delay, ext, x, True, out=buffer)
            assert got is buffer
            np.testing.assert_array_equal(buffer, fresh)
            with pytest.raises(ValueError, match="out must be a writeable C-contiguous float64 array"):
                two_sided_apply(filt.causal, filt.anticausal, filt.delay, ext, x, True, out=np.empty(x.size + 1))
            with pytest.raises(ValueError, match="apart from x"):
                two_sided_apply(filt.causal, filt.anticausal, filt.delay, ext, x, True, out=x)


def test_scaled_iv_with_a_workspace_gives_the_same_numbers():
    """``scaled_iv`` with its scaled copies written into a kept workspace equals the call without one, on
    the layouts the IV iteration passes (rows of one array seen as columns), also on a second call with
    other numbers (the workspace reused)."""
    from learners.linalg import scaled_iv

    rng = np.random.default_rng(6)
    work: dict = {}
    for _ in range(2):
        rows = rng.standard_normal((15, 20011)) * np.logspace(-9, 9, 15)[:, None]
        Z, X, y = rows[8:].T, rows[:7].T, rows[7]
        np.testing.assert_array_equal(scaled_iv(Z, X, y, workspace=work), scaled_iv(Z, X, y))
    assert {"Z", "X", "squares"} <= set(work) and work["Z"].flags.f_contiguous
    C = np.ascontiguousarray(rows[8:].T)  # another layout: a C-ordered buffer of its own
    np.testing.assert_array_equal(scaled_iv(C, X, y, workspace=work), scaled_iv(C, X, y))
