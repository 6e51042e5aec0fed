"""Compiled (numba) kernels of one trial: f = C_ff(theta) r, the loop and the cost in two passes.

Imported lazily by :mod:`ratff_gym.kernels` (numba's import and the first compile are not paid by
``import ratff_gym``); compiled functions are cached on disk (``cache=True``) so later processes load them.

Second-order sections are rows ``[b0, b1, b2, a1, a2]`` of

    H(z) = (b0 + b1 z^-1 + b2 z^-2) / (1 + a1 z^-1 + a2 z^-2),

run in transposed direct form II (the form of ``scipy.signal.sosfilt``). Filter states whose magnitude
falls below ``FLUSH_THRESHOLD`` are set to zero every ``FLUSH_EVERY`` samples, so that a state decaying
after the move has ended never enters the subnormal range, where arithmetic is 20-50x slower, on any CPU.
"""

from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

# NumPy's ziggurat tables for the standard normal (numpy/random/src/distributions/ziggurat_constants.h) as
# numba ships them for its own Generator support (a private module: a numba without it leaves the noise
# to NumPy, the same numbers at half the rate); tests/test_kernels.py checks the draws bit for bit
try:
    from numba.np.random._constants import fi_double, ki_double, wi_double, ziggurat_nor_inv_r, ziggurat_nor_r
    HAS_COMPILED_NORMAL = True
except ImportError:  # pragma: no cover - numba >= 0.59 has it
    HAS_COMPILED_NORMAL = False

from . import kernels

#: States below this magnitude are zeroed (far below anything physical: metres, newtons).
FLUSH_THRESHOLD = 1e-200
#: Samples between two flushes of the filter states. From 1e-200 to the subnormal range (2.2e-308) a
#: state needs 108 decades, which a pole of magnitude > 0.38 cannot fall in 256 samples.
FLUSH_EVERY = 256

MODE_RATIONAL = 0  # f = B(theta)^-1 (Psi_A r) theta_A (anticausal part backward, causal part forward)
MODE_LINEAR = 1  # f = (Psi r) theta and SP f = (SP Psi r) theta from the task's cache
MODE_FREE = 2  # f = theta (a signal of N samples)


#: B(theta)^-1 of one row from its roots (kernels._row_sections), compiled from the same source: the
#: single env runs it in plain Python (nothing to compile for a first trial), the batch compiled
_row_sections = njit(cache=True)(kernels._row_sections)


@njit(cache=True)
def binv_sections(xi, count, lead, tau, stable_inversion, ext_cap, sections, info):
    """Sections of B(theta)^-1 for each row from the roots of B in xi (``kernels._row_sections`` per
    row, compiled); the arguments and outputs of ``kernels.inverse_denominators``' set-up.

    Parameters
    ----------
    xi : numpy.ndarray
        Roots of B per row (complex, (rows, m), closed under conjugation), the first ``count[i]`` in use.
    count : numpy.ndarray
        Roots in use per row, int64 of shape (rows,).
    lead : numpy.ndarray
        Leading coefficient of B per row, shape (rows,).
    tau, stable_inversion, ext_cap
        As for ``kernels._row_sections`` (the basis' time scale in s, whether anti-stable poles go to the
        anticausal part, the most samples the backward continuation may take).
    sections : numpy.ndarray
        Output, (2, rows, M, 5), filled with identity sections [1, 0, 0, 0, 0] by the caller: [0] the
        causal, [1] the anticausal sections of each row; M >= (max(count) + 1) // 2 and >= 1.
    info : numpy.ndarray
        Output, (9, rows): the gain, n_pre, n_post, n_ext, tail, 1.0 for an anti-stable pole, the status
        and the offending pole (re, im) of ``kernels._row_sections``.

    Returns
    -------
    tuple of int
        The most causal and anticausal sections any row needs (at least 1).
    """
    mc = ma = 1
    for i in range(xi.shape[0]):
        status, bad, gain, n_pre, n_post, n_ext, tail, unstable, causal, anti = _row_sections(
            xi[i], count[i], lead[i], tau, stable_inversion, ext_cap)
        mc, ma = max(mc, len(causal)), max(ma, len(anti))
        info[0, i], info[1, i], info[2, i], info[3, i], info[4, i] = gain, n_pre, n_post, n_ext, tail
        info[5, i], info[6, i], info[7, i], info[8, i] = 1.0 if unstable else 0.0, status, bad.real, bad.imag
        if status == 0:
            for j in range(len(causal)):
                for c in range(5):
                    sections[0, i, j, c] = causal[j][c]
            for j in range(len(anti)):
                for c in range(5):
                    sections[1, i, j, c] = anti[j][c]
    return mc, ma


