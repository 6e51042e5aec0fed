"""Compiled (numba) passes over long signals: cascades of second-order sections and xi-derivatives.

Imported lazily (by :mod:`ratff_gym.filters` and :mod:`ratff_gym.basis` for long inputs, by
``filters.two_sided_apply`` for the IV learner's filters), so that ``import ratff_gym`` and the env's
short filters never load numba. The recursion of each row is the transposed direct
form II of ``scipy.signal.sosfilt``, term for term (numba does not fuse multiply-adds without fastmath),
so each row's output equals sosfilt's to the bit. Many rows are advanced together, one sample at a
time, with the state of each section stored row-contiguous: the rows' recursions are independent, so
the loop over them runs in SIMD lanes, where sosfilt runs one row after the other along a chain of
dependent operations. ``two_sided_rows`` / ``two_sided_row`` run the whole two-sided filter of
``ratff_gym.inversion.NoncausalFilter.apply`` (backward pass, continuation before the window, shifts,
forward pass) in one call; ``derivative_levels_into`` forms every power of xi in one pass, as
columns, rows or both.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, error_model="numpy")
def sosfilt_rows(sos, x, z0, z1, out):
    """Filter the rows of ``x`` (rows, n) through ``sos`` (n_sections, 6) with a0 = 1, from the states
    ``z0``, ``z1`` (n_sections, rows), which are left at the final states; writes ``out`` (rows, n)."""
    rows, n = x.shape
    cur = z0[0].copy()
    for k in range(n):
        for i in range(rows):
            cur[i] = x[i, k]
        _cascade_step(sos, z0, z1, cur)
        for i in range(rows):
            out[i, k] = cur[i]


@njit(cache=True, error_model="numpy")
def sosfilt_row(sos, x, z0, z1, out):
    """One row: filter ``x`` (n,) through ``sos`` (n_sections, 6) with a0 = 1 from the states ``z0``, ``z1``
    (n_sections,), which are left at the final states; writes ``out`` (n,). Short signals are the point:
    no per-call set-up beyond the dispatch (scipy's sosfilt spends more on its set-up than on a few
    thousand samples)."""
    out[:] = x
    _cascade_pass(sos, z0, z1, out, 0, x.shape[0], 1)


@njit(cache=True, error_model="numpy", inline="always")
def _cascade_step(sos, z0, z1, cur):
    """Advance every row's cascade by one sample: ``cur`` (rows,) in, the cascade's output out."""
    rows = cur.shape[0]
    for s in range(sos.shape[0]):
        b0, b1, b2, a1, a2 = sos[s, 0], sos[s, 1], sos[s, 2], sos[s, 4], sos[s, 5]
        zs0 = z0[s]
        zs1 = z1[s]
        for i in range(rows):
            c = cur[i]
            y = b0 * c + zs0[i]
            zs0[i] = b1 * c - a1 * y + zs1[i]
            zs1[i] = b2 * c - a2 * y
            cur[i] = y


@njit(cache=True, error_model="numpy")
def _causal_rows(x, sos, delay, cur, out):
    """The causal cascade ``sos`` on the rows of ``x`` (rows, n) from rest, delayed by ``delay`` >= 0
    samples (zeros in), into ``out``: the last step of ``two_sided_rows`` when x itself is the timeline."""
    rows, n = x.shape
    z0 = np.zeros((sos.shape[0], rows))
    z1 = np.zeros((sos.shape[0], rows))
    for m in range(min(delay, n)):
        for i in range(rows):
            out[i, m] = 0.0
    for k in range(n - min(delay, n)):
        for i in range(rows):
            cur[i] = x[i, k]
        _cascade_step(sos, z0, z1, cur)
        for i in range(rows):
            out[i, k + delay] = cur[i]


@njit(cache=True, error_model="numpy")
def two_sided_rows(x, delay, hold_end, ext, anti_sos, anti_unit, anti_delay, causal_sos, causal_delay, out):
    """The two-sided filter of ``ratff_gym.inversion.NoncausalFilter.apply`` on the rows of ``x`` (rows, n),
    written to ``out`` (rows, n), with the same operations in the same order (so the same numbers):

    1. the timeline: ``ext`` zeros, the first ``ahead = min(-delay, n)`` samples (an advance, delay < 0),
       then x advanced by ``ahead`` (filled with the last sample when ``hold_end``, else zeros);
    2. the anticausal cascade ``anti_sos`` (skipped when it has no sections) backward from the end, from
       the state ``anti_unit`` (n_sections, 2, the unit-step state of ``scipy.signal.sosfilt_zi``) times
       the last sample when ``hold_end`` (else from rest), its output delayed by ``anti_delay`` in
       reversed time with the first sample held;
    3. the causal cascade ``causal_sos`` forward from rest, delayed by ``causal_delay`` (zeros in); the
       last n samples of the timeline are the output.
    """
    rows, n = x.shape
    ahead = min(-delay, n) if delay < 0 else 0
    base = ext + ahead
    length = base + n
    cur = np.empty(rows)
    if base == 0 and anti_sos.shape[0] == 0:  # a causal filter: x is the timeline, no copy of it
        _causal_rows(x, causal_sos, causal_delay, cur, out)
        return
    t = np.empty((length, rows))
    for k in range(ext):
        for i in range(rows):
            t[k, i] = 0.0
    for k in range(ahead):
        for i in range(rows):
            t[ext + k, i] = x[i, k]
    for k in range(n - ahead):
        for i in range(rows):
            t[base + k, i] = x[i, k + ahead]
    for k in range(n - ahead, n):
        for i in range(rows):
            t[base + k, i] = x[i, n - 1] if hold_end else 0.0
    n_anti = anti_sos.shape[0]
    if n_anti:
        z0 = np.zeros((n_anti, rows))
        z1 = np.zeros((n_anti, rows))
        if hold_end:
            for s in range(n_anti):
                for i in range(rows):
                    z0[s, i] = anti_unit[s, 0] * t[length - 1, i]
                    z1[s, i] = anti_unit[s, 1] * t[length - 1, i]
        for k in range(length - 1, -1, -1):
            for i in range(rows):
                cur[i] = t[k, i]
            _cascade_step(anti_sos, z0, z1, cur)
            for i in range(rows):
                t[k, i] = cur[i]
    else:
        anti_delay = 0
    for m in range(min(max(causal_delay - base, 0), n)):
        for i in range(rows):
            out[i, m] = 0.0
    n_causal = causal_sos.shape[0]
    z0 = np.zeros((n_causal, rows))
    z1 = np.zeros((n_causal, rows))
    for k in range(length):
        # the delay in reversed time (an advance here) read ahead of k: the last sample held beyond the end
        j = k + anti_delay
        if j <= length - 1:
            for i in range(rows):
                cur[i] = t[j, i]
        else:
            for i in range(rows):
                cur[i] = t[length - 1, i] if hold_end else 0.0
        _cascade_step(causal_sos, z0, z1, cur)
        m = k + causal_delay - base
        if 0 <= m < n:
            for i in range(rows):
                out[i, m] = cur[i]


@njit(cache=True, error_model="numpy")
def _cascade_pass(sos, z0, z1, t, start, stop, step):
    """One row's cascade over ``t[start:stop:step]`` in place, from and to the states ``z0``, ``z1``."""
    n_sections = sos.shape[0]
    for k in range(start, stop, step):
        c = t[k]
        for s in range(n_sections):
            y = sos[s, 0] * c + z0[s]
            z0[s] = sos[s, 1] * c - sos[s, 4] * y + z1[s]
            z1[s] = sos[s, 2] * c - sos[s, 5] * y
            c = y
        t[k] = c


