"""Scaled linear solves for regressor matrices whose columns span many orders of magnitude."""

from __future__ import annotations

import numpy as np


class SingularSystemError(ValueError):
    """The (instrumental-variable) normal equations are numerically singular."""


def _scales(X: np.ndarray, squares: np.ndarray | None = None) -> np.ndarray:
    """The 2-norms of the columns of X (1 for a zero column): ``np.linalg.norm(X, axis=0)``'s numbers (the
    same squares summed by the same reduction), without its copy of X for the conjugate; the squares go
    to ``squares`` (an array of X's shape and memory layout) when given."""
    s = np.sqrt(np.add.reduce(np.multiply(X, X, out=squares), axis=0))
    s[s == 0] = 1.0
    return s


def _buffer_like(workspace: dict | None, key: str, A: np.ndarray) -> np.ndarray | None:
    """``workspace[key]`` when it is a float64 array of A's shape and memory layout (C or F order: the
    layout numpy gives A's elementwise results, so that products of it take the same BLAS path), else a
    new such array kept there; None without a workspace or for an A in neither order."""
    if workspace is None or not (A.flags.c_contiguous or A.flags.f_contiguous):
        return None
    order = "C" if A.flags.c_contiguous else "F"
    found = workspace.get(key)
    if found is None or found.shape != A.shape or not found.flags[f"{order}_CONTIGUOUS"] or found.dtype != np.float64:
        found = workspace[key] = np.empty(A.shape, order=order)
    return found


def scaled_lstsq(X: np.ndarray, y: np.ndarray) -> np.ndarray:
    """argmin ||y - X theta||_2 with columns of X normalised first (solved by SVD-based lstsq).

    Parameters
    ----------
    X : numpy.ndarray
        Regressors, shape (n_rows, n_params).
    y : numpy.ndarray
        Target, shape (n_rows,).

    Returns
    -------
    numpy.ndarray
        theta, shape (n_params,).
    """
    s = _scales(X)
    sol, *_ = np.linalg.lstsq(X / s, y, rcond=None)
    return sol / s


def scaled_iv(Z: np.ndarray, X: np.ndarray, y: np.ndarray, max_condition: float = 1e13,
              workspace: dict | None = None) -> np.ndarray:
    """Solve the instrumental-variable equations Z^T (y - X theta) = 0 with both Z and X column-scaled.

    Raises SingularSystemError when the scaled system's condition number exceeds ``max_condition``.

    Parameters
    ----------
    Z : numpy.ndarray
        Instruments, shape (n_rows, n_params).
    X : numpy.ndarray
        Regressors, shape (n_rows, n_params).
    y : numpy.ndarray
        Target, shape (n_rows,).
    max_condition : float
        Largest condition number of the scaled system accepted.
    workspace : dict or None
        Arrays kept between calls of one shape (filled here; pass the same dict again): the scaled
        copies of Z and X are written into them instead of new arrays (the same numbers); None: new
        arrays.

    Returns
    -------
    numpy.ndarray
        theta, shape (n_params,).

    Raises
    ------
    SingularSystemError
        (a ValueError) If the scaled system is singular or worse conditioned than ``max_condition``.
    """
    sx, sz = _scales(X, _buffer_like(workspace, "squares", X)), _scales(Z, _buffer_like(workspace, "squares", Z))
    Zs = np.divide(Z, sz, out=_buffer_like(workspace, "Z", Z))  # formed once for both products
    M = Zs.T @ np.divide(X, sx, out=_buffer_like(workspace, "X", X))
    cond = np.linalg.cond(M)
    if not np.isfinite(cond) or cond > max_condition:
        raise SingularSystemError(f"instrumental-variable system is singular (condition {cond:.3g})")
    return np.linalg.solve(M, Zs.T @ y) / sx


class Anderson:
    """Anderson acceleration (type II, memory m) of a fixed-point iteration x <- g(x), in coordinates
    scaled by ``scale`` (parameters span many orders of magnitude)."""

    def __init__(self, scale: np.ndarray, m: int = 3):
        self.scale = np.where(np.asarray(scale, dtype=float) > 0, scale, 1.0)
        self.m = int(m)
        self._x: list[np.ndarray] = []
        self._g: list[np.ndarray] = []

    def reset(self) -> None:
        """Forget the history (after a rejected or failed step)."""
        self._x.clear()
        self._g.clear()

    def step(self, x: np.ndarray, gx: np.ndarray) -> np.ndarray:
        """Next iterate from the current x and g(x).

        Parameters
        ----------
        x : numpy.ndarray
            Current iterate.
        gx : numpy.ndarray
            g(x), same shape.

        Returns
        -------
        numpy.ndarray
            The next iterate (g(x) itself until two iterates are stored).
        """
        xs, gs = x / self.scale, gx / self.scale
        self._x.append(xs)
        self._g.append(gs)
        if len(self._x) > self.m + 1:
            self._x.pop(0)
            self._g.pop(0)
        if len(self._x) < 2:
            return gx.copy()
        F = np.array([g - xx for g, xx in zip(self._g, self._x, strict=True)]).T
        G = np.array(self._g).T
        dF, dG = np.diff(F, axis=1), np.diff(G, axis=1)
        gamma, *_ = np.linalg.lstsq(dF, F[:, -1], rcond=None)
        return (gs - dG @ gamma) * self.scale
