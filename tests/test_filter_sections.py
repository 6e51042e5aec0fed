"""The fast primitives of ratff_gym.filters give scipy's numbers to the bit: the sections paired as
``zpk2sos`` pairs them, and the compiled cascade for many long rows against ``sosfilt``."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from ratff_gym import FlexibleStageEnv, filters, lti
from ratff_gym.filters import COMPILED_SAMPLES, _pair_conjugates, nearest_pairing_sos, sosfilt_flushed


def _roots(count: int, rng: np.random.Generator) -> np.ndarray:
    """``count`` conjugate-closed roots: complex pairs, reals, and round values (1, 0, -1) that tie."""
    out: list[complex] = []
    while len(out) < count:
        if rng.integers(3) == 0 or len(out) == count - 1:
            out.append(complex(rng.choice([rng.uniform(-1.5, 1.5), 1.0, 0.0, -1.0])))
        else:
            r = rng.uniform(0.0, 1.5) * np.exp(1j * rng.uniform(0, np.pi))
            out += [r, np.conj(r)]
    return _pair_conjugates(np.array(out, dtype=complex), "roots")


def _padded(zeros, poles):
    n = max(zeros.size, poles.size, 1)
    return (np.concatenate([zeros, np.zeros(n - zeros.size)]), np.concatenate([poles, np.zeros(n - poles.size)]))


@pytest.mark.parametrize("seed", range(4))
def test_nearest_pairing_equals_zpk2sos_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    for _ in range(150):
        n_zeros, n_poles = rng.integers(0, 13, size=2)
        z, p = _padded(_roots(n_zeros, rng), _roots(n_poles, rng))
        gain = float(rng.normal())
        expected = signal.zpk2sos(z, p, gain)
        got = nearest_pairing_sos(z, p, gain)
        assert got.shape == expected.shape
        assert np.array_equal(got, expected), (z, p)


@pytest.mark.parametrize("stage", ["wafer", "random"])
def test_nearest_pairing_on_the_project_filters(stage):
    """The sensitivities and the controller of a built-in and of a random stage."""
    env = FlexibleStageEnv(stage=stage, plant_seed=3 if stage == "random" else None)
    loop = env._runner.loop
    for filt in (loop.S, loop.SP, lti.zpk_of(env.controller, name="controller")):
        z, p = _padded(filt.zeros, filt.poles)
        assert np.array_equal(filt.sos, signal.zpk2sos(z, p, float(filt.gain)))


def test_empty_filter_sections():
    assert np.array_equal(nearest_pairing_sos(np.zeros(0), np.zeros(0), 2.5), signal.zpk2sos([], [], 2.5))


@pytest.mark.parametrize("shape", [(4, COMPILED_SAMPLES // 4), (2, 4, COMPILED_SAMPLES // 8 + 7), (15, 40_000),
                                   (1,), (930,), (3, 930), (20_000,), (2, 5, 17)])
def test_compiled_cascade_equals_sosfilt_bit_for_bit(shape):
    rng = np.random.default_rng(sum(shape))
    poles = 0.999 * np.sqrt(rng.uniform(0, 1, 7)) * np.exp(1j * rng.uniform(0, np.pi, 7))
    sos = np.zeros((7, 6))
    sos[:, :3] = rng.normal(size=(7, 3))
    sos[:, 3] = 1.0
    sos[:, 4], sos[:, 5] = -2 * poles.real, np.abs(poles) ** 2
    x = rng.normal(size=shape) * 1e-3
    zi = rng.normal(size=(7,) + shape[:-1] + (2,))
    for signal_in in (x, x[..., ::-1]):  # also a reversed view (the backward passes of stable inversion)
        expected = signal.sosfilt(sos, signal_in, axis=-1, zi=zi)[0]
        assert np.array_equal(sosfilt_flushed(sos, signal_in, zi), expected)
        assert np.array_equal(sosfilt_flushed(sos, signal_in), signal.sosfilt(sos, signal_in, axis=-1))


def test_compiled_cascade_is_off_with_the_kernel_switch(monkeypatch):
    """With ``RATFF_GYM_KERNEL=0`` scipy filters (the compiled kernel is never called)."""
    from ratff_gym import _filter_kernel

    def refuse(*args):
        raise AssertionError("compiled kernel called")

    sos = np.array([[1.0, 0.5, 0.0, 1.0, -0.5, 0.0]])
    x = np.random.default_rng(0).normal(size=(filters.COMPILED_ROWS, COMPILED_SAMPLES // 4))
    expected = signal.sosfilt(sos, x, axis=-1)
    monkeypatch.setenv("RATFF_GYM_KERNEL", "0")
    monkeypatch.setattr(_filter_kernel, "sosfilt_rows", refuse)
    monkeypatch.setattr(_filter_kernel, "sosfilt_row", refuse)
    assert np.array_equal(sosfilt_flushed(sos, x), expected)
    assert np.array_equal(sosfilt_flushed(sos, x[0]), expected[0])


@pytest.mark.parametrize("seed", range(20))
def test_unit_step_states_equal_sosfilt_zi_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    for _ in range(20):
        n = int(rng.integers(1, 6))
        sos = rng.standard_normal((n, 6)) * 10.0 ** rng.integers(-3, 3, (n, 6))
        sos[:, 3] = 1.0
        sos[: int(rng.integers(0, n + 1)), 1:3] = 0.0  # all-pole sections, as B^-1 has
        np.testing.assert_array_equal(filters.unit_step_states(sos), signal.sosfilt_zi(sos))
    sos = np.array([[1.0, 0.5, 0.0, 2.0, 0.3, 0.1]])  # a0 != 1: scipy's normalisation
    np.testing.assert_array_equal(filters.unit_step_states(sos), signal.sosfilt_zi(sos))


def test_split_roots_keeps_the_order_and_the_numbers():
    roots = np.array([0.5 + 0.2j, 0.3, 0.5 - 0.2j, -1.0 + 1e-15j, 2.0 + 1j, 2.0 - 1j])
    real, upper = lti._split_roots(roots)
    assert real == [0.3, -1.0] and upper == [0.5 + 0.2j, 2.0 + 1j]
    assert all(type(x) is float for x in real) and all(type(x) is complex for x in upper)


@pytest.mark.parametrize("seed", range(4))
def test_scalar_conjugate_pairing_equals_the_general_path_bit_for_bit(seed, monkeypatch):
    """The Python-scalar path of ``_pair_conjugates`` (few roots, exact conjugates) returns the general
    path's array to the bit (signed zeros included) wherever it answers."""
    rng = np.random.default_rng(seed)
    cases = []
    for t in range(500):
        k = int(rng.integers(0, 6))
        reals = rng.normal(size=int(rng.integers(0, 4))) * rng.choice([1e-3, 1.0, 1e3])
        cplx = (rng.normal(size=k) + 1j * rng.normal(size=k)) * rng.choice([1e-3, 1.0, 1e3])
        if t % 7 == 0:
            cplx = cplx.real + 1e-13j * rng.normal(size=k)  # numerically real
        if t % 11 == 0:
            cplx = 1j * cplx.imag  # zero real part: the general path
        cases.append(np.concatenate([cplx, reals, np.conj(cplx)]) if t % 2 else
                     np.concatenate([reals, cplx, np.conj(cplx)[::-1]]))  # reversed pairs: the general path
        cases.append(np.linalg.eigvals(rng.normal(size=(6, 6))))
    answered = 0
    for roots in cases:
        fast = filters._pair_exact_conjugates(roots.astype(complex))
        if fast is None:
            continue
        answered += 1
        monkeypatch.setattr(filters, "_FEW_ROOTS", -1)
        general = _pair_conjugates(roots, "roots")
        monkeypatch.undo()
        assert np.array_equal(fast.view(float), general.view(float))
    assert answered > len(cases) // 2