def _bitgen_call(tyctx, bitgen, slot, return_type):
    """Typing and code of a call of one function pointer of NumPy's ``bitgen_t`` (numpy/random/bitgen.h:
    ``{void *state; uint64_t (*next_uint64)(void *); uint32_t (*next_uint32)(void *); double
    (*next_double)(void *); ...}``), ``bitgen`` its address as an integer: ``fn = bitgen[slot]``,
    ``fn(bitgen[0])`` (what numba's own Generator methods do with the same pointers)."""
    sig = return_type(bitgen)

    def codegen(context, builder, signature, args):
        void_ptr = cgutils.voidptr_t
        table = builder.inttoptr(args[0], void_ptr.as_pointer())
        state = builder.load(cgutils.gep(builder, table, 0))
        fnty = ir.FunctionType(context.get_value_type(return_type), (void_ptr,))
        fn = builder.bitcast(builder.load(cgutils.gep(builder, table, slot)), fnty.as_pointer())
        return builder.call(fn, (state,))

    return sig, codegen


@intrinsic
def _next_uint64(tyctx, bitgen):
    """``bitgen->next_uint64(bitgen->state)`` of the ``bitgen_t`` at address ``bitgen`` (int64)."""
    return _bitgen_call(tyctx, bitgen, 1, types.uint64)


@intrinsic
def _next_double(tyctx, bitgen):
    """``bitgen->next_double(bitgen->state)`` of the ``bitgen_t`` at address ``bitgen`` (int64)."""
    return _bitgen_call(tyctx, bitgen, 3, types.float64)


@njit(cache=True)
def _standard_normal(bitgen):
    """One standard normal from the ``bitgen_t`` at address ``bitgen``: NumPy's ``random_standard_normal``
    (numpy/random/src/distributions/distributions.c, the ziggurat of ``Generator.standard_normal``)
    line for line, so the same numbers and the same state of the bit generator afterwards."""
    while True:
        r = _next_uint64(bitgen)
        idx = r & 0xFF
        r >>= 8
        sign = r & 0x1
        rabs = (r >> 1) & 0x000FFFFFFFFFFFFF
        x = rabs * wi_double[idx]
        if sign & 0x1:
            x = -x
        if rabs < ki_double[idx]:
            return x  # 99.3 % of the draws
        if idx == 0:
            while True:  # the tail beyond ziggurat_nor_r (1 - U: never log(0))
                xx = -ziggurat_nor_inv_r * np.log1p(-_next_double(bitgen))
                yy = -np.log1p(-_next_double(bitgen))
                if yy + yy > xx * xx:
                    return -(ziggurat_nor_r + xx) if (rabs >> 8) & 0x1 else ziggurat_nor_r + xx
        elif (fi_double[idx - 1] - fi_double[idx]) * _next_double(bitgen) + fi_double[idx] < np.exp(-0.5 * x * x):
            return x


@njit(cache=True)
def standard_normal_rows(bitgens, out):
    """``out[i] = Generator.standard_normal(out.shape[1])`` of the generator whose bit generator's
    ``bitgen_t`` is at address ``bitgens[i]``, for every row, in one call (no per-generator unboxing).

    Parameters
    ----------
    bitgens : numpy.ndarray
        int64 addresses of the rows' ``bitgen_t`` structs (``bit_generator.ctypes.bit_generator``), shape
        (rows,); the generators must stay alive during the call. A generator may appear in several rows:
        its rows are drawn in row order.
    out : numpy.ndarray
        float64, shape (rows, n), overwritten.
    """
    for i in range(out.shape[0]):
        bitgen = bitgens[i]
        for j in range(out.shape[1]):
            out[i, j] = _standard_normal(bitgen)


@njit(cache=True, error_model="numpy")
def _section_chain(sec, z, x):
    """Push one sample x through the cascade ``sec`` with states ``z`` (updated); return the output."""
    for s in range(sec.shape[0]):
        y = sec[s, 0] * x + z[s, 0]
        z[s, 0] = sec[s, 1] * x - sec[s, 3] * y + z[s, 1]
        z[s, 1] = sec[s, 2] * x - sec[s, 4] * y
        x = y
    return x


@njit(cache=True, error_model="numpy")
def _ftz(x):
    """x, or 0.0 when |x| < FLUSH_THRESHOLD (NaN and infinities are kept)."""
    return 0.0 if abs(x) < FLUSH_THRESHOLD else x


@njit(cache=True, error_model="numpy")
def _flush(z):
    for s in range(z.shape[0]):
        for j in range(2):
            z[s, j] = _ftz(z[s, j])


@njit(cache=True, error_model="numpy")
def _steady_state(sec, z, c):
    """Set the states of the cascade to the steady state of a constant input c (no pole at z = 1)."""
    for s in range(sec.shape[0]):
        y = c * (sec[s, 0] + sec[s, 1] + sec[s, 2]) / (1.0 + sec[s, 3] + sec[s, 4])
        z[s, 0] = y - sec[s, 0] * c
        z[s, 1] = sec[s, 2] * c - sec[s, 4] * y
        c = y


@njit(cache=True, error_model="numpy")
def _dot(a, b):
    acc = 0.0
    for j in range(a.shape[0]):
        acc += a[j] * b[j]
    return acc