@njit(cache=True, error_model="numpy")
def two_sided_row(x, delay, hold_end, ext, anti_sos, anti_unit, anti_delay, causal_sos, causal_delay, out):
    """``two_sided_rows`` for one row ``x`` (n,) into ``out`` (n,): the same operations, with the states
    in scalars' reach (one row leaves no lanes to fill)."""
    n = x.shape[0]
    ahead = min(-delay, n) if delay < 0 else 0
    base = ext + ahead
    length = base + n
    t = np.empty(length)
    t[:ext] = 0.0
    t[ext:base] = x[:ahead]
    t[base : base + n - ahead] = x[ahead:]
    t[base + n - ahead :] = x[n - 1] if hold_end else 0.0
    n_anti = anti_sos.shape[0]
    if n_anti:
        z0 = np.zeros(n_anti)
        z1 = np.zeros(n_anti)
        if hold_end:
            for s in range(n_anti):
                z0[s] = anti_unit[s, 0] * t[length - 1]
                z1[s] = anti_unit[s, 1] * t[length - 1]
        _cascade_pass(anti_sos, z0, z1, t, length - 1, -1, -1)
    else:
        anti_delay = 0
    last = t[length - 1] if hold_end else 0.0
    n_causal = causal_sos.shape[0]
    z0 = np.zeros(n_causal)
    z1 = np.zeros(n_causal)
    for m in range(min(max(causal_delay - base, 0), n)):
        out[m] = 0.0
    for k in range(length):
        # the delay in reversed time (an advance here) read ahead of k: the last sample held beyond the end
        j = k + anti_delay
        c = t[j] if j <= length - 1 else last
        for s in range(n_causal):
            y = causal_sos[s, 0] * c + z0[s]
            z0[s] = causal_sos[s, 1] * c - causal_sos[s, 4] * y + z1[s]
            z1[s] = causal_sos[s, 2] * c - causal_sos[s, 5] * y
            c = y
        m = k + causal_delay - base
        if 0 <= m < n:
            out[m] = c


