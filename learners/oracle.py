"""The best theta the env's basis allows, found with the true plant: for evaluation only, never a
learner. Polynomial basis: exact linear least squares. Rational basis: Levenberg-Marquardt with an
analytic Jacobian from many starts, so that each learner's cost can be reported as a ratio to the best
its basis allows:

1. fixed starts: Steiglitz-McBride, extended FIR, and the polynomial (B = 1) solution;
2. a grid over the denominator (variable projection): B(theta_B) from products of first- and
   second-order factors whose frequencies span the band (0.5 Hz to Nyquist), each with its exactly
   optimal numerator (the cost is linear in theta_A for fixed theta_B); the ``grid_starts`` best of
   them are started from;
3. ``starts`` random perturbations of the best result so far;
4. ``denominator_starts`` random denominators around the best one (coefficients scaled log-normally by
   about a factor e), each with its exactly optimal numerator: variable projection again, reaching
   basins whose denominator differs by more than the perturbations of step 3.

A local minimum that the fixed starts fall into is thereby left if another basin is better
(``tests/test_learners_oracle.py`` has a task built so)."""

from __future__ import annotations

import itertools

import numpy as np

from ratff_gym import evaluation
from ratff_gym.basis import Rational
from ratff_gym.inversion import UnitCircleRootError

from .linalg import scaled_lstsq
from .nls import Prediction, levenberg_marquardt, sm_iterations

#: Frequencies (Hz) of the lowest and highest denominator factors on the start grid (upper: Nyquist).
GRID_LOW_HZ = 0.5
GRID_POINTS = 9
GRID_DAMPING = (0.1, 0.7)


def _true_prediction(env) -> Prediction:
    u = env.unwrapped
    r = u.reference
    return Prediction(u.basis, evaluation.true_loop(env).SP, r, evaluation.feedback_error(env), np.zeros_like(r),
                      u.weight)


def oracle(env, starts: int = 6, seed: int = 0, grid_starts: int = 4) -> tuple[np.ndarray, float]:
    """The minimiser of the noise-free ||e||_W^2 on the env's current task, from the true plant.

    Parameters
    ----------
    env : gymnasium.Env
        A ``FlexibleStageEnv`` (or a wrapper of one) with a ``Polynomial`` or ``Rational`` basis.
    starts : int
        Random restarts around the best result (rational basis).
    seed : int
        Seed of those restarts.
    grid_starts : int
        How many of the best denominators of the start grid are refined.

    Returns
    -------
    (numpy.ndarray, float)
        theta (the basis' physical units) and its cost (m^2).
    """
    u = env.unwrapped
    if not isinstance(u.basis, Rational):
        raise ValueError("oracle needs a Polynomial or Rational basis")
    return best_theta(_true_prediction(env), starts, seed, grid_starts)


#: Log-normal spread of the denominator coefficients of the variable-projection restarts: a factor of
#: e per standard deviation reaches basins that 30 % perturbations of every parameter do not.
DENOMINATOR_SPREAD = 1.0


def best_theta(pred: Prediction, starts: int = 6, seed: int = 0, grid_starts: int = 4,
               denominator_starts: int = 8) -> tuple[np.ndarray, float]:
    """(theta, J): the minimiser of ``pred.cost`` (exact for a polynomial basis, multi-start otherwise).

    Parameters
    ----------
    pred : the noise-free prediction of the task (true plant).
    starts : random perturbations (30 % per parameter) of the best theta so far.
    seed : seed of the perturbations.
    grid_starts : best denominators of the variable-projection grid started from.
    denominator_starts : random denominators around the best one (each coefficient scaled by
        exp(DENOMINATOR_SPREAD x a standard normal), the numerator solved exactly), started from.

    Returns
    -------
    (theta, J) with J in m^2 (weighted).
    """
    b = pred.basis
    if not b.is_rational:
        theta = _numerator_fit(pred, None)
        return theta, pred.cost(theta)
    zero = np.zeros(b.n_params)
    candidates = [sm_iterations(pred, zero, max_iter=50, tol=1e-13)[0],
                  sm_iterations(pred, zero, prefilter=False)[0], _polynomial_start(pred)]
    candidates += [theta for _, theta in grid_candidates(pred)[:grid_starts]]
    results = []
    for c in candidates:
        theta, _ = levenberg_marquardt(pred, c, max_iter=100, tol=1e-14)
        results.append((pred.cost(theta), theta))
    rng = np.random.default_rng(seed)
    best_J, best = min(results, key=lambda t: t[0])
    for _ in range(starts):
        trial = best * (1 + 0.3 * rng.standard_normal(best.size))
        best_J, best = _better(pred, trial, best_J, best)
    for _ in range(denominator_starts):
        try:
            trial = _numerator_fit(pred, best[b.n_a :] * np.exp(DENOMINATOR_SPREAD * rng.standard_normal(b.n_b)))
        except (UnitCircleRootError, ValueError, np.linalg.LinAlgError):
            continue  # B has a root on the unit circle: no start there
        best_J, best = _better(pred, trial, best_J, best)
    return best, best_J