@njit(cache=True, error_model="numpy")
def run_block(mode, psi, sp_psi, r, Sr, theta, causal, anti, gain, n_ext, S, delay_S, SP, delay_SP,
              weight, noise, noise_std, dist, E, Y, F, cost, max_abs, f_finite, ext):
    """Trials of a block of rows (row i of theta, E, Y, F, ...). Shared task arrays have one leading row
    (``psi``, ``sp_psi``, ``r``, ``Sr`` of shape (1, ...)), else one per row. ``noise`` (rows, N) holds
    standard normals (scaled by ``noise_std`` here) or has zero columns (no noise); ``dist`` (rows, N)
    the force disturbance or zero columns. ``weight`` has N entries or one. ``ext`` is scratch of at
    least max(n_ext) samples. Writes E, Y, F (rows, N) and cost, max|e|, all(isfinite(f)) per row."""
    rows, N = E.shape
    has_noise = noise.shape[1] > 0
    has_dist = dist.shape[1] > 0
    per_sample_w = weight.shape[0] > 1
    n_cols = psi.shape[2]
    zS = np.zeros((S.shape[0], 2))
    zSP = np.zeros((SP.shape[0], 2))
    zc = np.zeros((causal.shape[1], 2))
    za = np.zeros((anti.shape[1], 2))
    filter_sp = mode != MODE_LINEAR or has_dist
    for i in range(rows):
        ri = i if psi.shape[0] > 1 else 0
        ti = i if r.shape[0] > 1 else 0
        th = theta[i]
        f = F[i]
        e_row = E[i]
        y_row = Y[i]
        r_row = r[ti]
        sr_row = Sr[ti]
        psi_row = psi[ri]
        sp_row = sp_psi[ri if sp_psi.shape[0] > 1 else 0]
        sec_c = causal[i]
        g = gain[i]
        if mode == MODE_RATIONAL:
            # backward: u = anticausal part of B^-1 applied to x = (Psi_A r) theta_A, the input held at its
            # last value beyond the window (a settled move), then continued with zero input before it
            sec_a = anti[i]
            x_end = 0.0
            for j in range(n_cols):
                x_end += psi_row[N - 1, j] * th[j]
            _steady_state(sec_a, za, x_end)
            countdown = FLUSH_EVERY
            for k in range(N - 1, -1, -1):
                x = 0.0
                for j in range(n_cols):
                    x += psi_row[k, j] * th[j]
                f[k] = _section_chain(sec_a, za, x)
                countdown -= 1
                if countdown == 0:
                    _flush(za)
                    countdown = FLUSH_EVERY
            m = n_ext[i]
            for j in range(m):  # ext[j] is u at time -1 - j (pre-actuation before the window)
                ext[j] = _section_chain(sec_a, za, 0.0)
            zc[:, :] = 0.0
            for j in range(m - 1, -1, -1):  # the causal part from rest, long before the window
                _section_chain(sec_c, zc, g * ext[j])
            _flush(zc)
        zS[:, :] = 0.0
        zSP[:, :] = 0.0
        acc = 0.0
        peak = 0.0
        finite = True
        countdown = FLUSH_EVERY
        for k in range(N):
            if mode == MODE_RATIONAL:
                fk = _section_chain(sec_c, zc, g * f[k])
            elif mode == MODE_LINEAR:
                fk = 0.0
                for j in range(n_cols):
                    fk += psi_row[k, j] * th[j]
            else:
                fk = th[k]
            f[k] = fk
            if fk - fk != 0.0:
                finite = False
            loop = 0.0
            if filter_sp and k >= delay_SP:
                force = 0.0
                if mode != MODE_LINEAR:
                    force = f[k - delay_SP]
                if has_dist:
                    force += dist[i, k - delay_SP]
                loop = _section_chain(SP, zSP, force)
            if mode == MODE_LINEAR:
                for j in range(n_cols):
                    loop += sp_row[k, j] * th[j]
            if has_noise and k >= delay_S:
                loop += _section_chain(S, zS, noise_std * noise[i, k - delay_S])
            ek = sr_row[k] - loop
            e_row[k] = ek
            y_row[k] = r_row[k] - ek
            wk = weight[k] if per_sample_w else weight[0]
            acc += wk * ek * ek
            a = abs(ek)
            if a > peak:
                peak = a
            countdown -= 1
            if countdown == 0:
                countdown = FLUSH_EVERY
                _flush(zS)
                _flush(zSP)
                if mode == MODE_RATIONAL:
                    _flush(zc)
        cost[i] = acc
        max_abs[i] = peak
        f_finite[i] = finite


