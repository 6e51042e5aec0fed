"""The learner updates with N x N lifted matrices, as written in the papers: the reference that the
O(N) filter implementation is measured against. For benchmarking only.

In the lifted formulation every LTI operator on a trial of N samples is an N x N matrix: a causal filter
H (SP, SP_hat) is the lower-triangular Toeplitz matrix of its impulse response, a two-sided (stably
inverted) filter (B^-1, C^-1 = (C_fb + C_ff)^-1, the IV prefilter B^-1 C_fb C^-1) the full Toeplitz
matrix of its two-sided impulse response, and the differentiator xi = (1 - z^-1)/tau the dense
lower-bidiagonal matrix Xi, so that Psi_A x = [Xi^p1 x, Xi^p2 x, ...] and

    IV:   Phi = P_k [Psi_A w, -Psi_B e_tilde],  Z = P_k [Psi_A w_k, -Psi_B B_k^-1 A_k w_k],
          w = C_j^-1 y,  w_k = C_k^-1 r,  theta = (Z^T Phi)^-1 Z^T P_k e_tilde;
    ILC:  B_k^-1 [G Psi_A r, -Psi_B e_tilde] theta ~ B_k^-1 e_tilde (with the f rows), G = SP_hat,

all dense matrix products and a small solve. Each matrix is built the fastest way a dense
implementation can: impulse response by one O(N) filter pass, then a Toeplitz fill (O(N^2)). Matrices
that do not depend on theta (Xi, and SP_hat of the ILC model) are built once per task, outside the
timed update, like the filter implementation's own per-task caches.

The update itself is the package's own code (``IVFeedforward._update``, ``BasisILC._update`` and
``learners.nls``), run on a learner whose operators have been swapped for lifted ones: the basis'
regressors and B^-1 (``LiftedRational``), C^-1 and the prefilter (``LiftedIV``), and SP_hat (``lifted_ilc``).
The two versions therefore do the same mathematical work, iteration for iteration; only the way each
operator is applied differs.
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
from scipy.linalg import toeplitz

from learners.ilc import BasisILC
from learners.iv import IVFeedforward
from ratff_gym.basis import Rational
from ratff_gym.filters import ZpkFilter
from ratff_gym.inversion import NoncausalFilter


def matrix_gb(N: int) -> float:
    """Size of one N x N float64 matrix (GB).

    Parameters
    ----------
    N : int
        Trial length (samples).

    Returns
    -------
    float
        8 N^2 bytes in GB (1e9 bytes).
    """
    return 8.0 * N * N / 1e9


def causal_matrix(filt: ZpkFilter, N: int) -> np.ndarray:
    """Lower-triangular Toeplitz matrix of a causal filter: M x = filt.apply(x) (zero initial state).

    Parameters
    ----------
    filt : ZpkFilter
        The causal filter.
    N : int
        Trial length (samples).

    Returns
    -------
    numpy.ndarray
        Shape (N, N): the impulse response down the first column, in the filter's own units.
    """
    h = filt.apply(np.eye(1, N).ravel())
    return toeplitz(h, np.zeros(N))


def two_sided_matrix(filt: NoncausalFilter, N: int) -> np.ndarray:
    """The N x N matrix of a two-sided (stably inverted) filter on the window: M x = filt.apply(x).

    ``NoncausalFilter.apply`` is the two-sided filter restricted to the window, the input zero before it
    (its stable inversion is exact there), so M is the Toeplitz matrix of the two-sided impulse response
    h[k], k = -(N-1)..N-1 (one filter pass over a unit impulse in the middle of 2N - 1 samples). The last
    column is the response to a unit input held beyond the window (the signal at rest after the trial),
    one more filter pass.

    Parameters
    ----------
    filt : NoncausalFilter
        The two-sided filter.
    N : int
        Trial length (samples).

    Returns
    -------
    numpy.ndarray
        Shape (N, N), in the filter's own units.
    """
    impulse = np.eye(1, 2 * N - 1, N - 1).ravel()
    h = filt.apply(impulse, hold_end=False)
    M = toeplitz(h[N - 1 :], h[N - 1 :: -1])
    M[:, -1] = filt.apply(np.eye(1, N, N - 1).ravel(), hold_end=True)
    return M


def differentiator_matrix(N: int, tau: float) -> np.ndarray:
    """Xi: the lifted xi = (1 - z^-1)/tau (dense lower bidiagonal, zero before the first sample).

    Parameters
    ----------
    N : int
        Trial length (samples).
    tau : float
        The differentiator's time scale (s).

    Returns
    -------
    numpy.ndarray
        Shape (N, N): 1/tau on the diagonal, -1/tau below it (1/s).
    """
    col = np.zeros(N)
    col[0] = 1.0 / tau
    if N > 1:
        col[1] = -1.0 / tau
    return toeplitz(col, np.zeros(N))


def lifted_matrix(filt: ZpkFilter | NoncausalFilter, N: int) -> np.ndarray:
    """The lifted matrix of a causal or two-sided filter.

    Parameters
    ----------
    filt : ZpkFilter or NoncausalFilter
        The filter (:func:`two_sided_matrix` for a ``NoncausalFilter``, else :func:`causal_matrix`).
    N : int
        Trial length (samples).

    Returns
    -------
    numpy.ndarray
        Shape (N, N).
    """
    return two_sided_matrix(filt, N) if isinstance(filt, NoncausalFilter) else causal_matrix(filt, N)


class LiftedOperator:
    """A filter applied by its N x N lifted matrix (built on the first ``apply``) to signals of N samples.
    Everything else (signals of another length, roots, gain, tails, frequency response) is the filter's
    own, so code that reads them works unchanged."""

    def __init__(self, filt: ZpkFilter | NoncausalFilter, N: int):
        self.filt = filt
        self.N = int(N)
        self.matrix: np.ndarray | None = None

    def __getattr__(self, name: str):
        if name.startswith("__") or name in ("filt", "N", "matrix"):
            raise AttributeError(name)
        return getattr(self.filt, name)

    def apply(self, x: np.ndarray, **boundary) -> np.ndarray:
        """M x along the last axis (like the filters); only the filters' default boundary conditions.

        A signal of another length than N (one continued past the window) goes through the filter itself.

        Parameters
        ----------
        x : numpy.ndarray
            Signal(s), samples along the last axis.
        **boundary
            The filters' boundary keywords: none, ``hold_end=True`` or ``at_rest=False`` (the defaults).

        Returns
        -------
        numpy.ndarray
            The filtered signal(s), shape of ``x``.

        Raises
        ------
        NotImplementedError
            For any other boundary condition.
        """
        if boundary and boundary not in ({"hold_end": True}, {"at_rest": False}):
            raise NotImplementedError(f"the lifted matrix is built for the default boundary, not {boundary}")
        if self.matrix is None:
            self.matrix = lifted_matrix(self.filt, self.N)
        x = np.asarray(x, dtype=float)
        if x.shape[-1] != self.N:
            # a signal continued past the window (IV's reliability check of w): the filter itself, which
            # the N x N matrix cannot represent
            return self.filt.apply(x, **boundary)
        return self.matrix @ x if x.ndim == 1 else np.matmul(x, self.matrix.T)


class LiftedRational(Rational):
    """A rational (or polynomial) basis whose regressors are products with the dense differentiator
    matrix Xi (powers by repeated products, lowest first) and whose B(theta)^-1 is a lifted matrix (the
    last two kept, as the filter version caches its B^-1 filters)."""

    @classmethod
    def of(cls, basis: Rational, N: int) -> LiftedRational:
        """A lifted copy of ``basis``: the same powers, tau and Ts, with the N x N differentiator matrix Xi.

        Parameters
        ----------
        basis : Rational
            The basis to copy (a ``Polynomial`` too); its time scale must be known (tau or Ts set).
        N : int
            Trial length (samples).

        Returns
        -------
        LiftedRational
            The copy, Xi built (8 N^2 bytes).
        """
        out = cls(numerator=basis.numerator, denominator=basis.denominator, tau=basis.tau, Ts=basis.Ts)
        object.__setattr__(out, "N", int(N))
        object.__setattr__(out, "Xi", differentiator_matrix(int(N), out.time_scale))
        object.__setattr__(out, "_lifted", {})
        return out

    def _derivatives(self, x: np.ndarray, powers: tuple[int, ...]) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        out = np.empty(x.shape + (len(powers),))
        rows = x.reshape(-1, x.shape[-1])
        current, k = rows, 0
        for idx in np.argsort(powers):
            for _ in range(powers[idx] - k):
                current = current @ self.Xi.T
            k = powers[idx]
            out[..., idx] = current.reshape(x.shape)
        return out

    def inverse_denominator(self, theta: np.ndarray, eps: float = 1e-10) -> LiftedOperator:
        """B(theta)^-1 as a lifted operator: the filter basis' B(theta)^-1 applied by its N x N matrix.

        The operators of the last two (theta, eps) are kept, so their matrices are built once.

        Parameters
        ----------
        theta : numpy.ndarray
            Feedforward parameters, shape (n_params,).
        eps : float
            Relative size at which the filter's tails are cut (see ``NoncausalFilter``).

        Returns
        -------
        LiftedOperator
            B(theta)^-1 on signals of N samples.
        """
        key = (np.asarray(theta, dtype=float).tobytes(), eps)
        if key not in self._lifted:
            if len(self._lifted) >= 2:
                self._lifted.pop(next(iter(self._lifted)))
            self._lifted[key] = LiftedOperator(super().inverse_denominator(theta, eps), self.N)
        return self._lifted[key]


class LiftedIV(IVFeedforward):
    """``IVFeedforward`` with C^-1 (of the data and of the instruments) and the prefilter applied by
    lifted matrices, and a ``LiftedRational`` basis; made from a filter learner by :func:`lifted_iv`."""

    def controller_inverse(self, theta: np.ndarray) -> LiftedOperator:
        """(C_fb + C_ff(theta))^-1 applied by its N x N matrix.

        Parameters
        ----------
        theta : numpy.ndarray
            Feedforward parameters, shape (n_params,).

        Returns
        -------
        LiftedOperator
            The learner's two-sided filter, lifted to signals of N samples.
        """
        return LiftedOperator(super().controller_inverse(theta), self.basis.N)

    def _prefilter(self, C, theta):
        return LiftedOperator(super()._prefilter(C, theta), self.basis.N)

    def _instruments(self, theta, r, C_inv, out=None):
        return super()._instruments(theta, r, LiftedOperator(C_inv, self.basis.N), out=out)


def lifted_iv(learner: IVFeedforward, N: int, iterations: int | None = None) -> LiftedIV:
    """A lifted copy of an IV learner with its state (data so far). With ``iterations`` it runs exactly
    that many inner iterations (tolerance 0): the number the filter version took.

    Parameters
    ----------
    learner : IVFeedforward
        The filter learner (not changed).
    N : int
        Trial length (samples).
    iterations : int or None
        Inner iterations to run; None keeps the learner's own limit and tolerance.

    Returns
    -------
    LiftedIV
        The copy, with a :class:`LiftedRational` basis.
    """
    out = copy.deepcopy(learner)
    out.__class__ = LiftedIV
    out.basis = LiftedRational.of(learner.basis, N)
    if iterations is not None:
        out.max_iter, out.tol = int(iterations), 0.0
    return out


def lifted_ilc(learner: BasisILC, r: np.ndarray, iterations: int | None = None) -> BasisILC:
    """A lifted copy of a basis ILC learner: SP_hat and the basis lifted, and the per-task cache
    (Psi_A r, SP_hat Psi_A r) recomputed with them (the per-task set-up). With ``iterations`` it runs
    exactly that many Steiglitz-McBride iterations (no convergence test).

    Parameters
    ----------
    learner : BasisILC
        The filter learner (not changed).
    r : numpy.ndarray
        The task's reference (m), shape (N,).
    iterations : int or None
        Iterations to run; None keeps the learner's own limit and tolerance.

    Returns
    -------
    BasisILC
        The copy.
    """
    N = int(np.asarray(r).size)
    out = copy.deepcopy(learner)
    out.basis = LiftedRational.of(learner.basis, N)
    out.model_loop = dataclasses.replace(out.model_loop, SP=LiftedOperator(learner.model_loop.SP, N))
    out.prepare_task(np.asarray(r, dtype=float))
    if iterations is not None:
        out.max_iter, out.tol = int(iterations), -1.0
    return out


def regressors_lifted(basis: Rational, r: np.ndarray) -> np.ndarray:
    """[Psi_A r, Psi_B r] with the lifted differentiator (its matrix built inside).

    Parameters
    ----------
    basis : Rational
        The basis (its time scale must be known).
    r : numpy.ndarray
        Reference (m), shape (N,).

    Returns
    -------
    numpy.ndarray
        Shape (N, n_params): column i is xi^p_i r (m / s^p_i).
    """
    return LiftedRational.of(basis, np.asarray(r).size).regressors(r)