def _better(pred: Prediction, start: np.ndarray, best_J: float, best: np.ndarray) -> tuple[float, np.ndarray]:
    """(J, theta) of Levenberg-Marquardt from ``start`` if it beats (best_J, best), else (best_J, best)."""
    theta, _ = levenberg_marquardt(pred, start, max_iter=100, tol=1e-14)
    J = pred.cost(theta)
    return (J, theta) if J < best_J else (best_J, best)


def _numerator_fit(pred: Prediction, theta_b: np.ndarray | None) -> np.ndarray:
    """The exactly optimal theta_A for a fixed theta_B (None: B = 1), as a full theta."""
    b = pred.basis
    cols = pred.g_psi_a_r
    tb = np.zeros(b.n_b) if theta_b is None else theta_b
    if theta_b is not None and b.n_b:
        inv = b.inverse_denominator(np.concatenate([np.zeros(b.n_a), tb]))
        cols = inv.apply(cols.T).T
    sw = np.sqrt(np.asarray(pred.weight, dtype=float))
    ta = scaled_lstsq(cols * (sw[:, None] if sw.ndim else sw), pred.e_tilde * sw)
    return np.concatenate([ta, tb])


def _polynomial_start(pred: Prediction) -> np.ndarray:
    """The least-squares fit of the numerator alone (B = 1) as a start."""
    return _numerator_fit(pred, None)


def denominator_grid(basis: Rational, points: int = GRID_POINTS) -> list[np.ndarray]:
    """theta_B of denominators B(xi) = prod of factors (1 + xi/w) and (1 + 2 zeta xi/w + xi^2/w^2), with
    w on a log grid from GRID_LOW_HZ to Nyquist, of the degree of the basis' denominator; coefficients
    of powers the basis lacks are dropped.

    Parameters
    ----------
    basis : Rational
        The bound basis (its denominator powers, Ts and time scale are read).
    points : int
        Number of frequencies on the log grid.

    Returns
    -------
    list of numpy.ndarray
        One theta_B per denominator (empty for a basis without denominator).
    """
    if not basis.n_b:
        return []
    tau = basis.time_scale
    degree = max(basis.denominator)
    nyquist = np.pi / (basis.Ts or tau)
    w = np.geomspace(2 * np.pi * GRID_LOW_HZ, nyquist, points)
    factors = [np.array([1.0, sign / x]) for x in w for sign in (1.0, -1.0)]  # stable and unstable B^-1
    factors += [np.array([1.0, 2 * z / x, 1.0 / x**2]) for x in w for z in GRID_DAMPING]
    out = []
    for k in range(1, degree + 1):
        for combo in itertools.combinations_with_replacement(range(len(factors)), k):
            poly = np.array([1.0])
            for i in combo:
                poly = np.convolve(poly, factors[i])
            if poly.size - 1 != degree:
                continue
            out.append(poly[list(basis.denominator)])
    return out


def grid_candidates(pred: Prediction, points: int = GRID_POINTS) -> list[tuple[float, np.ndarray]]:
    """(cost, theta) of every denominator of ``denominator_grid`` with its optimal numerator for ``pred``,
    best first: starts in the basins of J a local search from one theta does not reach.

    Parameters
    ----------
    pred : Prediction
        The predicted error as a function of theta (true or model-based).
    points : int
        Number of frequencies on the grid's log scale.

    Returns
    -------
    list of (float, numpy.ndarray)
        Predicted cost (m^2, weighted) and full theta, lowest cost first.
    """
    scored = []
    for tb in denominator_grid(pred.basis, points):
        try:
            theta = _numerator_fit(pred, tb)
        except (UnitCircleRootError, ValueError, np.linalg.LinAlgError):
            continue
        J = pred.cost(theta)
        if np.isfinite(J):
            scored.append((J, theta))
    scored.sort(key=lambda t: t[0])
    return scored
