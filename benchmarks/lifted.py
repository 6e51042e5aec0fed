"""The learner updates written with N x N lifted matrices, as in the papers: the reference the O(N)
filter implementation is measured against. For benchmarking only.

In the lifted formulation every LTI operator on a trial of N samples is an N x N matrix: a causal filter
H is the lower-triangular Toeplitz matrix of its impulse response, a two-sided (stably inverted) filter
the full Toeplitz matrix of its two-sided impulse response, and the differentiator xi = (1 - z^-1)/tau
the lower-bidiagonal matrix Xi, so that Psi_A x = [Xi^p1 x, Xi^p2 x, ...]. An update is then a chain
of dense matrix products and a small linear solve. Each matrix is built here the fastest way a dense
implementation can (impulse response by one O(N) filter pass, then a Toeplitz fill); the matrices that
do not depend on theta (Xi, and SP_hat of the ILC model) are built once per task, outside the timed
update, like the filter implementation's own per-task caches.

The iteration logic mirrors ``learners.iv.IVFeedforward`` (plain IV, optimal=False) and
``learners.ilc.BasisILC`` (Steiglitz-McBride iterations, optimal=False) step for step, including the
Anderson acceleration of IV, and runs a given number of inner iterations (the number the filter version
took), so that both do the same mathematical work and end at (nearly) the same theta.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import toeplitz

from learners.ilc import BasisILC
from learners.iv import ACCELERATE_BELOW, IVFeedforward
from learners.linalg import Anderson, SingularSystemError, scaled_iv, scaled_lstsq
from ratff_gym.basis import Rational
from ratff_gym.filters import ZpkFilter
from ratff_gym.inversion import NoncausalFilter, UnitCircleRootError, inverse


def matrix_gb(N: int) -> float:
    """Size of one N x N float64 matrix (GB)."""
    return 8.0 * N * N / 1e9


def causal_matrix(filt: ZpkFilter, N: int) -> np.ndarray:
    """Lower-triangular Toeplitz matrix of a causal filter: M x = filt.apply(x) (zero initial state)."""
    h = filt.apply(np.eye(1, N).ravel())
    return toeplitz(h, np.zeros(N))


def two_sided_matrix(filt: NoncausalFilter, N: int) -> np.ndarray:
    """Toeplitz matrix of a two-sided filter's impulse response (lags -(N-1) .. N-1).

    Its last column is the response to a unit input held beyond the window, the boundary condition of
    ``NoncausalFilter.apply`` (a signal at rest after the trial), so M x equals filt.apply(x) up to the
    anticausal response before the first sample, which the filter drops (signals here are at rest
    there)."""
    impulse = np.zeros(2 * N - 1)
    impulse[N - 1] = 1.0
    h = filt.apply(impulse, hold_end=False)
    M = toeplitz(h[N - 1 :], h[N - 1 :: -1])
    M[:, -1] = filt.apply(np.eye(1, N, N - 1).ravel(), hold_end=True)
    return M


def differentiator_matrix(N: int, tau: float) -> np.ndarray:
    """Xi: the lifted xi = (1 - z^-1)/tau (lower bidiagonal, zero before the first sample)."""
    col = np.zeros(N)
    col[0], col[1] = 1.0 / tau, -1.0 / tau
    return toeplitz(col, np.zeros(N))


class LiftedBasis:
    """Psi_A x and Psi_B x by products with the dense differentiator matrix Xi (one N x N matrix; the
    powers of a column by repeated products, lowest first)."""

    def __init__(self, basis: Rational, N: int):
        self.basis = basis
        self.N = int(N)
        self.Xi = differentiator_matrix(self.N, basis.time_scale)

    def derivatives(self, x: np.ndarray, powers: tuple[int, ...]) -> np.ndarray:
        """Columns Xi^p x for p in powers, shape (N, len(powers))."""
        out = np.empty((self.N, len(powers)))
        current, k = np.asarray(x, dtype=float), 0
        for idx in np.argsort(powers):
            for _ in range(powers[idx] - k):
                current = self.Xi @ current
            k = powers[idx]
            out[:, idx] = current
        return out

    def numerator(self, x: np.ndarray) -> np.ndarray:
        return self.derivatives(x, self.basis.numerator)

    def denominator(self, x: np.ndarray) -> np.ndarray:
        return self.derivatives(x, self.basis.denominator)

    def regressors(self, x: np.ndarray) -> np.ndarray:
        """[Psi_A x, Psi_B x] from one chain of products over all powers."""
        b = self.basis
        powers = tuple(sorted(set(b.numerator) | set(b.denominator)))
        cols = self.derivatives(x, powers)
        index = {p: i for i, p in enumerate(powers)}
        return cols[:, [index[p] for p in b.numerator + b.denominator]]


class InverseDenominators:
    """B(theta)^-1 as lifted matrices, the latest two kept (the filter version caches its B^-1 filters
    by theta in the same way)."""

    def __init__(self, basis: Rational, N: int):
        self.basis, self.N = basis, N
        self._cache: dict[bytes, np.ndarray] = {}

    def __call__(self, theta: np.ndarray) -> np.ndarray:
        key = np.asarray(theta, dtype=float).tobytes()
        if key not in self._cache:
            M = two_sided_matrix(self.basis.inverse_denominator(theta), self.N)
            if len(self._cache) >= 2:
                self._cache.pop(next(iter(self._cache)))
            self._cache[key] = M
        return self._cache[key]

    def feedforward(self, theta: np.ndarray, psi_a_x: np.ndarray) -> np.ndarray:
        """C_ff(theta) x = B^-1 (Psi_A x theta_A) from the numerator columns Psi_A x."""
        ta, _ = self.basis.split(theta)
        f = psi_a_x @ ta
        return self(theta) @ f if self.basis.is_rational else f


def _sqrt_weight(weight) -> np.ndarray:
    return np.sqrt(np.asarray(weight, dtype=float))


def _rows(M: np.ndarray, sw: np.ndarray) -> np.ndarray:
    return M * (sw[:, None] if sw.ndim and M.ndim == 2 else sw)


def _invertible(basis: Rational, theta: np.ndarray) -> bool:
    try:
        basis.inverse_denominator(theta)
    except (UnitCircleRootError, ValueError):
        return False
    return True


class LiftedIV:
    """The IV update of ``IVFeedforward`` (data of one trial, optimal=False) with lifted matrices.

    ``learner`` supplies only what is O(1) in N: the basis, C_fb, and the roots of C = C_fb + C_ff(theta)
    and of the prefilter B^-1 C_fb C^-1; every signal operation is a dense product."""

    def __init__(self, learner: IVFeedforward, N: int):
        self.learner = learner
        self.basis = learner.basis
        self.N = int(N)
        self.lb = LiftedBasis(self.basis, self.N)  # per task: theta-independent
        self.binv = InverseDenominators(self.basis, self.N)

    def update(self, r, e, y, theta_j, n_iter: int) -> tuple[np.ndarray, dict]:
        """theta after ``n_iter`` inner iterations from the trial (r, e, y) run at theta_j."""
        lrn, b, N, lb, binv = self.learner, self.basis, self.N, self.lb, self.binv
        sw = _sqrt_weight(lrn.weight)
        w = two_sided_matrix(lrn.controller_inverse(theta_j), N) @ y
        psi_a_w = lb.numerator(w)
        e_tilde = e + binv.feedforward(theta_j, psi_a_w)
        X = np.hstack([psi_a_w, -lb.denominator(e_tilde), e_tilde[:, None]])

        def cost(theta):
            try:
                with np.errstate(over="ignore", invalid="ignore"):
                    J = float(np.sum(np.asarray(lrn.weight) * (e_tilde - binv.feedforward(theta, psi_a_w)) ** 2))
            except UnitCircleRootError:
                return np.inf
            return J if np.isfinite(J) else np.inf

        theta, best, accel, k = np.array(theta_j, dtype=float), np.array(theta_j, dtype=float), None, 0
        best_J = cost(theta)
        for k in range(1, n_iter + 1):  # noqa: B007 (k is reported after the loop)
            C = lrn.controller_sum(theta)
            cols = X
            ta, _ = b.split(theta)
            used_iv = lrn.method == "iv" and bool(np.any(ta))
            if used_iv:  # instruments of eq. (14) from r alone
                w_k = two_sided_matrix(inverse(C), N) @ r
                psi_a_wk = lb.numerator(w_k)
                Z = [psi_a_wk]
                if b.is_rational:
                    Z.append(-lb.denominator(binv.feedforward(theta, psi_a_wk)))
                cols = np.hstack([X, *Z])
            filtered = two_sided_matrix(lrn._prefilter(C, theta), N) @ cols
            Xf, yf = filtered[:, : b.n_params], filtered[:, b.n_params]
            try:
                if used_iv:
                    new = scaled_iv(_rows(filtered[:, b.n_params + 1 :], sw), _rows(Xf, sw), _rows(yf, sw))
                else:
                    new = scaled_lstsq(_rows(Xf, sw), _rows(yf, sw))
            except (SingularSystemError, np.linalg.LinAlgError):
                break
            J = cost(new)
            if not np.all(np.isfinite(new)) or not np.isfinite(J):
                break
            change = float(np.max(np.abs(new - theta) / (np.abs(new) + 1e-300)))
            best, best_J = new.copy(), J
            if not used_iv or (accel is None and change > ACCELERATE_BELOW):
                theta = new
            else:
                accel = accel or Anderson(np.abs(new))
                theta = accel.step(theta, new)
                if b.is_rational and not _invertible(b, theta):
                    accel.reset()
                    theta = new
        return best, {"iterations": k, "predicted_cost": best_J}


class LiftedILC:
    """The update of ``BasisILC`` (Steiglitz-McBride iterations, optimal=False) with lifted matrices:
    SP_hat (of the learner's model) is the lower-triangular Toeplitz matrix G, built once per task with
    Psi_A r and G Psi_A r."""

    def __init__(self, learner: BasisILC, r: np.ndarray):
        self.learner = learner
        self.basis = learner.basis
        self.N = int(r.size)
        self.r = np.asarray(r, dtype=float)
        self.lb = LiftedBasis(self.basis, self.N)  # per task: theta-independent
        self.G = causal_matrix(learner.model_loop.SP, self.N)
        self.psi = self.lb.numerator(self.r)
        self.g_psi = self.G @ self.psi
        self.binv = InverseDenominators(self.basis, self.N)

    def update(self, e, theta_j, n_iter: int, rise_factor: float = 1.1) -> tuple[np.ndarray, dict]:
        lrn, b, G, binv = self.learner, self.basis, self.G, self.binv
        f_j = binv.feedforward(theta_j, self.psi)
        e_tilde = e + G @ f_j
        we, wf, wdf = lrn.we, lrn.wf, lrn.wdf
        sw = _sqrt_weight(we)

        def cost(theta):
            try:
                with np.errstate(over="ignore", invalid="ignore"):
                    f = binv.feedforward(theta, self.psi)
                    e_hat = e_tilde - G @ f
                    J = float(np.sum(we * e_hat**2) + wf * np.sum(f**2) + wdf * np.sum((f - f_j) ** 2))
            except UnitCircleRootError:
                return np.inf
            return J if np.isfinite(J) else np.inf

        def sm_step(theta_k):
            X = np.hstack([self.g_psi, -self.lb.denominator(e_tilde)])
            Xf = np.hstack([self.psi, np.zeros((self.N, b.n_b))])
            if b.is_rational and lrn.prefilter:
                out = binv(theta_k) @ np.hstack([X, e_tilde[:, None], Xf])
                X, y, Xf = out[:, : b.n_params], out[:, b.n_params], out[:, b.n_params + 1 :]
            else:
                y = e_tilde
            rows, rhs = [_rows(X, sw)], [y * sw]
            if wf > 0:
                rows.append(np.sqrt(wf) * Xf)
                rhs.append(np.zeros(self.N))
            if wdf > 0:
                rows.append(np.sqrt(wdf) * Xf)
                rhs.append(np.sqrt(wdf) * f_j)
            return scaled_lstsq(np.vstack(rows), np.concatenate(rhs))

        theta = np.array(theta_j, dtype=float)
        best, best_J, k = theta.copy(), cost(theta), 0
        for k in range(1, n_iter + 1):  # noqa: B007 (k is reported after the loop)
            try:
                new = sm_step(theta)
            except UnitCircleRootError:
                break
            J = cost(new)
            if not np.isfinite(J) or J > rise_factor * best_J:
                break
            theta = new
            if J < best_J:
                best, best_J = new.copy(), J
        return best, {"iterations": k, "predicted_cost": best_J}