# --- GENERATED (tools/gen_trial_kernel.py) ---
@njit(cache=True, error_model="numpy")
def _cascade4(c, n, z, x, flush):
    """x through the first n (1 <= n <= 4) sections (coefficients c, states z); returns the output
    and the new states, those below FLUSH_THRESHOLD set to zero when ``flush`` (NaN and infinities
    kept; z * (|z| >= T) + 0.0 is that select without a branch, -0.0 included)."""
    z0, z1, z2, z3, z4, z5, z6, z7 = z
    y = c[0] * x + z0
    z0 = c[1] * x - c[3] * y + z1
    z1 = c[2] * x - c[4] * y
    x = y
    if n > 1:
        y = c[5] * x + z2
        z2 = c[6] * x - c[8] * y + z3
        z3 = c[7] * x - c[9] * y
        x = y
    if n > 2:
        y = c[10] * x + z4
        z4 = c[11] * x - c[13] * y + z5
        z5 = c[12] * x - c[14] * y
        x = y
    if n > 3:
        y = c[15] * x + z6
        z6 = c[16] * x - c[18] * y + z7
        z7 = c[17] * x - c[19] * y
        x = y
    if flush:
        z0 = z0 * (abs(z0) >= FLUSH_THRESHOLD) + 0.0
        z1 = z1 * (abs(z1) >= FLUSH_THRESHOLD) + 0.0
        z2 = z2 * (abs(z2) >= FLUSH_THRESHOLD) + 0.0
        z3 = z3 * (abs(z3) >= FLUSH_THRESHOLD) + 0.0
        z4 = z4 * (abs(z4) >= FLUSH_THRESHOLD) + 0.0
        z5 = z5 * (abs(z5) >= FLUSH_THRESHOLD) + 0.0
        z6 = z6 * (abs(z6) >= FLUSH_THRESHOLD) + 0.0
        z7 = z7 * (abs(z7) >= FLUSH_THRESHOLD) + 0.0
    return x, (z0, z1, z2, z3, z4, z5, z6, z7)


@njit(cache=True, error_model="numpy")
def _tuple20(a):
    """a[0], ..., a[19] as a tuple."""
    t = (a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7], a[8], a[9], a[10], a[11], a[12], a[13], a[14], a[15],
         a[16], a[17], a[18], a[19])
    return t


@njit(cache=True, error_model="numpy")
def _cascade6(c, n, z, x, flush):
    """x through the first n (1 <= n <= 6) sections (coefficients c, states z); returns the output
    and the new states, those below FLUSH_THRESHOLD set to zero when ``flush`` (NaN and infinities
    kept; z * (|z| >= T) + 0.0 is that select without a branch, -0.0 included)."""
    z0, z1, z2, z3, z4, z5, z6, z7, z8, z9, z10, z11 = z
    y = c[0] * x + z0
    z0 = c[1] * x - c[3] * y + z1
    z1 = c[2] * x - c[4] * y
    x = y
    if n > 1:
        y = c[5] * x + z2
        z2 = c[6] * x - c[8] * y + z3
        z3 = c[7] * x - c[9] * y
        x = y
    if n > 2:
        y = c[10] * x + z4
        z4 = c[11] * x - c[13] * y + z5
        z5 = c[12] * x - c[14] * y
        x = y
    if n > 3:
        y = c[15] * x + z6
        z6 = c[16] * x - c[18] * y + z7
        z7 = c[17] * x - c[19] * y
        x = y
    if n > 4:
        y = c[20] * x + z8
        z8 = c[21] * x - c[23] * y + z9
        z9 = c[22] * x - c[24] * y
        x = y
    if n > 5:
        y = c[25] * x + z10
        z10 = c[26] * x - c[28] * y + z11
        z11 = c[27] * x - c[29] * y
        x = y
    if flush:
        z0 = z0 * (abs(z0) >= FLUSH_THRESHOLD) + 0.0
        z1 = z1 * (abs(z1) >= FLUSH_THRESHOLD) + 0.0
        z2 = z2 * (abs(z2) >= FLUSH_THRESHOLD) + 0.0
        z3 = z3 * (abs(z3) >= FLUSH_THRESHOLD) + 0.0
        z4 = z4 * (abs(z4) >= FLUSH_THRESHOLD) + 0.0
        z5 = z5 * (abs(z5) >= FLUSH_THRESHOLD) + 0.0
        z6 = z6 * (abs(z6) >= FLUSH_THRESHOLD) + 0.0
        z7 = z7 * (abs(z7) >= FLUSH_THRESHOLD) + 0.0
        z8 = z8 * (abs(z8) >= FLUSH_THRESHOLD) + 0.0
        z9 = z9 * (abs(z9) >= FLUSH_THRESHOLD) + 0.0
        z10 = z10 * (abs(z10) >= FLUSH_THRESHOLD) + 0.0
        z11 = z11 * (abs(z11) >= FLUSH_THRESHOLD) + 0.0
    return x, (z0, z1, z2, z3, z4, z5, z6, z7, z8, z9, z10, z11)


