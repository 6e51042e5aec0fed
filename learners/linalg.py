"""Scaled linear solves for regressor matrices whose columns span many orders of magnitude."""

from __future__ import annotations

import numpy as np


class SingularSystemError(ValueError):
    """The (instrumental-variable) normal equations are numerically singular."""


def _scales(X: np.ndarray) -> np.ndarray:
    s = np.linalg.norm(X, axis=0)
    s[s == 0] = 1.0
    return s


def scaled_lstsq(X: np.ndarray, y: np.ndarray) -> np.ndarray:
    """argmin ||y - X theta||_2 with columns of X normalised first (solved by SVD-based lstsq)."""
    s = _scales(X)
    sol, *_ = np.linalg.lstsq(X / s, y, rcond=None)
    return sol / s


def scaled_iv(Z: np.ndarray, X: np.ndarray, y: np.ndarray, max_condition: float = 1e13) -> np.ndarray:
    """Solve the instrumental-variable equations Z^T (y - X theta) = 0 with both Z and X column-scaled.

    Raises SingularSystemError when the scaled system's condition number exceeds ``max_condition``.
    """
    sx, sz = _scales(X), _scales(Z)
    M = (Z / sz).T @ (X / sx)
    cond = np.linalg.cond(M)
    if not np.isfinite(cond) or cond > max_condition:
        raise SingularSystemError(f"instrumental-variable system is singular (condition {cond:.3g})")
    return np.linalg.solve(M, (Z / sz).T @ y) / sx
