"""Compiled (numba) cascade of second-order sections for many rows of a long signal at once.

Imported lazily by :mod:`ratff_gym.filters` for inputs of several rows and at least
``filters.COMPILED_SAMPLES`` samples, so that short filters (and ``import ratff_gym``) never load numba.
The recursion of each row is the transposed direct form II of ``scipy.signal.sosfilt``, term for term
(numba does not fuse multiply-adds without fastmath), so each row's output equals sosfilt's to the bit.
The rows are advanced together, one sample at a time, with the state of each section stored row-
contiguous: the rows' recursions are independent, so the loop over them runs in SIMD lanes, where
sosfilt runs one row after the other along a chain of dependent operations.
"""

from __future__ import annotations

from numba import njit


@njit(cache=True, error_model="numpy")
def sosfilt_rows(sos, x, z0, z1, out):
    """Filter the rows of ``x`` (rows, n) through ``sos`` (n_sections, 6) with a0 = 1, from the states
    ``z0``, ``z1`` (n_sections, rows), which are left at the final states; writes ``out`` (rows, n)."""
    rows, n = x.shape
    n_sections = sos.shape[0]
    cur = z0[0].copy()
    for k in range(n):
        for i in range(rows):
            cur[i] = x[i, k]
        for s in range(n_sections):
            b0, b1, b2, a1, a2 = sos[s, 0], sos[s, 1], sos[s, 2], sos[s, 4], sos[s, 5]
            zs0 = z0[s]
            zs1 = z1[s]
            for i in range(rows):
                c = cur[i]
                y = b0 * c + zs0[i]
                zs0[i] = b1 * c - a1 * y + zs1[i]
                zs1[i] = b2 * c - a2 * y
                cur[i] = y
        for i in range(rows):
            out[i, k] = cur[i]