@njit(cache=True, error_model="numpy")
def derivative_levels_into(x, tau, slot, cols, rows, negate):
    """xi^p x for p = 0 .. slot.size - 1 in one pass over x (n,), xi = (1 - z^-1) / tau from rest: level p
    at sample k is (level p-1 at k - level p-1 at k-1) / tau, the operations of
    ``ratff_gym.basis.differentiate`` (so the same numbers). Level p goes to column ``slot[p]`` of ``cols``
    (n, len) when it has columns and to row ``slot[p]`` of ``rows`` (len, n) when it has rows (levels with
    a negative slot are not stored), the rows negated when ``negate`` (negation is exact:
    ``numpy.negative``'s numbers): the IV instruments need Psi x as columns (for A(theta) x) and as rows
    of the stacked prefilter input."""
    top = slot.shape[0] - 1
    old = np.zeros(top + 1)
    to_cols = cols.shape[1] > 0
    to_rows = rows.shape[0] > 0
    sign = -1.0 if negate else 1.0
    for k in range(x.shape[0]):
        cur = x[k]
        for p in range(top + 1):
            if p:
                new = (cur - old[p - 1]) / tau
                old[p - 1] = cur
                cur = new
            j = slot[p]
            if j >= 0:
                if to_cols:
                    cols[k, j] = cur
                if to_rows:
                    rows[j, k] = sign * cur


@njit(cache=True, error_model="numpy")
def power_response(zinv, zeros, poles, scale, delay, out):
    """|H(z)|^2 of H = gain z^-delay prod(1 - z_i/z) / prod(1 - p_i/z) at the points with 1/z = ``zinv``,
    written to ``out``, with ``scale`` = gain^2: each factor's squared magnitude multiplied in as a real
    number (no (points, roots) tables, no complex division), the points in blocks that stay in L1 with
    the loop over a block's points innermost (independent products: SIMD lanes)."""
    n = zinv.shape[0]
    block = 512
    zr = np.empty(block)
    zi = np.empty(block)
    num = np.empty(block)
    den = np.empty(block)
    for start in range(0, n, block):
        m = min(block, n - start)
        for i in range(m):
            zr[i] = zinv[start + i].real
            zi[i] = zinv[start + i].imag
            num[i] = 1.0
            den[i] = 1.0
        for j in range(zeros.shape[0]):
            rr, ri = zeros[j].real, zeros[j].imag
            for i in range(m):
                fr = 1.0 - (zr[i] * rr - zi[i] * ri)
                fi = zr[i] * ri + zi[i] * rr
                num[i] *= fr * fr + fi * fi
        for j in range(poles.shape[0]):
            rr, ri = poles[j].real, poles[j].imag
            for i in range(m):
                fr = 1.0 - (zr[i] * rr - zi[i] * ri)
                fi = zr[i] * ri + zi[i] * rr
                den[i] *= fr * fr + fi * fi
        for i in range(m):
            out[start + i] = scale * (num[i] / den[i]) * (zr[i] * zr[i] + zi[i] * zi[i]) ** delay