@njit(cache=True, error_model="numpy")
def _tuple30(a):
    """a[0], ..., a[29] as a tuple."""
    t = (a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7], a[8], a[9], a[10], a[11], a[12], a[13], a[14], a[15],
         a[16], a[17], a[18], a[19], a[20], a[21], a[22], a[23], a[24], a[25], a[26], a[27], a[28], a[29])
    return t


@njit(cache=True, error_model="numpy")
def _fast_rational_4(psi, sp_psi, r, Sr, theta, causal, anti, gain, n_ext, S, SP, counts, weight, noise,
                     noise_std, dist, E, Y, F, cost, max_abs, f_finite, ext):
    """``run_block_fast`` for mode rational, at most 4 sections of S and of SP."""
    rows, N = E.shape
    has_noise = noise.shape[1] > 0
    has_dist = dist.shape[1] > 0
    per_sample_w = weight.shape[0] > 1
    nS = counts[0]
    nP = counts[1]
    delay_S = counts[4]
    delay_SP = counts[5]
    nC = counts[2]
    nA = counts[3]
    no_flush = rows < 0
    cS = _tuple20(S)
    cP = _tuple20(SP)
    zero = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    for i in range(rows):
        th = theta[i]
        f = F[i]
        e_row = E[i]
        y_row = Y[i]
        ti = i if r.shape[0] > 1 else 0
        r_row = r[ti]
        sr_row = Sr[ti]
        n_cols = psi.shape[2]
        psi_row = psi[i if psi.shape[0] > 1 else 0]
        zS = zero
        zP = zero
        g = gain[i]
        sec_c = causal[i]
        sec_a = anti[i]
        cC = _tuple20(sec_c)
        cA = _tuple20(sec_a)
        # backward: the anticausal part of B^-1 on x = (Psi_A r) theta_A, the input held at its last
        # value beyond the window, then continued with zero input before it
        x_end = 0.0
        for j in range(n_cols):
            x_end += psi_row[N - 1, j] * th[j]
        for j in range(8):
            ext[j] = 0.0
        c = x_end
        for s in range(nA):
            b0, b1, b2, a1, a2 = sec_a[5 * s], sec_a[5 * s + 1], sec_a[5 * s + 2], sec_a[5 * s + 3], sec_a[5 * s + 4]
            y = c * (b0 + b1 + b2) / (1.0 + a1 + a2)
            ext[2 * s] = y - b0 * c
            ext[2 * s + 1] = b2 * c - a2 * y
            c = y
        zA = (ext[0], ext[1], ext[2], ext[3], ext[4], ext[5], ext[6], ext[7])
        countdown = FLUSH_EVERY
        for k in range(N - 1, -1, -1):
            x = 0.0
            for j in range(n_cols):
                x += psi_row[k, j] * th[j]
            countdown -= 1
            flush = countdown == 0
            if flush:
                countdown = FLUSH_EVERY
            f[k], zA = _cascade4(cA, nA, zA, x, flush)
        m = n_ext[i]
        for j in range(m):
            ext[j], zA = _cascade4(cA, nA, zA, 0.0, no_flush)
        zC = zero
        for j in range(m - 1, -1, -1):  # the causal part from rest, long before the window
            ext[j], zC = _cascade4(cC, nC, zC, g * ext[j], j == 0)  # flushed after the last
        acc = 0.0
        peak = 0.0
        finite = True
        countdown = FLUSH_EVERY
        for k in range(N):
            countdown -= 1
            flush = countdown == 0
            if flush:
                countdown = FLUSH_EVERY
            fk, zC = _cascade4(cC, nC, zC, g * f[k], flush)
            f[k] = fk
            if fk - fk != 0.0:
                finite = False
            loop = 0.0
            if k >= delay_SP:
                force = f[k - delay_SP]
                if has_dist:
                    force += dist[i, k - delay_SP]
                loop, zP = _cascade4(cP, nP, zP, force, flush)
            if has_noise and k >= delay_S:
                sv, zS = _cascade4(cS, nS, zS, noise_std * noise[i, k - delay_S], flush)
                loop += sv
            ek = sr_row[k] - loop
            e_row[k] = ek
            y_row[k] = r_row[k] - ek
            wk = weight[k] if per_sample_w else weight[0]
            acc += wk * ek * ek
            a = abs(ek)
            if a > peak:
                peak = a
        cost[i] = acc
        max_abs[i] = peak
        f_finite[i] = finite


