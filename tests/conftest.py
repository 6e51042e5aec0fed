"""Shared fixtures and helpers of the ratff_gym test suite (references have their own tests)."""

from __future__ import annotations

from math import comb

import matplotlib
import numpy as np
import pytest
from scipy import signal

import ratff_gym  # noqa: F401  (registers the environments)
from ratff_gym import plants
from ratff_gym.loop import close_loop


def pytest_configure(config):
    # Off-screen drawing: render checks (including check_env's "human" mode) must not need a display.
    matplotlib.use("Agg")


def xi_power(x: np.ndarray, p: int, tau: float) -> np.ndarray:
    """xi^p x with xi = (1 - z^-1)/tau, computed independently of ratff_gym: an FIR filter with the
    binomial coefficients of (1 - z^-1)^p, divided by tau^p (zero initial conditions)."""
    b = np.array([(-1.0) ** k * comb(p, k) for k in range(p + 1)]) / tau**p
    return signal.lfilter(b, [1.0], np.asarray(x, dtype=float), axis=-1)


def b_coefficients(poles, tau: float) -> np.ndarray:
    """theta_B = [b_1, ..., b_n] of B(xi) = 1 + sum_q b_q xi^q (powers 1..n) whose inverse has exactly the
    given poles in z: z_i = 1/(1 - tau xi_i), i.e. xi_i = (1 - 1/z_i)/tau, and B(xi) = prod(1 - xi/xi_i)."""
    xi = (1.0 - 1.0 / np.asarray(poles, dtype=complex)) / tau
    monic = np.poly(xi)  # descending powers of xi, leading 1
    ascending = np.real_if_close(monic[::-1], tol=1e6)
    assert np.isrealobj(ascending), "poles must be closed under conjugation"
    return (ascending / ascending[0])[1:].astype(float)


def rel_err(a, b) -> float:
    """max|a - b| / max|b| (max|a - b| when b is identically zero)."""
    a, b = np.asarray(a), np.asarray(b)
    scale = np.max(np.abs(b))
    return float(np.max(np.abs(a - b)) / (scale if scale > 0 else 1.0))


@pytest.fixture(scope="session")
def stage_systems():
    """{stage name: (plant, controller, Ts)} of every built-in stage."""
    return {name: fn() for name, fn in plants.STAGES.items()}


@pytest.fixture(scope="session")
def stage_loops(stage_systems):
    """{stage name: ClosedLoop} of every built-in stage."""
    return {name: close_loop(*sys) for name, sys in stage_systems.items()}


@pytest.fixture(scope="session")
def wafer_loop(stage_loops):
    return stage_loops["wafer"]
