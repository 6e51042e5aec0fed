"""Predicted-error models and the solvers shared by the model-based learners and the oracle.

Every learner in the papers predicts the next trial's error as

    e_hat(theta) = e_tilde - G C_ff(theta) r,      e_tilde = e_j + G f_j,

where G is SP (the oracle, with the true plant) or a model of it (ILC); IV replaces G r by data
(``learners.iv``). The criterion (Bolder et al. (3)) is

    J(theta) = weight ||e_hat||^2_W + wf ||f(theta)||^2 + wdf ||f(theta) - f_j||^2.

``sm_step`` is one Steiglitz-McBride-like step of Bolder's Procedure 5 / Blanken's Procedure 1 (B^-1 of
the previous iterate frozen as a weight); ``levenberg_marquardt`` minimises J itself with an analytic
Jacobian. Everything is filtering (O(N)) and scaled least squares.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ratff_gym.basis import Rational
from ratff_gym.filters import ZpkFilter
from ratff_gym.inversion import UnitCircleRootError
from ratff_gym.kernels import single_threaded_blas

from .linalg import scaled_lstsq

#: A map of theta into an allowed set (None: no image there), for the projected descents below.
Projection = Callable[[np.ndarray], "np.ndarray | None"]


@dataclass
class Prediction:
    """Everything fixed during one update: basis, G (a causal filter), the task r, e_tilde, f_j, the
    weights, and the cached columns Psi_A r and G Psi_A r."""

    basis: Rational
    G: ZpkFilter
    r: np.ndarray
    e_tilde: np.ndarray
    f_prev: np.ndarray
    weight: float | np.ndarray = 1.0
    wf: float = 0.0
    wdf: float = 0.0
    psi_a_r: np.ndarray | None = None
    g_psi_a_r: np.ndarray | None = None
    _psi_b: tuple[np.ndarray, np.ndarray] | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.psi_a_r is None:
            self.psi_a_r = self.basis.numerator_regressors(self.r)
        if self.g_psi_a_r is None:
            self.g_psi_a_r = self.G.apply(self.psi_a_r.T).T

    def feedforward(self, theta: np.ndarray) -> np.ndarray:
        """f(theta) = B^-1 A r (two-sided).

        Parameters
        ----------
        theta : numpy.ndarray
            Feedforward parameters, shape (n_params,), in the basis' physical units.

        Returns
        -------
        numpy.ndarray
            Feedforward force f, shape (N,), N.
        """
        ta, _ = self.basis.split(theta)
        return self.basis.inverse_denominator_apply(theta, self.psi_a_r @ ta)

    def residuals(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """(e_hat, f, J) at theta; J is inf when something is not finite.

        Parameters
        ----------
        theta : numpy.ndarray
            Feedforward parameters, shape (n_params,), in the basis' physical units.

        Returns
        -------
        tuple of (numpy.ndarray, numpy.ndarray, float)
            Predicted error e_hat (N,) in m, feedforward f (N,) in N, and the criterion J (m^2).
        """
        with np.errstate(over="ignore", invalid="ignore"):
            return self._residuals_of(self.feedforward(theta))

    def _residuals_of(self, f: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """(e_hat, f, J) for the feedforward f = f(theta) (``residuals``, with f formed elsewhere)."""
        with np.errstate(over="ignore", invalid="ignore"):
            e_hat = self.e_tilde - self.G.apply(f)
            J = float(np.sum(self.weight * e_hat**2) + self.wf * np.sum(f**2)
                      + self.wdf * np.sum((f - self.f_prev) ** 2))
        return e_hat, f, (J if np.isfinite(J) else np.inf)

    def cost(self, theta: np.ndarray) -> float:
        """J(theta), inf where B(theta) cannot be inverted.

        Parameters
        ----------
        theta : numpy.ndarray
            Feedforward parameters, shape (n_params,), in the basis' physical units.

        Returns
        -------
        float
            The criterion J (m^2); inf where it is not finite or B(theta) has a root on the unit circle.
        """
        try:
            return self.residuals(theta)[2]
        except UnitCircleRootError:
            return np.inf

    def _stack(self, Xe: np.ndarray, te: np.ndarray, Xf: np.ndarray, tf: np.ndarray, Xdf: np.ndarray,
               tdf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rows sqrt(weight) [Xe | te], sqrt(wf) [Xf | tf], sqrt(wdf) [Xdf | tdf] of one least-squares problem."""
        sw = np.sqrt(np.asarray(self.weight, dtype=float))
        rows, rhs = [Xe * (sw[:, None] if sw.ndim else sw)], [te * sw]
        if self.wf > 0:
            rows.append(np.sqrt(self.wf) * Xf)
            rhs.append(np.sqrt(self.wf) * tf)
        if self.wdf > 0:
            rows.append(np.sqrt(self.wdf) * Xdf)
            rhs.append(np.sqrt(self.wdf) * tdf)
        return np.vstack(rows), np.concatenate(rhs)

    def _denominator_columns(self) -> tuple[np.ndarray, np.ndarray]:
        """(Psi_B e_tilde, Psi_B f_j): fixed during one update, so computed once."""
        if self._psi_b is None:
            b = self.basis
            self._psi_b = (b.denominator_regressors(self.e_tilde), b.denominator_regressors(self.f_prev))
        return self._psi_b

    def sm_step(self, theta_k: np.ndarray, prefilter: bool = True) -> np.ndarray:
        """Minimiser of J with B(theta)^-1 replaced by the frozen B(theta_k)^-1 (Bolder Thm 4):
        e_hat ~ B_k^-1 [e_tilde - (G Psi_A r) theta_A + (Psi_B e_tilde) theta_B], f ~ B_k^-1 Psi_A r
        theta_A and, for the change of f in the same equation-error form, f - f_j ~ B_k^-1 [Psi_A r
        theta_A - f_j - (Psi_B f_j) theta_B]; all three are exact at a fixed point theta = theta_k.
        ``prefilter=False`` drops B_k^-1 (extended FIR, Bolder IV-B). Only the terms with a positive
        weight are formed, and B_k^-1 filters all their columns in one pass.

        Parameters
        ----------
        theta_k : numpy.ndarray
            The previous iterate, shape (n_params,), whose B(theta_k)^-1 is frozen.
        prefilter : bool
            Filter the columns by B(theta_k)^-1; False gives the extended-FIR step.

        Returns
        -------
        numpy.ndarray
            The new iterate, shape (n_params,), in the basis' physical units.
        """
        b = self.basis
        n_rows, n_p = self.r.size, b.n_params
        psi_b_e, psi_b_f = self._denominator_columns()
        # one block [columns | target] per term of J, with the square root of its weight
        blocks = [(np.hstack([self.g_psi_a_r, -psi_b_e, self.e_tilde[:, None]]), np.sqrt(np.asarray(self.weight,
                                                                                                     dtype=float)))]
        if self.wf > 0:
            blocks.append((np.hstack([self.psi_a_r, np.zeros((n_rows, b.n_b + 1))]), np.sqrt(self.wf)))
        if self.wdf > 0:
            blocks.append((np.hstack([self.psi_a_r, -psi_b_f, self.f_prev[:, None]]), np.sqrt(self.wdf)))
        columns = np.hstack([blk for blk, _ in blocks])
        if prefilter and b.is_rational:
            columns = b.inverse_denominator(theta_k).apply(columns.T).T
        rows = []
        for k, (_, sw) in enumerate(blocks):
            blk = columns[:, k * (n_p + 1):(k + 1) * (n_p + 1)]
            rows.append(blk * (sw[:, None] if np.ndim(sw) else sw))
        A = np.vstack(rows)
        return scaled_lstsq(A[:, :n_p], A[:, n_p])

    def jacobian(self, theta: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(d e_hat / d theta, d f / d theta) at theta, by filtering (columns).

        Parameters
        ----------
        theta : numpy.ndarray
            Feedforward parameters, shape (n_params,).
        f : numpy.ndarray
            The feedforward f(theta), shape (N,), N (used by the denominator columns).

        Returns
        -------
        tuple of (numpy.ndarray, numpy.ndarray)
            d e_hat / d theta and d f / d theta, each shape (N, n_params) (m and N per unit of each parameter).
        """
        return _jacobians([self], theta, [f])[0]


def _jacobians(preds: list[Prediction], theta: np.ndarray, fs: list[np.ndarray]) -> list[tuple[np.ndarray, np.ndarray]]:
    """``Prediction.jacobian`` of several predictions with one basis at one theta: the columns of all of
    them filtered by B(theta)^-1 in one pass (rows filter independently, so each column is the one its
    own pass would give; one pass over many rows costs far less than a pass per few rows)."""
    b = preds[0].basis
    if not b.is_rational:
        out = []
        for pred in preds:
            df = np.hstack([pred.psi_a_r])
            out.append((-pred.G.apply(df.T).T, df))
        return out
    inv = b.inverse_denominator(theta)
    rows = np.concatenate([block for pred, f in zip(preds, fs, strict=True)
                           for block in (pred.psi_a_r.T, b.denominator_regressors(f).T)])
    filtered = inv.apply(rows)
    out, at = [], 0
    for pred in preds:
        df_a = filtered[at : at + b.n_a].T
        df_b = -filtered[at + b.n_a : at + b.n_params].T
        at += b.n_params
        df = np.hstack([df_a, df_b])
        out.append((-pred.G.apply(df.T).T, df))
    return out


def _feedforwards(preds: list[Prediction], theta: np.ndarray) -> list[np.ndarray]:
    """``Prediction.feedforward`` of several predictions with one basis at one theta, B(theta)^-1 applied
    to all of them in one pass (the same numbers as one pass each)."""
    b = preds[0].basis
    ta, _ = b.split(theta)
    filtered = b.inverse_denominator_apply(theta, np.stack([pred.psi_a_r @ ta for pred in preds]))
    return list(filtered)


def sm_iterations(pred: Prediction, theta_start: np.ndarray, max_iter: int = 30, tol: float = 1e-10,
                  prefilter: bool = True, rise_factor: float = 1.1) -> tuple[np.ndarray, dict]:
    """Procedure 5 with safeguards: stop on a relative cost change below ``tol``, after ``max_iter``
    steps, when B(theta) can no longer be inverted, or when the cost rises above ``rise_factor`` times
    the best; returns the best iterate and a record of what happened.

    Parameters
    ----------
    pred : Prediction
        The fixed data of this update.
    theta_start : numpy.ndarray
        First iterate, shape (n_params,).
    max_iter : int
        Largest number of steps (1 for a polynomial basis or ``prefilter=False``).
    tol : float
        Relative change of the predicted cost below which the iteration has converged.
    prefilter : bool
        Passed to :meth:`Prediction.sm_step`.
    rise_factor : float
        Stop when a step's predicted cost exceeds this multiple of the best.

    Returns
    -------
    tuple of (numpy.ndarray, dict)
        The best iterate and a record with ``iterations``, ``status`` and ``predicted_cost`` (m^2).
    """
    with single_threaded_blas():  # tall, thin least squares: threads only contend for the cores
        return _sm_iterations(pred, theta_start, max_iter, tol, prefilter, rise_factor)


def _sm_iterations(pred: Prediction, theta_start: np.ndarray, max_iter: int, tol: float, prefilter: bool,
                   rise_factor: float) -> tuple[np.ndarray, dict]:
    """The loop of ``sm_iterations``."""
    theta = np.array(theta_start, dtype=float)
    best_theta, best_J = theta.copy(), pred.cost(theta)
    status, k = "max_iter", 0
    if not pred.basis.is_rational or not prefilter:
        max_iter = 1
    for k in range(1, max_iter + 1):  # noqa: B007 (k is reported after the loop)
        try:
            new = pred.sm_step(theta, prefilter)
        except UnitCircleRootError:
            status = "stopped: B(theta) has a root on the unit circle"
            break
        J = pred.cost(new)
        if not np.isfinite(J) or J > rise_factor * best_J:
            status = f"stopped: step raised the predicted cost ({J:.3g} > {best_J:.3g})"
            break
        change = abs(best_J - J) / max(best_J, 1e-300)
        theta = new
        if J < best_J:
            best_theta, best_J = new.copy(), J
        if change < tol:
            status = "converged"
            break
    else:
        status = "converged" if max_iter == 1 else "max_iter"
    return best_theta, {"iterations": k, "status": status, "predicted_cost": best_J}


def _damped_descent(theta: np.ndarray, J: float, state, linearise, evaluate, max_iter: int,
                    tol: float, project: Projection | None = None) -> tuple[np.ndarray, dict]:
    """The Levenberg-Marquardt loop shared by the solvers below: ``linearise(theta, state)`` gives a
    function lam -> step (None if that damped system is singular), ``evaluate(theta)`` gives (J, state);
    a step is taken only if it lowers J (lam / 3), otherwise lam grows 5x until 1e10. ``project`` (if
    given) maps every candidate theta + step into an allowed set before it is evaluated, or gives None
    where it has no image there (that step is refused): a projected descent, whose iterates stay in the
    set and can slide along its boundary."""
    lam, k, status = 1e-6, 0, "max_iter"
    if state is None:
        return theta, {"lm_iterations": 0, "lm_status": "stopped: B(theta) cannot be inverted at the start",
                       "predicted_cost": J}
    for k in range(1, max_iter + 1):  # noqa: B007 (k is reported after the loop)
        damped_step = linearise(theta, state)
        improved = False
        while lam < 1e10:
            step = damped_step(lam)
            if step is None:
                lam *= 5
                continue
            cand = theta + step if project is None else project(theta + step)
            if cand is None:
                lam *= 5
                continue
            J_c, state_c = evaluate(cand)
            if J_c < J:
                gain_rel = (J - J_c) / abs(J)
                theta, J, state = cand, J_c, state_c
                lam = max(lam / 3, 1e-12)
                improved = True
                break
            lam *= 5
        if not improved:
            status = "converged: no step lowers the cost"
            break
        if gain_rel < tol:
            status = "converged"
            break
    return theta, {"lm_iterations": k, "lm_status": status, "predicted_cost": J}


def levenberg_marquardt(pred: Prediction, theta_start: np.ndarray, max_iter: int = 50,
                        tol: float = 1e-12,
                        project: Projection | None = None) -> tuple[np.ndarray, dict]:
    """Minimise J by Levenberg-Marquardt with the analytic Jacobian and scaled columns; only steps
    that lower J are taken.

    Parameters
    ----------
    pred : Prediction
        The fixed data of this update.
    theta_start : numpy.ndarray
        First iterate, shape (n_params,).
    max_iter : int
        Largest number of Jacobian evaluations.
    tol : float
        Relative decrease of J below which the iteration has converged.
    project : callable, optional
        theta -> theta in an allowed set (None: no image there, the step is refused), applied to every
        candidate step (``theta_start`` should lie in the set); None: unconstrained.

    Returns
    -------
    tuple of (numpy.ndarray, dict)
        The final theta and a record with ``lm_iterations``, ``lm_status`` and ``predicted_cost`` (m^2).

    Raises
    ------
    UnitCircleRootError
        If B(theta_start) cannot be inverted.
    """

    def evaluate(theta):
        try:
            e_hat, f, J = pred.residuals(theta)
        except UnitCircleRootError:
            return np.inf, None
        return J, (e_hat, f)

    def linearise(theta, state):
        e_hat, f = state
        de, df = pred.jacobian(theta, f)
        A, rhs = pred._stack(-de, e_hat, -df, -f, -df, pred.f_prev - f)
        s = np.linalg.norm(A, axis=0)
        s[s == 0] = 1.0
        As = A / s

        def damped_step(lam):
            M = np.vstack([As, np.sqrt(lam) * np.eye(As.shape[1])])
            step, *_ = np.linalg.lstsq(M, np.concatenate([rhs, np.zeros(As.shape[1])]), rcond=None)
            return step / s
        return damped_step

    theta = np.array(theta_start, dtype=float)
    with single_threaded_blas():  # tall, thin products and solves: threads only contend for the cores
        e_hat, f, J = pred.residuals(theta)
        return _damped_descent(theta, J, (e_hat, f), linearise, evaluate, max_iter, tol, project)


def cross_cost(pred_a: Prediction, pred_b: Prediction, theta: np.ndarray) -> float:
    """<e_hat_a, e_hat_b>_we at theta for two predictions from data with independent noise: an unbiased
    estimate of the noise-free ||e||^2_we (inf where B(theta) cannot be inverted).

    Parameters
    ----------
    pred_a, pred_b : Prediction
        Predictions built from two data sets with independent noise.
    theta : numpy.ndarray
        Feedforward parameters, shape (n_params,).

    Returns
    -------
    float
        The cross cost (m^2); inf where it is not finite or B(theta) cannot be inverted.
    """
    return _cross_residuals(pred_a, pred_b, theta)[0]


def _cross_residuals(pred_a: Prediction, pred_b: Prediction, theta: np.ndarray):
    """(cross cost, (e_a, f_a, e_b, f_b)) at theta; (inf, None) where B(theta) cannot be inverted."""
    try:
        with np.errstate(over="ignore", invalid="ignore"):
            if pred_a.basis is pred_b.basis:
                f_a, f_b = _feedforwards([pred_a, pred_b], theta)
                (e_a, f_a, _), (e_b, f_b, _) = pred_a._residuals_of(f_a), pred_b._residuals_of(f_b)
            else:
                (e_a, f_a, _), (e_b, f_b, _) = pred_a.residuals(theta), pred_b.residuals(theta)
            J = float(np.sum(pred_a.weight * e_a * e_b))
    except UnitCircleRootError:
        return np.inf, None
    return (J if np.isfinite(J) else np.inf), (e_a, f_a, e_b, f_b)


def cross_levenberg_marquardt(pred_a: Prediction, pred_b: Prediction, theta_start: np.ndarray,
                              max_iter: int = 50, tol: float = 1e-12,
                              project: Projection | None = None) -> tuple[np.ndarray, dict]:
    """Minimise the cross cost <e_hat_a, e_hat_b>_we (``cross_cost``) by damped Gauss-Newton steps.

    With e_a ~ a + D_a d and e_b ~ b + D_b d the cross cost is <a, b> + g^T d + d^T H d with
    g = D_a^T b + D_b^T a and H = (D_a^T D_b + D_b^T D_a) / 2; each step solves (H + lam I) d = -g / 2 in
    scaled columns and is taken only if it lowers the cross cost. Squares of one data set would carry
    the noise energy ||C_ff(theta) n_w||^2, which depends on theta and biases the minimiser; the cross
    product of independent data sets has no such term. Only weight is used (wf = wdf = 0).

    Parameters
    ----------
    pred_a, pred_b : Prediction
        Predictions built from two data sets with independent noise.
    theta_start : numpy.ndarray
        First iterate, shape (n_params,).
    max_iter : int
        Largest number of linearisations.
    tol : float
        Relative decrease of the cross cost below which the iteration has converged.
    project : callable, optional
        theta -> theta in an allowed set, applied to every candidate step (as for
        :func:`levenberg_marquardt`); None: unconstrained.

    Returns
    -------
    tuple of (numpy.ndarray, dict)
        The final theta and a record with ``lm_iterations``, ``lm_status`` and ``predicted_cost`` (m^2).
    """
    weight = np.asarray(pred_a.weight, dtype=float)

    def evaluate(theta):
        return _cross_residuals(pred_a, pred_b, theta)

    def linearise(theta, state):
        e_a, f_a, e_b, f_b = state
        if pred_a.basis is pred_b.basis:
            (D_a, _), (D_b, _) = _jacobians([pred_a, pred_b], theta, [f_a, f_b])
        else:
            D_a, D_b = pred_a.jacobian(theta, f_a)[0], pred_b.jacobian(theta, f_b)[0]
        s = np.sqrt(np.linalg.norm(D_a, axis=0) * np.linalg.norm(D_b, axis=0))
        s[s == 0] = 1.0
        D_a, D_b = D_a / s, D_b / s
        W_a = D_a * (weight[:, None] if weight.ndim else weight)
        W_b = D_b * (weight[:, None] if weight.ndim else weight)
        g = W_a.T @ e_b + W_b.T @ e_a
        H = W_a.T @ D_b
        H = 0.5 * (H + H.T)

        def damped_step(lam):
            try:
                return np.linalg.solve(H + lam * np.eye(H.shape[0]), -0.5 * g) / s
            except np.linalg.LinAlgError:
                return None
        return damped_step

    theta = np.array(theta_start, dtype=float)
    with single_threaded_blas():  # tall, thin products and solves: threads only contend for the cores
        J, state = evaluate(theta)
        return _damped_descent(theta, J, state, linearise, evaluate, max_iter, tol, project)


class TrialTrustRegion:
    """A trial-level Levenberg-Marquardt rule for the weight W_df = mu * scale on the change of f.

    After each trial it compares the cost the model predicted for the theta just applied (J_pred,
    computed from the data of the base trial, cost J_base) with the cost the trial measured (J_meas),
    allowing ``tol`` (m^2) for the measurement noise of two trials:

    - ``J_meas > J_base + tol`` (the trial is worse than the one it started from): *step back* -- the
      next update starts again from the base trial's data, with mu x ``tighten`` (at least ``restart``);
    - otherwise the trial becomes the new base and the agreement is the share of the predicted decades
      achieved, ``alpha = log(J_base / J_meas) / log(J_base / J_pred)``: ``alpha >= agree`` loosens
      (mu / ``loosen``; below ``floor`` mu becomes 0, Bolder's plain update), ``alpha < poor`` tightens,
      anything in between keeps mu. A prediction whose improvement is within ``tol`` (a stall)
      divides mu by 10.
    - mu never goes below ``model_floor`` x ``eps2``, a measured lower bound on the squared relative
      model error: that of the latest step that agreed, at least that of any step that failed
      (``follow_latest=False``: the largest measured on the task). A
      proposal is bounded with the error measured at its own size (``model_error``, ``robust_cost``);
      ``learners.ilc.BasisILC`` gives the reasoning.

    ``adaptive=False`` keeps mu = ``start`` for ever (the papers' fixed W_df). mu and every factor are
    relative to ``scale`` (m^2 / N^2 units of W_df per unit mu)."""

    def __init__(self, scale: float, start: float, adaptive: bool = True, loosen: float = 100.0,
                 tighten: float = 10.0, agree: float = 0.8, poor: float = 0.25, floor: float = 1e-6,
                 restart: float = 1e-4, model_floor: float = 1.0,
                 follow_latest: bool = True):
        self.scale, self.start, self.adaptive = float(scale), float(start), bool(adaptive)
        self.loosen, self.tighten, self.agree, self.poor = float(loosen), float(tighten), float(agree), float(poor)
        self.floor, self.restart = float(floor), float(restart)
        self.model_floor, self.follow_latest = float(model_floor), bool(follow_latest)
        self.reset()

    def reset(self) -> None:
        """Back to mu = start (a new task)."""
        self.mu = self.start
        self.eps2 = 0.0
        self.eps2_failed = 0.0
        self.eps2_response = 0.0
        self.eps2_response_failed = 0.0
        self._measured: list[tuple[float, float, float]] = []

    @property
    def wdf(self) -> float:
        """The current W_df."""
        return self.mu * self.scale

    def narrow(self) -> None:
        """mu x tighten (from 0: ``restart``)."""
        self.mu = max(self.mu * self.tighten, self.restart)

    def widen(self) -> None:
        """mu / loosen; below ``floor`` mu becomes 0."""
        self.mu = self.mu / self.loosen
        if self.mu < self.floor:
            self.mu = 0.0

    def judge(self, J_base: float, J_pred: float, J_meas: float, tol: float, eps2: float = np.nan,
              step_energy: float = np.nan, eps2_response: float = np.nan) -> str:
        """Update mu (and the model-error estimates) from one trial; returns the verdict (see ``_judge``).

        ``eps2`` is the squared relative model error measured along the step just tried, of energy
        ``step_energy`` = ||f - f_base||^2 / max(weight) (N^2; nan: not measured, e.g. a step within the
        noise). A step that agreed is remembered with its energy (``model_error``); the error of a step
        that failed is kept for every later step of the task (``failed``).

        Parameters
        ----------
        J_base : float
            Measured cost of the base trial, m^2.
        J_pred : float
            Cost the model predicted for the theta just applied, m^2.
        J_meas : float
            Cost the trial measured, m^2.
        tol : float
            Allowance for the measurement noise of two trials, m^2.
        eps2 : float
            Squared relative model error along the step (dimensionless); nan if not measured.
        step_energy : float
            ||f - f_base||^2 / max(weight), N^2; nan if not measured.
        eps2_response : float
            The squared relative error of the step's response, ||e_meas - e_hat||^2 / ||SP_hat (f - f_base)||^2
            (dimensionless; ``response_error``); nan if not measured.

        Returns
        -------
        str
            One of "fixed", "step back", "widen (stalled)", "loosen", "tighten", "keep".
        """
        verdict = self._judge(J_base, J_pred, J_meas, tol)
        if self.adaptive and np.isfinite(eps2):
            response = float(eps2_response) if np.isfinite(eps2_response) else np.nan
            if verdict == "step back":
                self.failed(eps2, response)
            else:
                self.eps2 = max(eps2, self.eps2_failed if self.follow_latest else self.eps2)
                if np.isfinite(response):
                    self.eps2_response = max(response, self.eps2_response_failed if self.follow_latest
                                             else self.eps2_response)
                if np.isfinite(step_energy):
                    self._measured.append((float(step_energy), float(eps2), response))
        if self.adaptive and verdict == "loosen" and self.model_floor > 0 and np.isfinite(eps2):
            # a step that agreed with its prediction and measured the model error along itself: the
            # floor W_df = eps2 scale covers that error, so loosen straight to it (the robust check
            # still bounds the next step), not by one factor ``loosen`` per trial
            self.mu = 0.0
        if self.adaptive:
            self.mu = max(self.mu, self.model_floor * self.eps2)
        return verdict

    def failed(self, eps2: float, eps2_response: float = np.nan) -> None:
        """A step with squared relative model error ``eps2`` raised the cost: from now on no step of the
        task is judged with a smaller model error.

        Parameters
        ----------
        eps2 : float
            Squared relative model error of the failed step (dimensionless); nan is ignored.
        eps2_response : float
            The squared relative error of its response (``judge``); nan is ignored.
        """
        if np.isfinite(eps2):
            self.eps2_failed = max(self.eps2_failed, float(eps2))
            self.eps2 = max(self.eps2, self.eps2_failed)
        if np.isfinite(eps2_response):
            self.eps2_response_failed = max(self.eps2_response_failed, float(eps2_response))
            self.eps2_response = max(self.eps2_response, self.eps2_response_failed)

    def model_error(self, step_energy: float) -> float:
        """The squared relative model error a step of energy ``step_energy`` (N^2) is judged with: the
        largest measured along any step of the task that was no larger, at least the latest estimate
        ``eps2`` (which includes the errors of failed steps). Model errors grow with the size of the
        step (a large step reaches the frequencies and modes where the model is least accurate), so a
        step as large as an early one gets the early, larger error and a small late step the error
        measured at its own size.

        Parameters
        ----------
        step_energy : float
            ||f - f_base||^2 / max(weight) of the step, N^2.

        Returns
        -------
        float
            Squared relative model error (dimensionless).
        """
        same_size = [e for E, e, _ in self._measured if E <= step_energy]
        return max([self.eps2, *same_size])

    def response_error(self, step_energy: float) -> float:
        """As ``model_error``, for the relative error of the response: the largest
        ||e_meas - e_hat||^2 / ||SP_hat df||^2 measured along any step of the task no larger than
        ``step_energy`` (N^2), at least the latest (and that of any failed step).

        Parameters
        ----------
        step_energy : float
            ||f - f_base||^2 / max(weight) of the step, N^2.

        Returns
        -------
        float
            Squared relative error of the response (dimensionless).
        """
        same_size = [e for E, _, e in self._measured if E <= step_energy and np.isfinite(e)]
        return max([self.eps2_response, *same_size])

    def robust_cost(self, J_pred: float, step_energy: float, response_energy: float | None = None) -> float:
        """(sqrt(J_pred) + eps sqrt(scale ||f - f_base||^2))^2: the predicted cost plus the largest effect a
        relative model error eps (``model_error(step_energy)``) can have on the step (triangle
        inequality); ``step_energy`` is ||f - f_base||^2 / max(weight) (N^2). Given the step's predicted
        response ``response_energy`` = max(weight) ||SP_hat df||^2 (m^2), the bound is that of a relative
        error of the response instead: (sqrt(J_pred) + eps_r sqrt(response_energy))^2 with eps_r^2 =
        ``response_error(step_energy)``.

        Parameters
        ----------
        J_pred : float
            Predicted cost of the step, m^2.
        step_energy : float
            ||f - f_base||^2 / max(weight), N^2.
        response_energy : float or None
            max(weight) ||SP_hat (f - f_base)||^2, m^2; None: the bound by the largest gain of SP_hat.

        Returns
        -------
        float
            The bounded cost, m^2.
        """
        if response_energy is not None:
            eps2 = self.response_error(step_energy)
            return float((np.sqrt(J_pred) + np.sqrt(eps2 * response_energy)) ** 2)
        eps2 = self.model_error(step_energy)
        return float((np.sqrt(J_pred) + np.sqrt(eps2 * self.scale * step_energy)) ** 2)

    def can_narrow(self, step_energy: float = 0.0) -> bool:
        """Whether mu is still below the model-error floor ``model_floor * model_error(step_energy)``.

        Parameters
        ----------
        step_energy : float
            ||f - f_base||^2 / max(weight) of the step, N^2.

        Returns
        -------
        bool
            True if the rule is adaptive and mu may still be raised to the floor.
        """
        return self.adaptive and self.mu < self.model_floor * self.model_error(step_energy)

    def _judge(self, J_base: float, J_pred: float, J_meas: float, tol: float) -> str:
        """Update mu from one trial; returns the verdict: 'fixed', 'step back', 'loosen', 'tighten',
        'keep' or 'keep (within noise)'."""
        if not self.adaptive:
            return "fixed"
        if not np.isfinite(J_meas) or J_meas > J_base + tol:
            self.narrow()
            return "step back"
        if not J_base - J_pred > tol:
            # the model predicts no gain beyond the noise: widen by one decade, so that a tight W_df
            # cannot freeze the iteration (the model-error floor still bounds it)
            self.mu = self.mu / 10 if self.mu / 10 >= self.floor else 0.0
            return "widen (stalled)"
        tiny = max(tol, 1e-300)
        alpha = np.log(J_base / max(J_meas, tiny)) / np.log(J_base / max(J_pred, tiny))
        if alpha >= self.agree:
            self.widen()
            return "loosen"
        if alpha < self.poor:
            self.narrow()
            return "tighten"
        return "keep"


def noise_tolerance(J: float, per_sample: float, n: int, sigmas: float = 5.0) -> float:
    """Tolerance (m^2) for comparing the costs of two trials with independent measurement noise:
    ``sigmas`` standard deviations of the difference of their noise terms, for a noise-free cost J and
    a weighted noise variance per sample ``per_sample`` (m^2) over n samples (white-noise estimate:
    var ||n_1||^2 - ||n_2||^2 = 4 n q^2, the cross terms 2 <e, n_1 - n_2> add 8 q J).

    Parameters
    ----------
    J : float
        Noise-free (or estimated) cost, m^2.
    per_sample : float
        Weighted noise variance per sample q, m^2 (negative values count as 0).
    n : int
        Number of samples.
    sigmas : float
        Number of standard deviations.

    Returns
    -------
    float
        The tolerance, m^2.
    """
    q = max(float(per_sample), 0.0)
    return sigmas * float(np.sqrt(4 * n * q * q + 8 * q * max(J, 0.0)))