@njit(cache=True, error_model="numpy")
def _fast_linear_4(psi, sp_psi, r, Sr, theta, causal, anti, gain, n_ext, S, SP, counts, weight, noise,
                   noise_std, dist, E, Y, F, cost, max_abs, f_finite, ext):
    """``run_block_fast`` for mode linear, at most 4 sections of S and of SP."""
    rows, N = E.shape
    has_noise = noise.shape[1] > 0
    has_dist = dist.shape[1] > 0
    per_sample_w = weight.shape[0] > 1
    nS = counts[0]
    nP = counts[1]
    delay_S = counts[4]
    delay_SP = counts[5]
    cS = _tuple20(S)
    cP = _tuple20(SP)
    zero = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    for i in range(rows):
        th = theta[i]
        f = F[i]
        e_row = E[i]
        y_row = Y[i]
        ti = i if r.shape[0] > 1 else 0
        r_row = r[ti]
        sr_row = Sr[ti]
        n_cols = psi.shape[2]
        psi_row = psi[i if psi.shape[0] > 1 else 0]
        sp_row = sp_psi[i if sp_psi.shape[0] > 1 else 0]
        zS = zero
        zP = zero
        acc = 0.0
        peak = 0.0
        finite = True
        countdown = FLUSH_EVERY
        for k in range(N):
            countdown -= 1
            flush = countdown == 0
            if flush:
                countdown = FLUSH_EVERY
            fk = 0.0
            for j in range(n_cols):
                fk += psi_row[k, j] * th[j]
            f[k] = fk
            if fk - fk != 0.0:
                finite = False
            loop = 0.0
            if has_dist and k >= delay_SP:
                loop, zP = _cascade4(cP, nP, zP, dist[i, k - delay_SP], flush)
            for j in range(n_cols):
                loop += sp_row[k, j] * th[j]
            if has_noise and k >= delay_S:
                sv, zS = _cascade4(cS, nS, zS, noise_std * noise[i, k - delay_S], flush)
                loop += sv
            ek = sr_row[k] - loop
            e_row[k] = ek
            y_row[k] = r_row[k] - ek
            wk = weight[k] if per_sample_w else weight[0]
            acc += wk * ek * ek
            a = abs(ek)
            if a > peak:
                peak = a
        cost[i] = acc
        max_abs[i] = peak
        f_finite[i] = finite


@njit(cache=True, error_model="numpy")
def _fast_free_4(psi, sp_psi, r, Sr, theta, causal, anti, gain, n_ext, S, SP, counts, weight, noise,
                 noise_std, dist, E, Y, F, cost, max_abs, f_finite, ext):
    """``run_block_fast`` for mode free, at most 4 sections of S and of SP."""
    rows, N = E.shape
    has_noise = noise.shape[1] > 0
    has_dist = dist.shape[1] > 0
    per_sample_w = weight.shape[0] > 1
    nS = counts[0]
    nP = counts[1]
    delay_S = counts[4]
    delay_SP = counts[5]
    cS = _tuple20(S)
    cP = _tuple20(SP)
    zero = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    for i in range(rows):
        th = theta[i]
        f = F[i]
        e_row = E[i]
        y_row = Y[i]
        ti = i if r.shape[0] > 1 else 0
        r_row = r[ti]
        sr_row = Sr[ti]
        zS = zero
        zP = zero
        acc = 0.0
        peak = 0.0
        finite = True
        countdown = FLUSH_EVERY
        for k in range(N):
            countdown -= 1
            flush = countdown == 0
            if flush:
                countdown = FLUSH_EVERY
            fk = th[k]
            f[k] = fk
            if fk - fk != 0.0:
                finite = False
            loop = 0.0
            if k >= delay_SP:
                force = f[k - delay_SP]
                if has_dist:
                    force += dist[i, k - delay_SP]
                loop, zP = _cascade4(cP, nP, zP, force, flush)
            if has_noise and k >= delay_S:
                sv, zS = _cascade4(cS, nS, zS, noise_std * noise[i, k - delay_S], flush)
                loop += sv
            ek = sr_row[k] - loop
            e_row[k] = ek
            y_row[k] = r_row[k] - ek
            wk = weight[k] if per_sample_w else weight[0]
            acc += wk * ek * ek
            a = abs(ek)
            if a > peak:
                peak = a
        cost[i] = acc
        max_abs[i] = peak
        f_finite[i] = finite


