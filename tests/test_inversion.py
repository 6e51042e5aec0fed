"""Tests of stable inversion (ratff_gym.inversion): bounded two-sided application of rational filters."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import rel_err
from scipy import signal

from ratff_gym.filters import ZpkFilter, shift
from ratff_gym.inversion import UNIT_CIRCLE_TOL, NoncausalFilter, UnitCircleRootError, decay_samples, inverse


def _pair(r, angle):
    return [r * np.exp(1j * angle), r * np.exp(-1j * angle)]


ZEROS = np.array([0.3, -1.7])
STABLE = np.array([0.8, *_pair(0.6, 1.0)])
ANTISTABLE = np.array([1.5, -2.0, *_pair(1.3, 0.6)])
MIXED = np.concatenate([STABLE, ANTISTABLE])
N = 1200
ONSET = 400


def _input() -> np.ndarray:
    """Zero up to ONSET, a random burst, then zero again."""
    x = np.zeros(N)
    x[ONSET : ONSET + 300] = np.random.default_rng(0).standard_normal(300)
    return x


def _l1_bound(zeros, poles, gain) -> float:
    """An upper bound of the l1 norm of the two-sided impulse response: |gain| prod(1 + |z_i|) times
    1/(1 - |p|) for each stable pole and 1/(|p| - 1) for each anti-stable one."""
    bound = abs(gain) * np.prod(1 + np.abs(zeros))
    for p in np.abs(poles):
        bound /= (1 - p) if p < 1 else (p - 1)
    return float(bound)


@pytest.mark.parametrize("delay", [0, 3, -2])
def test_difference_equation_holds_on_the_interior(delay):
    """B f = gain A x (delayed) wherever the FIR B only sees samples inside the window."""
    x = _input()
    gain = 1.7
    filt = NoncausalFilter(ZEROS, MIXED, gain, delay)
    f = filt.apply(x, hold_end=False)
    Bf = signal.lfilter(np.real(np.poly(MIXED)), [1.0], f)
    Ax = shift(gain * signal.lfilter(np.real(np.poly(ZEROS)), [1.0], x), delay)
    k = MIXED.size
    assert rel_err(Bf[k:], Ax[k:]) < 1e-12


def test_output_is_bounded_while_forward_filtering_blows_up():
    x = _input()
    f = NoncausalFilter(ZEROS, MIXED, 1.7).apply(x)
    assert np.all(np.isfinite(f))
    assert np.max(np.abs(f)) <= _l1_bound(ZEROS, MIXED, 1.7) * np.max(np.abs(x))
    with np.errstate(over="ignore", invalid="ignore"):
        forward = ZpkFilter(ZEROS, MIXED, 1.7).apply(x)
    assert not np.all(np.isfinite(forward)) or np.max(np.abs(forward)) > 1e100


def test_preactuation_only_with_an_antistable_pole():
    x = _input()
    two_sided = NoncausalFilter(ZEROS, MIXED, 1.0).apply(x)
    assert np.max(np.abs(two_sided[:ONSET])) > 1e-3 * np.max(np.abs(two_sided))
    assert two_sided[ONSET - 1] != 0.0
    causal = NoncausalFilter(ZEROS, STABLE, 1.0).apply(x)
    np.testing.assert_array_equal(causal[:ONSET], 0.0)
    assert np.max(np.abs(causal[ONSET:])) > 0
    assert NoncausalFilter(ZEROS, MIXED, 1.0).needs_stable_inversion
    assert not NoncausalFilter(ZEROS, STABLE, 1.0).needs_stable_inversion


def test_all_stable_poles_give_the_causal_filter():
    x = _input()
    np.testing.assert_array_equal(NoncausalFilter(ZEROS, STABLE, 2.0, 2).apply(x),
                                  ZpkFilter(ZEROS, STABLE, 2.0, 2).apply(x))


@pytest.mark.parametrize("eps", [1e-10, 1e-6, 1e-3])
def test_n_pre_and_n_post_closed_form(eps):
    filt = NoncausalFilter(ZEROS, MIXED, 1.0, eps=eps)
    rho_pre = 1.0 / np.min(np.abs(ANTISTABLE))  # slowest anti-stable tail: |p|^-k
    rho_post = np.max(np.abs(STABLE))  # slowest stable tail: |p|^k
    assert filt.n_pre == int(np.ceil(np.log(eps) / np.log(rho_pre)))
    assert filt.n_post == int(np.ceil(np.log(eps) / np.log(rho_post)))
    # the tails really have decayed to eps there, and not one sample earlier
    assert rho_pre**filt.n_pre <= eps < rho_pre ** (filt.n_pre - 1)
    assert rho_post**filt.n_post <= eps < rho_post ** (filt.n_post - 1)
    assert NoncausalFilter(ZEROS, STABLE, 1.0, eps=eps).n_pre == 0
    assert NoncausalFilter(ZEROS, ANTISTABLE, 1.0, eps=eps).n_post == 0
    assert decay_samples(0.0, eps) == 0


@pytest.mark.parametrize("p", [1.5, -2.5, 1.05])
def test_impulse_response_of_one_antistable_pole(p):
    """1/(1 - p z^-1) with |p| > 1, two-sided: h[-k] = -p^-k for k >= 1 and h[k] = 0 for k >= 0."""
    m = 600
    impulse = np.zeros(m + 50)
    impulse[m] = 1.0
    h = NoncausalFilter([], [p], 1.0).apply(impulse)
    k = np.arange(m, 0, -1)  # lags -m..-1
    np.testing.assert_allclose(h[:m], -(p ** (-k.astype(float))), rtol=1e-12, atol=1e-300)
    np.testing.assert_array_equal(h[m:], 0.0)


def test_freqresp_is_the_dtft_of_the_two_sided_impulse_response():
    m = 400
    impulse = np.zeros(2 * m + 1)
    impulse[m] = 1.0
    filt = NoncausalFilter(ZEROS, MIXED, 0.9, 2)
    h = filt.apply(impulse)
    lags = np.arange(-m, m + 1)
    for w in (0.05, 0.7, 2.2):
        dtft = np.sum(h * np.exp(-1j * w * lags))
        assert abs(dtft - complex(filt.freqresp(np.exp(1j * w)))) < 1e-9 * abs(dtft)


@pytest.mark.parametrize(
    "poles",
    [[1.0], [-1.0], [1.0 + 1e-12], [1.0 - 1e-12], _pair(1.0, 0.3), _pair(1.0 + 1e-12, 2.0), [0.5, 1.0]],
    ids=["one", "minus_one", "just_outside", "just_inside", "complex_pair", "complex_pair_near", "with_stable"],
)
def test_pole_on_the_unit_circle_is_refused(poles):
    with pytest.raises(UnitCircleRootError, match="unit circle"):
        NoncausalFilter([], poles, 1.0)
    assert issubclass(UnitCircleRootError, ValueError)


def test_poles_just_beyond_the_tolerance_are_accepted():
    filt = NoncausalFilter([], [1.0 + 10 * UNIT_CIRCLE_TOL, 1.0 - 10 * UNIT_CIRCLE_TOL], 1.0)
    assert filt.needs_stable_inversion


def test_non_finite_poles_are_refused():
    with pytest.raises(ValueError, match="finite"):
        NoncausalFilter([], [np.inf], 1.0)


def _burst_in_padding(n=1500, pad=400, seed=4) -> np.ndarray:
    x = np.zeros(n)
    t = np.linspace(0, 1, n - 2 * pad)
    x[pad : n - pad] = np.sin(np.pi * t) ** 4 * np.random.default_rng(seed).standard_normal(t.size)
    return x


@pytest.mark.parametrize("delay", [2, 0, -3], ids=["delay_inverse_advances", "no_delay", "advance_inverse_delays"])
def test_inverse_recovers_the_input(delay):
    x = _burst_in_padding()
    # zeros inside and outside the circle: the inverse needs stable inversion
    H = ZpkFilter([0.5, -1.8, *_pair(1.2, 0.4)], [0.7, *_pair(0.5, 0.9), -0.4], 2.5, delay)
    Hinv = inverse(H)
    assert Hinv.delay == -delay
    assert Hinv.needs_stable_inversion
    recovered = Hinv.apply(H.apply(x))
    interior = slice(50, x.size - 50)
    assert rel_err(recovered[interior], x[interior]) < 1e-9
    # and the inverse of the inverse is H again (same response)
    z = np.exp(1j * np.array([0.1, 1.3]))
    np.testing.assert_allclose(Hinv.freqresp(z) * H.freqresp(z), 1.0, rtol=1e-12)


def test_inverse_of_a_noncausal_filter_with_an_advance():
    x = _burst_in_padding(seed=5)
    H = NoncausalFilter([0.4, 1.6], [0.9, -1.4], 0.8, -2)
    recovered = inverse(H).apply(H.apply(x))
    assert inverse(H).delay == 2
    assert rel_err(recovered[50:-50], x[50:-50]) < 1e-9


def test_negative_delay_reads_beyond_the_window():
    x = np.arange(1.0, 8.0)
    np.testing.assert_array_equal(NoncausalFilter([], [], 1.0, -2).apply(x), [3, 4, 5, 6, 7, 7, 7])
    np.testing.assert_array_equal(NoncausalFilter([], [], 1.0, -2).apply(x, hold_end=False), [3, 4, 5, 6, 7, 0, 0])


def test_inverse_refuses_zero_gain_and_zeros_on_the_circle():
    with pytest.raises(ValueError, match="zero gain"):
        inverse(ZpkFilter([0.5], [0.2], 0.0))
    with pytest.raises(UnitCircleRootError):
        inverse(ZpkFilter([1.0], [0.2], 1.0))


def test_apply_broadcasts_over_a_batch():
    X = np.stack([_input(), -2 * _input()[::-1]])
    filt = NoncausalFilter(ZEROS, MIXED, 1.2, 1)
    Y = filt.apply(X)
    for i in range(2):
        np.testing.assert_allclose(Y[i], filt.apply(X[i]), rtol=0, atol=1e-14 * np.max(np.abs(Y[i])))


def test_backward_pass_starts_at_rest_for_a_settled_input():
    """A move that ends at rest at 1: by default the signal continues at 1 beyond the window, so the two-sided
    output ends in its steady state H(1) and the difference equation holds up to the last sample."""
    x = np.zeros(N)
    x[300:500] = np.sin(np.linspace(0, np.pi / 2, 200))
    x[500:] = 1.0
    gain = 1.7
    filt = NoncausalFilter(ZEROS, MIXED, gain)
    f = filt.apply(x)
    dc = complex(filt.freqresp(1.0)).real
    np.testing.assert_allclose(f[-50:], dc, rtol=1e-10)
    Bf = signal.lfilter(np.real(np.poly(MIXED)), [1.0], f)
    Ax = gain * signal.lfilter(np.real(np.poly(ZEROS)), [1.0], x)
    assert rel_err(Bf[MIXED.size :], Ax[MIXED.size :]) < 1e-12
    # zero beyond the window instead: the output is pulled away from the steady state near the end
    f_zero = filt.apply(x, hold_end=False)
    assert abs(f_zero[-1] - dc) > 0.1 * abs(dc)
    np.testing.assert_allclose(f_zero[:600], f[:600], rtol=1e-8, atol=1e-12)


def _lifted_two_sided(zeros, poles, gain, delay, n) -> np.ndarray:
    """The N x N matrix of the two-sided filter on a window, input zero outside it, from partial fractions
    (``scipy.signal.residuez``): h[k] = sum r_i p_i^k for k >= 0 over stable poles, -sum r_i p_i^k for
    k < 0 over anti-stable ones, plus the direct terms; shifted by the delay."""
    b = gain * np.real(np.poly(zeros)) if len(zeros) else np.array([gain])
    a = np.real(np.poly(poles))
    res, pol, direct = signal.residuez(b, a)
    lags = np.arange(-n + 1, n)
    h = np.zeros(lags.size)
    for ri, pi in zip(res, pol, strict=True):
        if abs(pi) < 1:
            h += np.where(lags >= 0, np.real(ri * pi ** np.maximum(lags, 0).astype(float)), 0.0)
        else:
            h -= np.where(lags < 0, np.real(ri * pi ** np.minimum(lags, -1).astype(float)), 0.0)
    for j, kj in enumerate(np.atleast_1d(direct)):
        h[lags == j] += np.real(kj)
    h_delayed = np.zeros_like(h)
    src = lags - delay
    inside = (src >= lags[0]) & (src <= lags[-1])
    h_delayed[inside] = h[src[inside] - lags[0]]
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    return h_delayed[i - j + n - 1]


@pytest.mark.parametrize("delay", [0, 2, -1])
def test_stable_inversion_is_exact_on_the_window_against_a_lifted_reference(delay):
    """The input moves from the first sample, so much of the pre-actuation lies before the window; the
    result must still be the two-sided filter restricted to the window (the modal split is exact), which a
    cascade that starts the causal part from rest at the window is not."""
    n = 300
    x = np.random.default_rng(7).standard_normal(n) * np.hanning(n + 2)[1:-1] ** 0.2
    zeros, poles, gain = [0.3, -0.6], [0.8, *_pair(0.6, 1.0), 1.25, *_pair(1.4, 0.7)], 1.7
    filt = NoncausalFilter(zeros, poles, gain, delay)
    T = _lifted_two_sided(zeros, poles, gain, delay, n)
    f = filt.apply(x, hold_end=False)
    exact = T @ x
    assert rel_err(f, exact) < 1e-11
    # the cascade from rest at the window start (the former implementation) is measurably off
    xs = shift(x, delay) if delay < 0 else x
    cascade = filt.causal.apply(filt.anticausal.apply(xs[::-1])[::-1])
    assert rel_err(cascade, exact) > 1e-6


def test_extension_covers_the_tail_or_reports_it():
    from ratff_gym.inversion import EXTENSION_EPS, extension_samples, max_extension

    n, tail = extension_samples(0.5, 1000)
    assert tail <= EXTENSION_EPS and 0.5 ** (n - 1) > EXTENSION_EPS
    assert extension_samples(0.0, 1000) == (0, 0.0)
    n, tail = extension_samples(1.0 - 1e-7, 1000)  # a pole extremely close to the circle: capped
    assert n == max_extension(1000) and tail > 0.9
    assert NoncausalFilter([], [0.5], 1.0).extension(100) == (0, 0.0)
    assert NoncausalFilter([], [2.0], 1.0).extension(100)[1] <= EXTENSION_EPS
