"""The best theta the env's basis allows, found with the true plant: for evaluation only, never a
learner. Polynomial basis: exact linear least squares. Rational basis: Levenberg-Marquardt with an
analytic Jacobian from several starts (Steiglitz-McBride, extended FIR and the polynomial solution
mapped into the rational basis, plus perturbations of the best), so that each learner's cost can be
reported as a ratio to the best its basis allows."""

from __future__ import annotations

import numpy as np

from ratff_gym.basis import Rational

from .linalg import scaled_lstsq
from .nls import Prediction, levenberg_marquardt, sm_iterations


def _true_prediction(env) -> Prediction:
    u = env.unwrapped
    loop = u._runner.loop  # the true plant: allowed here, and only here
    r = u.reference
    return Prediction(u.basis, loop.SP, r, u._task.Sr, np.zeros_like(r), u.weight)


def oracle(env, starts: int = 6, seed: int = 0) -> tuple[np.ndarray, float]:
    """(theta, cost): the minimiser of the noise-free ||e||_W^2 on the env's current task and its cost."""
    u = env.unwrapped
    if not isinstance(u.basis, Rational):
        raise ValueError("oracle needs a Polynomial or Rational basis")
    pred = _true_prediction(env)
    b = u.basis
    if not b.is_rational:
        sw = np.sqrt(np.asarray(u.weight, dtype=float))
        X = pred.g_psi_a_r * (sw[:, None] if sw.ndim else sw)
        theta = scaled_lstsq(X, pred.e_tilde * sw)
        return theta, pred.cost(theta)
    candidates = []
    zero = np.zeros(b.n_params)
    sm, _ = sm_iterations(pred, zero, max_iter=50, tol=1e-13)
    candidates.append(sm)
    efir, _ = sm_iterations(pred, zero, prefilter=False)
    candidates.append(efir)
    candidates.append(_polynomial_start(pred))
    results = []
    for c in candidates:
        theta, _ = levenberg_marquardt(pred, c, max_iter=100, tol=1e-14)
        results.append((pred.cost(theta), theta))
    rng = np.random.default_rng(seed)
    best_J, best = min(results, key=lambda t: t[0])
    for _ in range(starts):
        trial = best * (1 + 0.3 * rng.standard_normal(best.size))
        theta, _ = levenberg_marquardt(pred, trial, max_iter=100, tol=1e-14)
        J = pred.cost(theta)
        if J < best_J:
            best_J, best = J, theta
    return best, best_J


def _polynomial_start(pred: Prediction) -> np.ndarray:
    """The least-squares fit of the numerator alone (B = 1) as a start."""
    b = pred.basis
    ta = scaled_lstsq(pred.g_psi_a_r, pred.e_tilde)
    return np.concatenate([ta, np.zeros(b.n_b)])