@njit(cache=True, error_model="numpy")
def _fast_rational_6(psi, sp_psi, r, Sr, theta, causal, anti, gain, n_ext, S, SP, counts, weight, noise,
                     noise_std, dist, E, Y, F, cost, max_abs, f_finite, ext):
    """``run_block_fast`` for mode rational, at most 6 sections of S and of SP."""
    rows, N = E.shape
    has_noise = noise.shape[1] > 0
    has_dist = dist.shape[1] > 0
    per_sample_w = weight.shape[0] > 1
    nS = counts[0]
    nP = counts[1]
    delay_S = counts[4]
    delay_SP = counts[5]
    nC = counts[2]
    nA = counts[3]
    no_flush = rows < 0
    cS = _tuple30(S)
    cP = _tuple30(SP)
    zero = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    for i in range(rows):
        th = theta[i]
        f = F[i]
        e_row = E[i]
        y_row = Y[i]
        ti = i if r.shape[0] > 1 else 0
        r_row = r[ti]
        sr_row = Sr[ti]
        n_cols = psi.shape[2]
        psi_row = psi[i if psi.shape[0] > 1 else 0]
        zS = zero
        zP = zero
        g = gain[i]
        sec_c = causal[i]
        sec_a = anti[i]
        cC = _tuple30(sec_c)
        cA = _tuple30(sec_a)
        # backward: the anticausal part of B^-1 on x = (Psi_A r) theta_A, the input held at its last
        # value beyond the window, then continued with zero input before it
        x_end = 0.0
        for j in range(n_cols):
            x_end += psi_row[N - 1, j] * th[j]
        for j in range(12):
            ext[j] = 0.0
        c = x_end
        for s in range(nA):
            b0, b1, b2, a1, a2 = sec_a[5 * s], sec_a[5 * s + 1], sec_a[5 * s + 2], sec_a[5 * s + 3], sec_a[5 * s + 4]
            y = c * (b0 + b1 + b2) / (1.0 + a1 + a2)
            ext[2 * s] = y - b0 * c
            ext[2 * s + 1] = b2 * c - a2 * y
            c = y
        zA = (ext[0], ext[1], ext[2], ext[3], ext[4], ext[5], ext[6], ext[7], ext[8], ext[9], ext[10], ext[11])
        countdown = FLUSH_EVERY
        for k in range(N - 1, -1, -1):
            x = 0.0
            for j in range(n_cols):
                x += psi_row[k, j] * th[j]
            countdown -= 1
            flush = countdown == 0
            if flush:
                countdown = FLUSH_EVERY
            f[k], zA = _cascade6(cA, nA, zA, x, flush)
        m = n_ext[i]
        for j in range(m):
            ext[j], zA = _cascade6(cA, nA, zA, 0.0, no_flush)
        zC = zero
        for j in range(m - 1, -1, -1):  # the causal part from rest, long before the window
            ext[j], zC = _cascade6(cC, nC, zC, g * ext[j], j == 0)  # flushed after the last
        acc = 0.0
        peak = 0.0
        finite = True
        countdown = FLUSH_EVERY
        for k in range(N):
            countdown -= 1
            flush = countdown == 0
            if flush:
                countdown = FLUSH_EVERY
            fk, zC = _cascade6(cC, nC, zC, g * f[k], flush)
            f[k] = fk
            if fk - fk != 0.0:
                finite = False
            loop = 0.0
            if k >= delay_SP:
                force = f[k - delay_SP]
                if has_dist:
                    force += dist[i, k - delay_SP]
                loop, zP = _cascade6(cP, nP, zP, force, flush)
            if has_noise and k >= delay_S:
                sv, zS = _cascade6(cS, nS, zS, noise_std * noise[i, k - delay_S], flush)
                loop += sv
            ek = sr_row[k] - loop
            e_row[k] = ek
            y_row[k] = r_row[k] - ek
            wk = weight[k] if per_sample_w else weight[0]
            acc += wk * ek * ek
            a = abs(ek)
            if a > peak:
                peak = a
        cost[i] = acc
        max_abs[i] = peak
        f_finite[i] = finite


@njit(cache=True, error_model="numpy")
def _fast_linear_6(psi, sp_psi, r, Sr, theta, causal, anti, gain, n_ext, S, SP, counts, weight, noise,
                   noise_std, dist, E, Y, F, cost, max_abs, f_finite, ext):
    """``run_block_fast`` for mode linear, at most 6 sections of S and of SP."""
    rows, N = E.shape
    has_noise = noise.shape[1] > 0
    has_dist = dist.shape[1] > 0
    per_sample_w = weight.shape[0] > 1
    nS = counts[0]
    nP = counts[1]
    delay_S = counts[4]
    delay_SP = counts[5]
    cS = _tuple30(S)
    cP = _tuple30(SP)
    zero = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    for i in range(rows):
        th = theta[i]
        f = F[i]
        e_row = E[i]
        y_row = Y[i]
        ti = i if r.shape[0] > 1 else 0
        r_row = r[ti]
        sr_row = Sr[ti]
        n_cols = psi.shape[2]
        psi_row = psi[i if psi.shape[0] > 1 else 0]
        sp_row = sp_psi[i if sp_psi.shape[0] > 1 else 0]
        zS = zero
        zP = zero
        acc = 0.0
        peak = 0.0
        finite = True
        countdown = FLUSH_EVERY
        for k in range(N):
            countdown -= 1
            flush = countdown == 0
            if flush:
                countdown = FLUSH_EVERY
            fk = 0.0
            for j in range(n_cols):
                fk += psi_row[k, j] * th[j]
            f[k] = fk
            if fk - fk != 0.0:
                finite = False
            loop = 0.0
            if has_dist and k >= delay_SP:
                loop, zP = _cascade6(cP, nP, zP, dist[i, k - delay_SP], flush)
            for j in range(n_cols):
                loop += sp_row[k, j] * th[j]
            if has_noise and k >= delay_S:
                sv, zS = _cascade6(cS, nS, zS, noise_std * noise[i, k - delay_S], flush)
                loop += sv
            ek = sr_row[k] - loop
            e_row[k] = ek
            y_row[k] = r_row[k] - ek
            wk = weight[k] if per_sample_w else weight[0]
            acc += wk * ek * ek
            a = abs(ek)
            if a > peak:
                peak = a
        cost[i] = acc
        max_abs[i] = peak
        f_finite[i] = finite


