"""Tests of the feedforward bases (ratff_gym.basis): regressors, C_ff = B^-1 A, roots, validation."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import b_coefficients, rel_err, xi_power

from ratff_gym.basis import Polynomial, Rational, differentiate
from ratff_gym.inversion import UnitCircleRootError

Ts = 1e-3


def _pair(r, angle):
    return [r * np.exp(1j * angle), r * np.exp(-1j * angle)]


STABLE_POLES = np.array([0.9, *_pair(0.7, 0.5)])
MIXED_POLES = np.array([1.4, *_pair(0.6, 0.5)])  # one pole outside: stable inversion needed


def _bump(n=500, start=120, length=200) -> np.ndarray:
    """A smooth move: zero, then a sin^4 bump (C^3), then zero."""
    r = np.zeros(n)
    r[start : start + length] = np.sin(np.linspace(0, np.pi, length)) ** 4
    return r


def _theta(basis: Rational, poles) -> np.ndarray:
    """A numerator of moderate size and the denominator with the given poles (basis denominator 1..n)."""
    assert basis.denominator == tuple(range(1, len(poles) + 1))
    tau = basis.time_scale
    theta_a = np.array([(0.3 * tau) ** (p - 1) for p in basis.numerator])  # each term ~ tau^-1 after xi^p
    return np.concatenate([theta_a, b_coefficients(poles, tau)])


@pytest.mark.parametrize("tau", [None, 1.0, 0.01])
def test_rational_regressors_are_xi_powers(tau):
    basis = Rational(numerator=(0, 1, 3, 5), denominator=(2, 1, 4), tau=tau).bind(Ts)
    t = Ts if tau is None else tau
    assert basis.time_scale == t
    x = np.random.default_rng(0).standard_normal(60)
    R = basis.regressors(x)
    assert R.shape == (60, basis.n_params)
    for j, p in enumerate(basis.numerator + basis.denominator):
        assert rel_err(R[:, j], xi_power(x, p, t)) < 1e-13, (j, p)
    np.testing.assert_array_equal(R[:, : basis.n_a], basis.numerator_regressors(x))
    np.testing.assert_array_equal(R[:, basis.n_a :], basis.denominator_regressors(x))


def test_polynomial_regressors_are_xi_powers():
    basis = Polynomial(powers=(2, 4, 1), tau=None).bind(Ts)
    assert not basis.is_rational and basis.n_b == 0 and basis.powers == (2, 4, 1)
    X = np.random.default_rng(1).standard_normal((3, 40))  # batch on leading axes
    R = basis.regressors(X)
    assert R.shape == (3, 40, 3)
    for j, p in enumerate((2, 4, 1)):
        assert rel_err(R[..., j], xi_power(X, p, Ts)) < 1e-13
    theta = np.array([2.0, 1e-9, -0.1])
    # a polynomial basis applies A alone (B = 1)
    expected = sum(c * xi_power(X, p, Ts) for c, p in zip(theta, (2, 4, 1), strict=True))
    assert rel_err(basis.apply(theta, X), expected) < 1e-12


def test_differentiate_inverts_a_cumulative_sum():
    x = np.random.default_rng(2).standard_normal(50)
    np.testing.assert_allclose(differentiate(np.cumsum(x) * 0.5, 1, 0.5), x, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(differentiate(x, 0, 0.5), x)


@pytest.mark.parametrize("tau", [None, 1.0])
@pytest.mark.parametrize("poles", [STABLE_POLES, MIXED_POLES], ids=["stable", "mixed"])
def test_apply_satisfies_B_f_equals_A_r(poles, tau):
    basis = Rational(numerator=(1, 2, 4, 5), denominator=(1, 2, 3), tau=tau).bind(Ts)
    t = basis.time_scale
    theta = _theta(basis, poles)
    r = _bump()
    f = basis.apply(theta, r)
    assert np.all(np.isfinite(f))
    ta, tb = basis.split(theta)
    Ar = sum(c * xi_power(r, p, t) for c, p in zip(ta, basis.numerator, strict=True))
    Bf = f + sum(c * xi_power(f, q, t) for c, q in zip(tb, basis.denominator, strict=True))
    interior = slice(max(basis.denominator), None)
    assert rel_err(Bf[interior], Ar[interior]) < 1e-9
    # the numerator and denominator halves separately
    assert rel_err(basis.numerator_apply(theta, r), Ar) < 1e-12
    assert rel_err(basis.denominator_apply(theta, f), Bf) < 1e-12


def test_apply_preacts_only_for_an_antistable_denominator():
    basis = Rational().bind(Ts)
    r = _bump(start=150)
    stable = basis.apply(_theta(basis, STABLE_POLES), r)
    mixed = basis.apply(_theta(basis, MIXED_POLES), r)
    np.testing.assert_array_equal(stable[:150], 0.0)
    assert np.max(np.abs(mixed[:150])) > 1e-3 * np.max(np.abs(mixed))
    # forward filtering of the anti-stable pole instead grows without bound
    with np.errstate(over="ignore", invalid="ignore"):
        forward = basis.apply(_theta(basis, MIXED_POLES), np.concatenate([r, np.zeros(3000)]),
                              stable_inversion=False)
    assert not np.all(np.isfinite(forward)) or np.max(np.abs(forward)) > 1e100


@pytest.mark.parametrize("tau", [None, 1.0, 0.05])
@pytest.mark.parametrize("poles", [STABLE_POLES, MIXED_POLES, np.array([-0.5, 2.0, 0.3])],
                         ids=["stable", "mixed", "real"])
def test_denominator_poles_are_mapped_xi_roots(poles, tau):
    basis = Rational(numerator=(1, 2), denominator=(1, 2, 3), tau=tau).bind(Ts)
    t = basis.time_scale
    theta = _theta(basis, poles)
    xi_roots = (1 - 1 / poles) / t
    np.testing.assert_allclose(np.sort_complex(basis.denominator_roots_xi(theta)), np.sort_complex(xi_roots),
                               rtol=1e-9)
    info = basis.denominator_info(theta)
    expected = 1.0 / (1.0 - t * xi_roots)
    np.testing.assert_allclose(np.sort_complex(info.poles), np.sort_complex(expected), rtol=1e-9)
    np.testing.assert_allclose(np.sort_complex(info.poles), np.sort_complex(poles.astype(complex)), rtol=1e-9)
    assert info.needs_stable_inversion == bool(np.any(np.abs(poles) > 1))
    # B^-1 has unit DC gain (B(xi = 0) = 1, and xi = 0 is z = 1)
    assert abs(complex(basis.inverse_denominator(theta).freqresp(1.0)) - 1.0) < 1e-9


def test_a_vanishing_leading_coefficient_lowers_the_order():
    full = Rational(numerator=(1, 2), denominator=(1, 2, 3)).bind(Ts)
    short = Rational(numerator=(1, 2), denominator=(1, 2)).bind(Ts)
    tb = b_coefficients(_pair(0.8, 0.3), Ts)
    theta_full = np.array([1.0, 2e-3, *tb, 0.0])
    theta_short = np.array([1.0, 2e-3, *tb])
    assert full.denominator_info(theta_full).poles.size == 2
    r = _bump()
    assert rel_err(full.apply(theta_full, r), short.apply(theta_short, r)) < 1e-12


def test_zero_denominator_parameters_give_the_polynomial():
    rational = Rational(numerator=(1, 2, 4), denominator=(1, 2)).bind(Ts)
    polynomial = Polynomial(powers=(1, 2, 4)).bind(Ts)
    r = _bump()
    theta_a = np.array([3.0, 2e-3, 1e-9])
    info = rational.denominator_info(np.r_[theta_a, 0.0, 0.0])
    assert info.poles.size == 0 and not info.needs_stable_inversion and info.n_pre == info.n_post == 0
    np.testing.assert_array_equal(rational.apply(np.r_[theta_a, 0.0, 0.0], r), polynomial.apply(theta_a, r))


@pytest.mark.parametrize("tau", [None, 1.0])
@pytest.mark.parametrize("poles", [STABLE_POLES, MIXED_POLES], ids=["stable", "mixed"])
def test_transfer_function_agrees_with_freqresp(poles, tau):
    basis = Rational(numerator=(0, 1, 2, 4, 5), denominator=(1, 2, 3), tau=tau).bind(Ts)
    theta = np.r_[0.5, _theta(basis, poles)[1:]]  # a0 = 0.5 in place of the 1/tau scaled first entry
    tf = basis.transfer_function(theta)
    assert tf.dt == Ts
    z = np.exp(1j * np.array([0.01, 0.3, 1.0, 2.5, 3.1]))
    expected = basis.freqresp(theta, z)
    got = np.array([complex(np.squeeze(tf(zz))) for zz in z])
    np.testing.assert_allclose(got, expected, rtol=1e-9)
    # and freqresp is C_ff = A/B evaluated in xi directly
    t = basis.time_scale
    xi = (1 - 1 / z) / t
    ta, tb = basis.split(theta)
    a = sum(c * xi**p for c, p in zip(ta, basis.numerator, strict=True))
    b = 1 + sum(c * xi**q for c, q in zip(tb, basis.denominator, strict=True))
    np.testing.assert_allclose(expected, a / b, rtol=1e-13)


def test_polynomial_transfer_function():
    basis = Polynomial(powers=(1, 2)).bind(Ts)
    tf = basis.transfer_function([3.0, 2.0])
    # 3 (z - 1)/(z Ts) + 2 (z - 1)^2 / (z Ts)^2 = (3 Ts z (z - 1) + 2 (z - 1)^2) / (Ts^2 z^2)
    z = 0.3 + 0.8j
    expected = (3 * Ts * z * (z - 1) + 2 * (z - 1) ** 2) / (Ts**2 * z**2)
    assert abs(complex(np.squeeze(tf(z))) - expected) < 1e-12 * abs(expected)


def test_check_theta_shape_and_finiteness():
    basis = Rational().bind(Ts)
    ok = basis.check_theta([1, 2, 3, 4, 5, 6, 7])
    assert ok.dtype == np.float64 and ok.shape == (7,)
    for bad in (np.zeros(6), np.zeros(8), np.zeros((7, 1)), np.zeros((1, 7)), 1.0):
        with pytest.raises(ValueError, match="shape"):
            basis.check_theta(bad)
    theta = np.zeros(7)
    theta[2] = np.nan
    theta[5] = np.inf
    with pytest.raises(ValueError, match="non-finite") as info:
        basis.check_theta(theta)
    assert "a4" in str(info.value) and "b2" in str(info.value)
    assert "a1" not in str(info.value)
    theta = np.zeros(7)
    theta[0] = -np.inf
    with pytest.raises(ValueError, match="a1"):
        basis.apply(theta, _bump())


def test_names_and_sizes():
    basis = Rational(numerator=(1, 2, 4, 5), denominator=(1, 2, 3))
    assert basis.names == ["a1", "a2", "a4", "a5", "b1", "b2", "b3"]
    assert (basis.n_a, basis.n_b, basis.n_params, basis.is_rational) == (4, 3, 7, True)


@pytest.mark.parametrize(
    "kwargs",
    [dict(numerator=(1, 1)), dict(numerator=(-1, 2)), dict(numerator=()), dict(numerator=(1.5,)),
     dict(denominator=(0, 1)), dict(denominator=(2, 2)), dict(denominator=(-1,)), dict(tau=0.0), dict(tau=-1.0),
     dict(Ts=np.nan)],
    ids=["dup_num", "neg_num", "empty_num", "frac_num", "den_zero", "dup_den", "neg_den", "tau0", "tau_neg", "ts_nan"],
)
def test_invalid_structure_is_refused(kwargs):
    with pytest.raises(ValueError):
        Rational(**kwargs)


@pytest.mark.parametrize("powers", [(2, 2), (-1,), (), (0.5,)])
def test_invalid_polynomial_powers_are_refused(powers):
    with pytest.raises(ValueError, match="powers|power"):
        Polynomial(powers=powers)


def test_bind():
    basis = Rational()
    with pytest.raises(ValueError, match="sample time"):
        _ = basis.time_scale
    bound = basis.bind(Ts)
    assert bound.Ts == Ts and basis.Ts is None  # the original is unchanged
    assert bound.bind(Ts) is bound
    assert bound.bind(Ts * (1 + 1e-12)) is bound
    with pytest.raises(ValueError, match="bound"):
        bound.bind(2e-3)
    with pytest.raises(ValueError, match="bind"):
        basis.transfer_function(np.zeros(7))
    poly = Polynomial(powers=(1, 2)).bind(Ts)
    assert isinstance(poly, Polynomial) and poly.powers == (1, 2) and poly.Ts == Ts
    with pytest.raises(ValueError, match="bound"):
        poly.bind(4e-4)


def test_denominator_root_on_the_unit_circle_is_refused():
    # B = 1 + b xi has its root at xi = -1/b; the pole z = 1/(1 - tau xi) is -1 for xi = 2/tau
    basis = Rational(numerator=(1,), denominator=(1,)).bind(Ts)
    with pytest.raises(UnitCircleRootError):
        basis.apply([1.0, -Ts / 2], _bump())
    with pytest.raises(UnitCircleRootError):
        basis.denominator_info([1.0, -Ts / 2])
    # a complex pair on the circle
    pair = Rational(numerator=(1,), denominator=(1, 2)).bind(Ts)
    theta = np.r_[1.0, b_coefficients(_pair(1.0, 0.3), Ts)]
    with pytest.raises(UnitCircleRootError):
        pair.apply(theta, _bump())
    # a root at xi = 1/tau is a pole at z = infinity: improper
    with pytest.raises(ValueError, match="improper"):
        basis.apply([1.0, -Ts], _bump())


def test_tau_one_is_bolder_unscaled_differentiator():
    """tau = 1: xi = 1 - z^-1, and theta scales by Ts^p against the physical tau = Ts basis."""
    physical = Rational(numerator=(1, 2, 4), denominator=(1, 2)).bind(Ts)
    unscaled = Rational(numerator=(1, 2, 4), denominator=(1, 2), tau=1.0).bind(Ts)
    r = _bump()
    np.testing.assert_allclose(unscaled.regressors(r)[:, 1], np.diff(np.diff(np.r_[0.0, 0.0, r])), atol=1e-15)
    theta_phys = np.r_[0.2, 5.0, 1e-7, b_coefficients(_pair(0.9, 0.2), Ts)]
    powers = np.array(physical.numerator + physical.denominator)
    theta_unscaled = theta_phys / Ts**powers
    assert rel_err(unscaled.apply(theta_unscaled, r), physical.apply(theta_phys, r)) < 1e-9
    scale_phys = physical.parameter_scale(10.0, 1.0, 1e3)
    scale_unscaled = unscaled.parameter_scale(10.0, 1.0, 1e3)
    np.testing.assert_allclose(scale_unscaled, scale_phys / Ts**powers, rtol=1e-12)


@pytest.mark.parametrize("basis", [Rational(), Polynomial(), Rational(tau=1.0), Rational(numerator=(0, 3))])
def test_parameter_scale_is_positive(basis):
    scale = basis.bind(Ts).parameter_scale(1e3, 2 * np.pi * 0.5, np.pi / Ts)
    assert scale.shape == (basis.n_params,)
    assert np.all(np.isfinite(scale)) and np.all(scale > 0)
    with pytest.raises(ValueError):
        basis.bind(Ts).parameter_scale(1e3, 10.0, 1.0)
    with pytest.raises(ValueError):
        basis.bind(Ts).parameter_scale(-1.0, 1.0, 10.0)


def test_parameter_scale_of_the_mass_term_is_the_mass():
    """With tau = Ts the xi^2 coefficient of the numerator is a mass (kg)."""
    basis = Polynomial(powers=(2,)).bind(Ts)
    assert basis.parameter_scale(42.0, 1.0, 1e3)[0] == pytest.approx(42.0, rel=1e-15)


@pytest.mark.parametrize(
    ("basis", "theta_a"),
    [
        (Rational(), [0.3, 5.0, 1e-6, 1e-9]),
        (Rational(numerator=(0, 2)), [0.7, 5.0]),
        (Polynomial(), [0.3, 5.0, 1e-3, 1e-6, 1e-9]),
    ],
    ids=["rational", "rational_a0", "polynomial"],
)
def test_zpk_form_matches_apply_and_freqresp(basis, theta_a):
    basis = basis.bind(Ts)
    theta = np.r_[theta_a, b_coefficients(STABLE_POLES, Ts)] if basis.n_b else np.asarray(theta_a)
    zpk = basis.zpk(theta)
    z = np.exp(1j * np.array([0.01, 0.5, 2.0, 3.1]))
    np.testing.assert_allclose(zpk.freqresp(z), basis.freqresp(theta, z), rtol=1e-10)
    r = _bump()
    assert rel_err(zpk.apply(r), basis.apply(theta, r)) < 1e-10
    if basis.n_b:
        np.testing.assert_allclose(np.sort_complex(zpk.poles), np.sort_complex(STABLE_POLES.astype(complex)),
                                   rtol=1e-9)


def test_zpk_zeros_of_a_at_xi_zero_are_exactly_at_one():
    zpk = Polynomial(powers=(1, 2)).bind(Ts).zpk([0.0, 5.0])  # 5 xi^2: a double zero at xi = 0, i.e. z = 1
    np.testing.assert_array_equal(zpk.zeros, [1.0, 1.0])
    assert zpk.gain == pytest.approx(5.0 / Ts**2, rel=1e-14)
    assert Polynomial().bind(Ts).zpk(np.zeros(5)).gain == 0.0


def test_free_signal_basis():
    from ratff_gym import FreeSignal

    with pytest.raises(ValueError, match="trial length"):
        _ = FreeSignal().n_params
    basis = FreeSignal().bind(Ts).for_length(50)
    assert basis.n_params == 50 and basis.Ts == Ts and not basis.is_rational
    assert basis.names[:2] == ["f[0]", "f[1]"]
    theta = np.random.default_rng(3).standard_normal(50)
    np.testing.assert_array_equal(basis.apply(theta, np.zeros(50)), theta)  # f = theta, whatever r is
    np.testing.assert_array_equal(basis.apply(theta, np.zeros((2, 50))), np.stack([theta, theta]))
    info = basis.denominator_info(theta)
    assert info.poles.size == 0 and not info.needs_stable_inversion
    assert np.all(basis.parameter_scale(10.0, 1.0, 100.0) > 0)
    with pytest.raises(ValueError, match="shape"):
        basis.check_theta(np.zeros(49))
    bad = theta.copy()
    bad[7] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        basis.check_theta(bad)
    with pytest.raises(ValueError, match="N = 50"):
        basis.for_length(60)
    with pytest.raises(ValueError, match="bound"):
        basis.bind(2e-3)


def test_inverse_denominator_is_kept_per_theta_and_still_checks_its_input():
    """A float64 theta seen before returns the kept filter without a new check; other input (a list, a
    wrong shape, a non-finite entry) goes through ``check_theta`` and its errors as before."""
    b = Rational().bind(1e-3)
    theta = np.array([0.0, 1e-2, 1e-6, 1e-9, 1e-4, 1e-7, 1e-11])[: b.n_params]
    first = b.inverse_denominator(theta)
    assert b.inverse_denominator(theta.copy()) is first
    assert b.inverse_denominator(list(theta)) is first
    with pytest.raises(ValueError, match="theta must have shape"):
        b.inverse_denominator(theta[:-1])
    bad = theta.copy()
    bad[-1] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        b.inverse_denominator(bad)