@njit(cache=True, error_model="numpy")
def _fast_free_6(psi, sp_psi, r, Sr, theta, causal, anti, gain, n_ext, S, SP, counts, weight, noise,
                 noise_std, dist, E, Y, F, cost, max_abs, f_finite, ext):
    """``run_block_fast`` for mode free, at most 6 sections of S and of SP."""
    rows, N = E.shape
    has_noise = noise.shape[1] > 0
    has_dist = dist.shape[1] > 0
    per_sample_w = weight.shape[0] > 1
    nS = counts[0]
    nP = counts[1]
    delay_S = counts[4]
    delay_SP = counts[5]
    cS = _tuple30(S)
    cP = _tuple30(SP)
    zero = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    for i in range(rows):
        th = theta[i]
        f = F[i]
        e_row = E[i]
        y_row = Y[i]
        ti = i if r.shape[0] > 1 else 0
        r_row = r[ti]
        sr_row = Sr[ti]
        zS = zero
        zP = zero
        acc = 0.0
        peak = 0.0
        finite = True
        countdown = FLUSH_EVERY
        for k in range(N):
            countdown -= 1
            flush = countdown == 0
            if flush:
                countdown = FLUSH_EVERY
            fk = th[k]
            f[k] = fk
            if fk - fk != 0.0:
                finite = False
            loop = 0.0
            if k >= delay_SP:
                force = f[k - delay_SP]
                if has_dist:
                    force += dist[i, k - delay_SP]
                loop, zP = _cascade6(cP, nP, zP, force, flush)
            if has_noise and k >= delay_S:
                sv, zS = _cascade6(cS, nS, zS, noise_std * noise[i, k - delay_S], flush)
                loop += sv
            ek = sr_row[k] - loop
            e_row[k] = ek
            y_row[k] = r_row[k] - ek
            wk = weight[k] if per_sample_w else weight[0]
            acc += wk * ek * ek
            a = abs(ek)
            if a > peak:
                peak = a
        cost[i] = acc
        max_abs[i] = peak
        f_finite[i] = finite


_FAST = {
    (0, 4): _fast_rational_4,
    (1, 4): _fast_linear_4,
    (2, 4): _fast_free_4,
    (0, 6): _fast_rational_6,
    (1, 6): _fast_linear_6,
    (2, 6): _fast_free_6,
}
_LOOP_SIZES = (4, 6)


def padded(sections: np.ndarray, width: int) -> np.ndarray:
    """(..., m, 5) sections as (..., width) rows of coefficients, zeros after the m sections."""
    flat = sections.reshape(sections.shape[:-2] + (-1,))
    out = np.zeros(sections.shape[:-2] + (width,))
    out[..., :flat.shape[-1]] = flat
    return out


def fast_kernel(mode, n_S, n_SP):
    """The register kernel of ``mode`` for n_S sections of S and n_SP of SP (the smallest loop size that
    holds both) and the width its padded coefficient rows need (5 per section)."""
    need = max(n_S, n_SP)
    size = next(n for n in _LOOP_SIZES if n >= need)
    return _FAST[mode, size], 5 * size


def run_block_fast(mode, psi, sp_psi, r, Sr, theta, causal, anti, gain, n_ext, S, delay_S, SP, delay_SP,
                   weight, noise, noise_std, dist, E, Y, F, cost, max_abs, f_finite, ext):
    """``run_block`` with the filter states in local variables: for at most 6 sections of S and of SP
    and 2 of each part of B^-1 (``fits_fast``), through ``fast_kernel``'s kernel (coefficients
    padded here; ``ext`` at least 2 samples per section). Generated by tools/gen_trial_kernel.py."""
    kernel, width = fast_kernel(mode, S.shape[0], SP.shape[0])
    counts = np.array([S.shape[0], SP.shape[0], causal.shape[1], anti.shape[1], delay_S, delay_SP],
                      dtype=np.int64)
    if ext.shape[0] < 2 * width // 5:
        ext = np.empty(2 * width // 5)
    kernel(psi, sp_psi, r, Sr, theta, padded(causal, width), padded(anti, width), gain, n_ext,
           padded(S, width), padded(SP, width), counts, weight, noise, float(noise_std), dist, E, Y, F, cost,
           max_abs, f_finite, ext)


def fits_fast(S, SP, causal, anti):
    """True when ``run_block_fast`` can run these filters (at most 6 loop and 2 B^-1 sections)."""
    return S.shape[0] <= 6 and SP.shape[0] <= 6 and causal.shape[1] <= 2 and anti.shape[1] <= 2


FAST_LOOP_SECTIONS = 6
FAST_BINV_SECTIONS = 2
# --- END GENERATED ---
