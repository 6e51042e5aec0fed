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

import math

import numpy as np
from numba import njit

#: States below this magnitude are zeroed (far below anything physical: metres, newtons).
FLUSH_THRESHOLD = 1e-200
#: Samples between two flushes of the filter states. From 1e-200 to the subnormal range (2.2e-308) a
#: state needs 108 decades, which a pole of magnitude > 0.38 cannot fall in 256 samples.
FLUSH_EVERY = 256

MODE_RATIONAL = 0  # f = B(theta)^-1 (Psi_A r) theta_A (anticausal part backward, causal part forward)
MODE_LINEAR = 1  # f = (Psi r) theta and SP f = (SP Psi r) theta from the task's cache
MODE_FREE = 2  # f = theta (a signal of N samples)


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


@njit(cache=True, error_model="numpy")
def binv_sections(xi, count, lead, tau, stable_inversion, real_tol, unit_tol, info_eps, ext_eps, ext_cap, sections,
                  info, work):
    """Sections of B(theta)^-1 for each row from the roots of B in xi (``xi[i, :count[i]]``, complex,
    closed under conjugation; ``lead`` the leading coefficient of B), built straight from the paired
    roots: poles p = 1/(1 - tau xi) (a root counts as real when |imag| <= real_tol max(1, |p|)), gain of
    B^-1 = 1/(lead prod((1 - tau xi)/tau)). Writes into arrays the caller provides (no allocation here):

    - ``sections`` (2, rows, M, 5): [0] the causal sections of the stable poles (all poles when
      ``stable_inversion`` is False), each [1, 0, 0, a1, a2]; [1] the anticausal sections of the
      anti-stable poles in reversed time, a = 1/p, each a strictly causal rho/(1 - a rho) or
      rho^2/((1 - a rho)(1 - conj(a) rho)); unused sections are identities [1, 0, 0, 0, 0]; M is at least
      the most sections one part can need, (max(count) + 1) // 2 (and 1);
    - ``info`` (9, rows): the gain of B^-1 times the anticausal gain prod(-a); the samples the anti-stable
      and stable tails need to fall below ``info_eps`` (n_pre, n_post: of the stable inversion split); the
      backward continuation to ``ext_eps`` (n_ext, at most ``ext_cap``) and the relative size ``tail`` of
      what it leaves out; ``needs`` (1.0 for an anti-stable pole); ``status`` 0 (fine), 1 (a pole at
      z = infinity), 2 (a pole on the unit circle, within unit_tol) or 3 (a non-finite pole), and the
      offending pole (re, im);
    - ``work`` (2, rows, 2 m) scratch, m = xi.shape[1] (at least 1).

    Returns (mc, ma): the most causal and anticausal sections any row needs (at least 1).
    """
    rows, m = xi.shape
    M = sections.shape[2]
    mc = 1
    ma = 1
    for i in range(rows):
        for k in range(9):
            info[k, i] = 0.0
        info[0, i] = 1.0
        for part in range(2):
            for s in range(M):
                sections[part, i, s, 0] = 1.0
                for j in range(1, 5):
                    sections[part, i, s, j] = 0.0
        g_re = lead[i]
        g_im = 0.0
        status = 0
        n_real_c = 0
        n_real_a = 0
        n_cplx_c = 0
        n_cplx_a = 0
        for j in range(count[i]):  # the poles, their gain product and the bad ones
            w_re = 1.0 - tau * xi[i, j].real
            w_im = -tau * xi[i, j].imag
            w2 = w_re * w_re + w_im * w_im
            if math.sqrt(w2) < 1e-12:
                status = 1
                continue
            t_re = (g_re * w_re - g_im * w_im) / tau  # g *= w / tau
            g_im = (g_re * w_im + g_im * w_re) / tau
            g_re = t_re
            p_re = w_re / w2
            p_im = -w_im / w2
            work[0, i, j] = p_re
            work[1, i, j] = p_im
            mag = math.sqrt(p_re * p_re + p_im * p_im)
            if not (math.isfinite(p_re) and math.isfinite(p_im)):
                status = 3
                info[7, i], info[8, i] = p_re, p_im
                continue
            if abs(mag - 1.0) < unit_tol and status == 0:
                status = 2
                info[7, i], info[8, i] = p_re, p_im
            is_real = abs(p_im) <= real_tol * (mag if mag > 1.0 else 1.0)
            if mag > 1.0:
                info[5, i] = 1.0
            if stable_inversion and mag > 1.0:
                if is_real:
                    n_real_a += 1
                elif p_im > 0:
                    n_cplx_a += 1
            else:
                if is_real:
                    n_real_c += 1
                elif p_im > 0:
                    n_cplx_c += 1
        info[6, i] = status
        gain = 1.0 / g_re if count[i] > 0 else 1.0
        need_c = n_cplx_c + (n_real_c + 1) // 2
        need_a = n_cplx_a + (n_real_a + 1) // 2
        if need_c > mc:
            mc = need_c
        if need_a > ma:
            ma = need_a
        if status != 0:
            info[0, i] = gain
            continue
        re_c = work[0, i, m:]  # the real poles of each part (after the row's poles)
        re_a = work[1, i, m:]
        nc = 0
        na = 0
        n_re_c = 0
        n_re_a = 0
        rho_out = 0.0  # largest 1/|p| of the anti-stable poles (info)
        rho_in = 0.0  # largest |p| of the stable poles (info)
        rho_anti = 0.0
        for j in range(count[i]):
            p_re = work[0, i, j]
            p_im = work[1, i, j]
            mag2 = p_re * p_re + p_im * p_im
            mag = math.sqrt(mag2)
            is_real = abs(p_im) <= real_tol * (mag if mag > 1.0 else 1.0)
            if mag > 1.0 and 1.0 / mag > rho_out:
                rho_out = 1.0 / mag
            elif mag <= 1.0 and mag > rho_in:
                rho_in = mag
            if stable_inversion and mag > 1.0:
                ar = p_re / mag2  # a = 1/p = conj(p)/|p|^2
                ai = -p_im / mag2
                if 1.0 / mag > rho_anti:
                    rho_anti = 1.0 / mag
                if is_real:
                    re_a[n_re_a] = ar
                    n_re_a += 1
                    gain *= -ar
                elif ai < 0:  # p in the upper half plane
                    sections[1, i, na, 0] = 0.0
                    sections[1, i, na, 2] = 1.0
                    sections[1, i, na, 3] = -2.0 * ar
                    sections[1, i, na, 4] = ar * ar + ai * ai
                    gain *= ar * ar + ai * ai  # (-a)(-conj a) = |a|^2
                    na += 1
            else:
                if is_real:
                    re_c[n_re_c] = p_re
                    n_re_c += 1
                elif p_im > 0:
                    sections[0, i, nc, 3] = -2.0 * p_re
                    sections[0, i, nc, 4] = mag2
                    nc += 1
        for part in range(2):  # insertion sort of each part's real poles (a handful), in place
            v = re_c if part == 0 else re_a
            n = n_re_c if part == 0 else n_re_a
            for j in range(1, n):
                x = v[j]
                q = j - 1
                while q >= 0 and v[q] > x:
                    v[q + 1] = v[q]
                    q -= 1
                v[q + 1] = x
        for j in range(0, n_re_c - 1, 2):
            sections[0, i, nc, 3] = -(re_c[j] + re_c[j + 1])
            sections[0, i, nc, 4] = re_c[j] * re_c[j + 1]
            nc += 1
        if n_re_c % 2 == 1:
            sections[0, i, nc, 3] = -re_c[n_re_c - 1]
            nc += 1
        for j in range(0, n_re_a - 1, 2):
            sections[1, i, na, 0] = 0.0
            sections[1, i, na, 2] = 1.0
            sections[1, i, na, 3] = -(re_a[j] + re_a[j + 1])
            sections[1, i, na, 4] = re_a[j] * re_a[j + 1]
            na += 1
        if n_re_a % 2 == 1:
            sections[1, i, na, 0] = 0.0
            sections[1, i, na, 1] = 1.0
            sections[1, i, na, 3] = -re_a[n_re_a - 1]
            na += 1
        info[0, i] = gain
        # samples for a geometric tail with ratio rho to fall below eps (as inversion.decay_samples)
        info[1, i] = math.ceil(math.log(info_eps) / math.log(rho_out)) if rho_out > 0 else 0.0
        info[2, i] = math.ceil(math.log(info_eps) / math.log(rho_in)) if rho_in > 0 else 0.0
        n_ext = 0
        if rho_anti > 0:
            n_ext = math.ceil(math.log(ext_eps) / math.log(rho_anti))
            if n_ext > ext_cap:
                n_ext = ext_cap
        info[3, i] = n_ext
        info[4, i] = math.exp(n_ext * math.log(rho_anti)) if rho_anti > 0 else 0.0
    return mc, ma


# --- GENERATED (tools/gen_trial_kernel.py) ---
@njit(cache=True, error_model="numpy")
def _fast_rational_4(psi, sp_psi, r, Sr, theta, causal, anti, gain, n_ext, S, delay_S, SP, delay_SP,
                     weight, noise, noise_std, dist, E, Y, F, cost, max_abs, f_finite, ext):
    """``run_block_fast`` for mode rational, at most 4 sections of S and of SP."""
    rows, N = E.shape
    has_noise = noise.shape[1] > 0
    has_dist = dist.shape[1] > 0
    per_sample_w = weight.shape[0] > 1
    nS = S.shape[0]
    nP = SP.shape[0]
    nC = causal.shape[1]
    nA = anti.shape[1]
    s0b0, s0b1, s0b2, s0a1, s0a2 = S[0, 0], S[0, 1], S[0, 2], S[0, 3], S[0, 4]
    s1b0, s1b1, s1b2, s1a1, s1a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nS > 1:
        s1b0, s1b1, s1b2, s1a1, s1a2 = S[1, 0], S[1, 1], S[1, 2], S[1, 3], S[1, 4]
    s2b0, s2b1, s2b2, s2a1, s2a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nS > 2:
        s2b0, s2b1, s2b2, s2a1, s2a2 = S[2, 0], S[2, 1], S[2, 2], S[2, 3], S[2, 4]
    s3b0, s3b1, s3b2, s3a1, s3a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nS > 3:
        s3b0, s3b1, s3b2, s3a1, s3a2 = S[3, 0], S[3, 1], S[3, 2], S[3, 3], S[3, 4]
    p0b0, p0b1, p0b2, p0a1, p0a2 = SP[0, 0], SP[0, 1], SP[0, 2], SP[0, 3], SP[0, 4]
    p1b0, p1b1, p1b2, p1a1, p1a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nP > 1:
        p1b0, p1b1, p1b2, p1a1, p1a2 = SP[1, 0], SP[1, 1], SP[1, 2], SP[1, 3], SP[1, 4]
    p2b0, p2b1, p2b2, p2a1, p2a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nP > 2:
        p2b0, p2b1, p2b2, p2a1, p2a2 = SP[2, 0], SP[2, 1], SP[2, 2], SP[2, 3], SP[2, 4]
    p3b0, p3b1, p3b2, p3a1, p3a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nP > 3:
        p3b0, p3b1, p3b2, p3a1, p3a2 = SP[3, 0], SP[3, 1], SP[3, 2], SP[3, 3], SP[3, 4]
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
        s0z0 = s0z1 = s1z0 = s1z1 = s2z0 = s2z1 = s3z0 = s3z1 = 0.0
        p0z0 = p0z1 = p1z0 = p1z1 = p2z0 = p2z1 = p3z0 = p3z1 = 0.0
        g = gain[i]
        sec_c = causal[i]
        sec_a = anti[i]
        c0b0, c0b1, c0b2, c0a1, c0a2 = sec_c[0, 0], sec_c[0, 1], sec_c[0, 2], sec_c[0, 3], sec_c[0, 4]
        c1b0, c1b1, c1b2, c1a1, c1a2 = 0.0, 0.0, 0.0, 0.0, 0.0
        if nC > 1:
            c1b0, c1b1, c1b2, c1a1, c1a2 = sec_c[1, 0], sec_c[1, 1], sec_c[1, 2], sec_c[1, 3], sec_c[1, 4]
        a0b0, a0b1, a0b2, a0a1, a0a2 = sec_a[0, 0], sec_a[0, 1], sec_a[0, 2], sec_a[0, 3], sec_a[0, 4]
        a1b0, a1b1, a1b2, a1a1, a1a2 = 0.0, 0.0, 0.0, 0.0, 0.0
        if nA > 1:
            a1b0, a1b1, a1b2, a1a1, a1a2 = sec_a[1, 0], sec_a[1, 1], sec_a[1, 2], sec_a[1, 3], sec_a[1, 4]
        c0z0 = c0z1 = c1z0 = c1z1 = 0.0
        a0z0 = a0z1 = a1z0 = a1z1 = 0.0
        # backward: the anticausal part of B^-1 on x = (Psi_A r) theta_A, the input held at its last
        # value beyond the window, then continued with zero input before it
        x_end = 0.0
        for j in range(n_cols):
            x_end += psi_row[N - 1, j] * th[j]
        c = x_end
        y = c * (a0b0 + a0b1 + a0b2) / (1.0 + a0a1 + a0a2)
        a0z0 = y - a0b0 * c
        a0z1 = a0b2 * c - a0a2 * y
        c = y
        if nA > 1:
            y = c * (a1b0 + a1b1 + a1b2) / (1.0 + a1a1 + a1a2)
            a1z0 = y - a1b0 * c
            a1z1 = a1b2 * c - a1a2 * y
            c = y
        countdown = FLUSH_EVERY
        for k in range(N - 1, -1, -1):
            x = 0.0
            for j in range(n_cols):
                x += psi_row[k, j] * th[j]
            v = x
            y = a0b0 * v + a0z0
            a0z0 = a0b1 * v - a0a1 * y + a0z1
            a0z1 = a0b2 * v - a0a2 * y
            v = y
            if nA > 1:
                y = a1b0 * v + a1z0
                a1z0 = a1b1 * v - a1a1 * y + a1z1
                a1z1 = a1b2 * v - a1a2 * y
                v = y
            f[k] = v
            countdown -= 1
            if countdown == 0:
                countdown = FLUSH_EVERY
                a0z0 = _ftz(a0z0)
                a0z1 = _ftz(a0z1)
                a1z0 = _ftz(a1z0)
                a1z1 = _ftz(a1z1)
        m = n_ext[i]
        for j in range(m):
            v = 0.0
            y = a0b0 * v + a0z0
            a0z0 = a0b1 * v - a0a1 * y + a0z1
            a0z1 = a0b2 * v - a0a2 * y
            v = y
            if nA > 1:
                y = a1b0 * v + a1z0
                a1z0 = a1b1 * v - a1a1 * y + a1z1
                a1z1 = a1b2 * v - a1a2 * y
                v = y
            ext[j] = v
        for j in range(m - 1, -1, -1):  # the causal part from rest, long before the window
            v = g * ext[j]
            y = c0b0 * v + c0z0
            c0z0 = c0b1 * v - c0a1 * y + c0z1
            c0z1 = c0b2 * v - c0a2 * y
            v = y
            if nC > 1:
                y = c1b0 * v + c1z0
                c1z0 = c1b1 * v - c1a1 * y + c1z1
                c1z1 = c1b2 * v - c1a2 * y
                v = y
            ext[j] = v
        c0z0 = _ftz(c0z0)
        c0z1 = _ftz(c0z1)
        c1z0 = _ftz(c1z0)
        c1z1 = _ftz(c1z1)
        acc = 0.0
        peak = 0.0
        finite = True
        countdown = FLUSH_EVERY
        for k in range(N):
            v = g * f[k]
            y = c0b0 * v + c0z0
            c0z0 = c0b1 * v - c0a1 * y + c0z1
            c0z1 = c0b2 * v - c0a2 * y
            v = y
            if nC > 1:
                y = c1b0 * v + c1z0
                c1z0 = c1b1 * v - c1a1 * y + c1z1
                c1z1 = c1b2 * v - c1a2 * y
                v = y
            fk = v
            f[k] = fk
            if fk - fk != 0.0:
                finite = False
            loop = 0.0
            if k >= delay_SP:
                force = f[k - delay_SP]
                if has_dist:
                    force += dist[i, k - delay_SP]
                v = force
                y = p0b0 * v + p0z0
                p0z0 = p0b1 * v - p0a1 * y + p0z1
                p0z1 = p0b2 * v - p0a2 * y
                v = y
                if nP > 1:
                    y = p1b0 * v + p1z0
                    p1z0 = p1b1 * v - p1a1 * y + p1z1
                    p1z1 = p1b2 * v - p1a2 * y
                    v = y
                if nP > 2:
                    y = p2b0 * v + p2z0
                    p2z0 = p2b1 * v - p2a1 * y + p2z1
                    p2z1 = p2b2 * v - p2a2 * y
                    v = y
                if nP > 3:
                    y = p3b0 * v + p3z0
                    p3z0 = p3b1 * v - p3a1 * y + p3z1
                    p3z1 = p3b2 * v - p3a2 * y
                    v = y
                loop = v
            if has_noise and k >= delay_S:
                v = noise_std * noise[i, k - delay_S]
                y = s0b0 * v + s0z0
                s0z0 = s0b1 * v - s0a1 * y + s0z1
                s0z1 = s0b2 * v - s0a2 * y
                v = y
                if nS > 1:
                    y = s1b0 * v + s1z0
                    s1z0 = s1b1 * v - s1a1 * y + s1z1
                    s1z1 = s1b2 * v - s1a2 * y
                    v = y
                if nS > 2:
                    y = s2b0 * v + s2z0
                    s2z0 = s2b1 * v - s2a1 * y + s2z1
                    s2z1 = s2b2 * v - s2a2 * y
                    v = y
                if nS > 3:
                    y = s3b0 * v + s3z0
                    s3z0 = s3b1 * v - s3a1 * y + s3z1
                    s3z1 = s3b2 * v - s3a2 * y
                    v = y
                sv = v
                loop += sv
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
                s0z0 = _ftz(s0z0)
                s0z1 = _ftz(s0z1)
                s1z0 = _ftz(s1z0)
                s1z1 = _ftz(s1z1)
                s2z0 = _ftz(s2z0)
                s2z1 = _ftz(s2z1)
                s3z0 = _ftz(s3z0)
                s3z1 = _ftz(s3z1)
                p0z0 = _ftz(p0z0)
                p0z1 = _ftz(p0z1)
                p1z0 = _ftz(p1z0)
                p1z1 = _ftz(p1z1)
                p2z0 = _ftz(p2z0)
                p2z1 = _ftz(p2z1)
                p3z0 = _ftz(p3z0)
                p3z1 = _ftz(p3z1)
                c0z0 = _ftz(c0z0)
                c0z1 = _ftz(c0z1)
                c1z0 = _ftz(c1z0)
                c1z1 = _ftz(c1z1)
        cost[i] = acc
        max_abs[i] = peak
        f_finite[i] = finite


@njit(cache=True, error_model="numpy")
def _fast_linear_4(psi, sp_psi, r, Sr, theta, causal, anti, gain, n_ext, S, delay_S, SP, delay_SP,
                   weight, noise, noise_std, dist, E, Y, F, cost, max_abs, f_finite, ext):
    """``run_block_fast`` for mode linear, at most 4 sections of S and of SP."""
    rows, N = E.shape
    has_noise = noise.shape[1] > 0
    has_dist = dist.shape[1] > 0
    per_sample_w = weight.shape[0] > 1
    nS = S.shape[0]
    nP = SP.shape[0]
    s0b0, s0b1, s0b2, s0a1, s0a2 = S[0, 0], S[0, 1], S[0, 2], S[0, 3], S[0, 4]
    s1b0, s1b1, s1b2, s1a1, s1a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nS > 1:
        s1b0, s1b1, s1b2, s1a1, s1a2 = S[1, 0], S[1, 1], S[1, 2], S[1, 3], S[1, 4]
    s2b0, s2b1, s2b2, s2a1, s2a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nS > 2:
        s2b0, s2b1, s2b2, s2a1, s2a2 = S[2, 0], S[2, 1], S[2, 2], S[2, 3], S[2, 4]
    s3b0, s3b1, s3b2, s3a1, s3a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nS > 3:
        s3b0, s3b1, s3b2, s3a1, s3a2 = S[3, 0], S[3, 1], S[3, 2], S[3, 3], S[3, 4]
    p0b0, p0b1, p0b2, p0a1, p0a2 = SP[0, 0], SP[0, 1], SP[0, 2], SP[0, 3], SP[0, 4]
    p1b0, p1b1, p1b2, p1a1, p1a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nP > 1:
        p1b0, p1b1, p1b2, p1a1, p1a2 = SP[1, 0], SP[1, 1], SP[1, 2], SP[1, 3], SP[1, 4]
    p2b0, p2b1, p2b2, p2a1, p2a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nP > 2:
        p2b0, p2b1, p2b2, p2a1, p2a2 = SP[2, 0], SP[2, 1], SP[2, 2], SP[2, 3], SP[2, 4]
    p3b0, p3b1, p3b2, p3a1, p3a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nP > 3:
        p3b0, p3b1, p3b2, p3a1, p3a2 = SP[3, 0], SP[3, 1], SP[3, 2], SP[3, 3], SP[3, 4]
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
        s0z0 = s0z1 = s1z0 = s1z1 = s2z0 = s2z1 = s3z0 = s3z1 = 0.0
        p0z0 = p0z1 = p1z0 = p1z1 = p2z0 = p2z1 = p3z0 = p3z1 = 0.0
        acc = 0.0
        peak = 0.0
        finite = True
        countdown = FLUSH_EVERY
        for k in range(N):
            fk = 0.0
            for j in range(n_cols):
                fk += psi_row[k, j] * th[j]
            f[k] = fk
            if fk - fk != 0.0:
                finite = False
            loop = 0.0
            if has_dist and k >= delay_SP:
                v = dist[i, k - delay_SP]
                y = p0b0 * v + p0z0
                p0z0 = p0b1 * v - p0a1 * y + p0z1
                p0z1 = p0b2 * v - p0a2 * y
                v = y
                if nP > 1:
                    y = p1b0 * v + p1z0
                    p1z0 = p1b1 * v - p1a1 * y + p1z1
                    p1z1 = p1b2 * v - p1a2 * y
                    v = y
                if nP > 2:
                    y = p2b0 * v + p2z0
                    p2z0 = p2b1 * v - p2a1 * y + p2z1
                    p2z1 = p2b2 * v - p2a2 * y
                    v = y
                if nP > 3:
                    y = p3b0 * v + p3z0
                    p3z0 = p3b1 * v - p3a1 * y + p3z1
                    p3z1 = p3b2 * v - p3a2 * y
                    v = y
                loop = v
            for j in range(n_cols):
                loop += sp_row[k, j] * th[j]
            if has_noise and k >= delay_S:
                v = noise_std * noise[i, k - delay_S]
                y = s0b0 * v + s0z0
                s0z0 = s0b1 * v - s0a1 * y + s0z1
                s0z1 = s0b2 * v - s0a2 * y
                v = y
                if nS > 1:
                    y = s1b0 * v + s1z0
                    s1z0 = s1b1 * v - s1a1 * y + s1z1
                    s1z1 = s1b2 * v - s1a2 * y
                    v = y
                if nS > 2:
                    y = s2b0 * v + s2z0
                    s2z0 = s2b1 * v - s2a1 * y + s2z1
                    s2z1 = s2b2 * v - s2a2 * y
                    v = y
                if nS > 3:
                    y = s3b0 * v + s3z0
                    s3z0 = s3b1 * v - s3a1 * y + s3z1
                    s3z1 = s3b2 * v - s3a2 * y
                    v = y
                sv = v
                loop += sv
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
                s0z0 = _ftz(s0z0)
                s0z1 = _ftz(s0z1)
                s1z0 = _ftz(s1z0)
                s1z1 = _ftz(s1z1)
                s2z0 = _ftz(s2z0)
                s2z1 = _ftz(s2z1)
                s3z0 = _ftz(s3z0)
                s3z1 = _ftz(s3z1)
                p0z0 = _ftz(p0z0)
                p0z1 = _ftz(p0z1)
                p1z0 = _ftz(p1z0)
                p1z1 = _ftz(p1z1)
                p2z0 = _ftz(p2z0)
                p2z1 = _ftz(p2z1)
                p3z0 = _ftz(p3z0)
                p3z1 = _ftz(p3z1)
        cost[i] = acc
        max_abs[i] = peak
        f_finite[i] = finite


@njit(cache=True, error_model="numpy")
def _fast_free_4(psi, sp_psi, r, Sr, theta, causal, anti, gain, n_ext, S, delay_S, SP, delay_SP,
                 weight, noise, noise_std, dist, E, Y, F, cost, max_abs, f_finite, ext):
    """``run_block_fast`` for mode free, at most 4 sections of S and of SP."""
    rows, N = E.shape
    has_noise = noise.shape[1] > 0
    has_dist = dist.shape[1] > 0
    per_sample_w = weight.shape[0] > 1
    nS = S.shape[0]
    nP = SP.shape[0]
    s0b0, s0b1, s0b2, s0a1, s0a2 = S[0, 0], S[0, 1], S[0, 2], S[0, 3], S[0, 4]
    s1b0, s1b1, s1b2, s1a1, s1a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nS > 1:
        s1b0, s1b1, s1b2, s1a1, s1a2 = S[1, 0], S[1, 1], S[1, 2], S[1, 3], S[1, 4]
    s2b0, s2b1, s2b2, s2a1, s2a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nS > 2:
        s2b0, s2b1, s2b2, s2a1, s2a2 = S[2, 0], S[2, 1], S[2, 2], S[2, 3], S[2, 4]
    s3b0, s3b1, s3b2, s3a1, s3a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nS > 3:
        s3b0, s3b1, s3b2, s3a1, s3a2 = S[3, 0], S[3, 1], S[3, 2], S[3, 3], S[3, 4]
    p0b0, p0b1, p0b2, p0a1, p0a2 = SP[0, 0], SP[0, 1], SP[0, 2], SP[0, 3], SP[0, 4]
    p1b0, p1b1, p1b2, p1a1, p1a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nP > 1:
        p1b0, p1b1, p1b2, p1a1, p1a2 = SP[1, 0], SP[1, 1], SP[1, 2], SP[1, 3], SP[1, 4]
    p2b0, p2b1, p2b2, p2a1, p2a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nP > 2:
        p2b0, p2b1, p2b2, p2a1, p2a2 = SP[2, 0], SP[2, 1], SP[2, 2], SP[2, 3], SP[2, 4]
    p3b0, p3b1, p3b2, p3a1, p3a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nP > 3:
        p3b0, p3b1, p3b2, p3a1, p3a2 = SP[3, 0], SP[3, 1], SP[3, 2], SP[3, 3], SP[3, 4]
    for i in range(rows):
        th = theta[i]
        f = F[i]
        e_row = E[i]
        y_row = Y[i]
        ti = i if r.shape[0] > 1 else 0
        r_row = r[ti]
        sr_row = Sr[ti]
        s0z0 = s0z1 = s1z0 = s1z1 = s2z0 = s2z1 = s3z0 = s3z1 = 0.0
        p0z0 = p0z1 = p1z0 = p1z1 = p2z0 = p2z1 = p3z0 = p3z1 = 0.0
        acc = 0.0
        peak = 0.0
        finite = True
        countdown = FLUSH_EVERY
        for k in range(N):
            fk = th[k]
            f[k] = fk
            if fk - fk != 0.0:
                finite = False
            loop = 0.0
            if k >= delay_SP:
                force = f[k - delay_SP]
                if has_dist:
                    force += dist[i, k - delay_SP]
                v = force
                y = p0b0 * v + p0z0
                p0z0 = p0b1 * v - p0a1 * y + p0z1
                p0z1 = p0b2 * v - p0a2 * y
                v = y
                if nP > 1:
                    y = p1b0 * v + p1z0
                    p1z0 = p1b1 * v - p1a1 * y + p1z1
                    p1z1 = p1b2 * v - p1a2 * y
                    v = y
                if nP > 2:
                    y = p2b0 * v + p2z0
                    p2z0 = p2b1 * v - p2a1 * y + p2z1
                    p2z1 = p2b2 * v - p2a2 * y
                    v = y
                if nP > 3:
                    y = p3b0 * v + p3z0
                    p3z0 = p3b1 * v - p3a1 * y + p3z1
                    p3z1 = p3b2 * v - p3a2 * y
                    v = y
                loop = v
            if has_noise and k >= delay_S:
                v = noise_std * noise[i, k - delay_S]
                y = s0b0 * v + s0z0
                s0z0 = s0b1 * v - s0a1 * y + s0z1
                s0z1 = s0b2 * v - s0a2 * y
                v = y
                if nS > 1:
                    y = s1b0 * v + s1z0
                    s1z0 = s1b1 * v - s1a1 * y + s1z1
                    s1z1 = s1b2 * v - s1a2 * y
                    v = y
                if nS > 2:
                    y = s2b0 * v + s2z0
                    s2z0 = s2b1 * v - s2a1 * y + s2z1
                    s2z1 = s2b2 * v - s2a2 * y
                    v = y
                if nS > 3:
                    y = s3b0 * v + s3z0
                    s3z0 = s3b1 * v - s3a1 * y + s3z1
                    s3z1 = s3b2 * v - s3a2 * y
                    v = y
                sv = v
                loop += sv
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
                s0z0 = _ftz(s0z0)
                s0z1 = _ftz(s0z1)
                s1z0 = _ftz(s1z0)
                s1z1 = _ftz(s1z1)
                s2z0 = _ftz(s2z0)
                s2z1 = _ftz(s2z1)
                s3z0 = _ftz(s3z0)
                s3z1 = _ftz(s3z1)
                p0z0 = _ftz(p0z0)
                p0z1 = _ftz(p0z1)
                p1z0 = _ftz(p1z0)
                p1z1 = _ftz(p1z1)
                p2z0 = _ftz(p2z0)
                p2z1 = _ftz(p2z1)
                p3z0 = _ftz(p3z0)
                p3z1 = _ftz(p3z1)
        cost[i] = acc
        max_abs[i] = peak
        f_finite[i] = finite


@njit(cache=True, error_model="numpy")
def _fast_rational_6(psi, sp_psi, r, Sr, theta, causal, anti, gain, n_ext, S, delay_S, SP, delay_SP,
                     weight, noise, noise_std, dist, E, Y, F, cost, max_abs, f_finite, ext):
    """``run_block_fast`` for mode rational, at most 6 sections of S and of SP."""
    rows, N = E.shape
    has_noise = noise.shape[1] > 0
    has_dist = dist.shape[1] > 0
    per_sample_w = weight.shape[0] > 1
    nS = S.shape[0]
    nP = SP.shape[0]
    nC = causal.shape[1]
    nA = anti.shape[1]
    s0b0, s0b1, s0b2, s0a1, s0a2 = S[0, 0], S[0, 1], S[0, 2], S[0, 3], S[0, 4]
    s1b0, s1b1, s1b2, s1a1, s1a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nS > 1:
        s1b0, s1b1, s1b2, s1a1, s1a2 = S[1, 0], S[1, 1], S[1, 2], S[1, 3], S[1, 4]
    s2b0, s2b1, s2b2, s2a1, s2a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nS > 2:
        s2b0, s2b1, s2b2, s2a1, s2a2 = S[2, 0], S[2, 1], S[2, 2], S[2, 3], S[2, 4]
    s3b0, s3b1, s3b2, s3a1, s3a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nS > 3:
        s3b0, s3b1, s3b2, s3a1, s3a2 = S[3, 0], S[3, 1], S[3, 2], S[3, 3], S[3, 4]
    s4b0, s4b1, s4b2, s4a1, s4a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nS > 4:
        s4b0, s4b1, s4b2, s4a1, s4a2 = S[4, 0], S[4, 1], S[4, 2], S[4, 3], S[4, 4]
    s5b0, s5b1, s5b2, s5a1, s5a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nS > 5:
        s5b0, s5b1, s5b2, s5a1, s5a2 = S[5, 0], S[5, 1], S[5, 2], S[5, 3], S[5, 4]
    p0b0, p0b1, p0b2, p0a1, p0a2 = SP[0, 0], SP[0, 1], SP[0, 2], SP[0, 3], SP[0, 4]
    p1b0, p1b1, p1b2, p1a1, p1a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nP > 1:
        p1b0, p1b1, p1b2, p1a1, p1a2 = SP[1, 0], SP[1, 1], SP[1, 2], SP[1, 3], SP[1, 4]
    p2b0, p2b1, p2b2, p2a1, p2a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nP > 2:
        p2b0, p2b1, p2b2, p2a1, p2a2 = SP[2, 0], SP[2, 1], SP[2, 2], SP[2, 3], SP[2, 4]
    p3b0, p3b1, p3b2, p3a1, p3a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nP > 3:
        p3b0, p3b1, p3b2, p3a1, p3a2 = SP[3, 0], SP[3, 1], SP[3, 2], SP[3, 3], SP[3, 4]
    p4b0, p4b1, p4b2, p4a1, p4a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nP > 4:
        p4b0, p4b1, p4b2, p4a1, p4a2 = SP[4, 0], SP[4, 1], SP[4, 2], SP[4, 3], SP[4, 4]
    p5b0, p5b1, p5b2, p5a1, p5a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nP > 5:
        p5b0, p5b1, p5b2, p5a1, p5a2 = SP[5, 0], SP[5, 1], SP[5, 2], SP[5, 3], SP[5, 4]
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
        s0z0 = s0z1 = s1z0 = s1z1 = s2z0 = s2z1 = s3z0 = s3z1 = s4z0 = s4z1 = s5z0 = s5z1 = 0.0
        p0z0 = p0z1 = p1z0 = p1z1 = p2z0 = p2z1 = p3z0 = p3z1 = p4z0 = p4z1 = p5z0 = p5z1 = 0.0
        g = gain[i]
        sec_c = causal[i]
        sec_a = anti[i]
        c0b0, c0b1, c0b2, c0a1, c0a2 = sec_c[0, 0], sec_c[0, 1], sec_c[0, 2], sec_c[0, 3], sec_c[0, 4]
        c1b0, c1b1, c1b2, c1a1, c1a2 = 0.0, 0.0, 0.0, 0.0, 0.0
        if nC > 1:
            c1b0, c1b1, c1b2, c1a1, c1a2 = sec_c[1, 0], sec_c[1, 1], sec_c[1, 2], sec_c[1, 3], sec_c[1, 4]
        a0b0, a0b1, a0b2, a0a1, a0a2 = sec_a[0, 0], sec_a[0, 1], sec_a[0, 2], sec_a[0, 3], sec_a[0, 4]
        a1b0, a1b1, a1b2, a1a1, a1a2 = 0.0, 0.0, 0.0, 0.0, 0.0
        if nA > 1:
            a1b0, a1b1, a1b2, a1a1, a1a2 = sec_a[1, 0], sec_a[1, 1], sec_a[1, 2], sec_a[1, 3], sec_a[1, 4]
        c0z0 = c0z1 = c1z0 = c1z1 = 0.0
        a0z0 = a0z1 = a1z0 = a1z1 = 0.0
        # backward: the anticausal part of B^-1 on x = (Psi_A r) theta_A, the input held at its last
        # value beyond the window, then continued with zero input before it
        x_end = 0.0
        for j in range(n_cols):
            x_end += psi_row[N - 1, j] * th[j]
        c = x_end
        y = c * (a0b0 + a0b1 + a0b2) / (1.0 + a0a1 + a0a2)
        a0z0 = y - a0b0 * c
        a0z1 = a0b2 * c - a0a2 * y
        c = y
        if nA > 1:
            y = c * (a1b0 + a1b1 + a1b2) / (1.0 + a1a1 + a1a2)
            a1z0 = y - a1b0 * c
            a1z1 = a1b2 * c - a1a2 * y
            c = y
        countdown = FLUSH_EVERY
        for k in range(N - 1, -1, -1):
            x = 0.0
            for j in range(n_cols):
                x += psi_row[k, j] * th[j]
            v = x
            y = a0b0 * v + a0z0
            a0z0 = a0b1 * v - a0a1 * y + a0z1
            a0z1 = a0b2 * v - a0a2 * y
            v = y
            if nA > 1:
                y = a1b0 * v + a1z0
                a1z0 = a1b1 * v - a1a1 * y + a1z1
                a1z1 = a1b2 * v - a1a2 * y
                v = y
            f[k] = v
            countdown -= 1
            if countdown == 0:
                countdown = FLUSH_EVERY
                a0z0 = _ftz(a0z0)
                a0z1 = _ftz(a0z1)
                a1z0 = _ftz(a1z0)
                a1z1 = _ftz(a1z1)
        m = n_ext[i]
        for j in range(m):
            v = 0.0
            y = a0b0 * v + a0z0
            a0z0 = a0b1 * v - a0a1 * y + a0z1
            a0z1 = a0b2 * v - a0a2 * y
            v = y
            if nA > 1:
                y = a1b0 * v + a1z0
                a1z0 = a1b1 * v - a1a1 * y + a1z1
                a1z1 = a1b2 * v - a1a2 * y
                v = y
            ext[j] = v
        for j in range(m - 1, -1, -1):  # the causal part from rest, long before the window
            v = g * ext[j]
            y = c0b0 * v + c0z0
            c0z0 = c0b1 * v - c0a1 * y + c0z1
            c0z1 = c0b2 * v - c0a2 * y
            v = y
            if nC > 1:
                y = c1b0 * v + c1z0
                c1z0 = c1b1 * v - c1a1 * y + c1z1
                c1z1 = c1b2 * v - c1a2 * y
                v = y
            ext[j] = v
        c0z0 = _ftz(c0z0)
        c0z1 = _ftz(c0z1)
        c1z0 = _ftz(c1z0)
        c1z1 = _ftz(c1z1)
        acc = 0.0
        peak = 0.0
        finite = True
        countdown = FLUSH_EVERY
        for k in range(N):
            v = g * f[k]
            y = c0b0 * v + c0z0
            c0z0 = c0b1 * v - c0a1 * y + c0z1
            c0z1 = c0b2 * v - c0a2 * y
            v = y
            if nC > 1:
                y = c1b0 * v + c1z0
                c1z0 = c1b1 * v - c1a1 * y + c1z1
                c1z1 = c1b2 * v - c1a2 * y
                v = y
            fk = v
            f[k] = fk
            if fk - fk != 0.0:
                finite = False
            loop = 0.0
            if k >= delay_SP:
                force = f[k - delay_SP]
                if has_dist:
                    force += dist[i, k - delay_SP]
                v = force
                y = p0b0 * v + p0z0
                p0z0 = p0b1 * v - p0a1 * y + p0z1
                p0z1 = p0b2 * v - p0a2 * y
                v = y
                if nP > 1:
                    y = p1b0 * v + p1z0
                    p1z0 = p1b1 * v - p1a1 * y + p1z1
                    p1z1 = p1b2 * v - p1a2 * y
                    v = y
                if nP > 2:
                    y = p2b0 * v + p2z0
                    p2z0 = p2b1 * v - p2a1 * y + p2z1
                    p2z1 = p2b2 * v - p2a2 * y
                    v = y
                if nP > 3:
                    y = p3b0 * v + p3z0
                    p3z0 = p3b1 * v - p3a1 * y + p3z1
                    p3z1 = p3b2 * v - p3a2 * y
                    v = y
                if nP > 4:
                    y = p4b0 * v + p4z0
                    p4z0 = p4b1 * v - p4a1 * y + p4z1
                    p4z1 = p4b2 * v - p4a2 * y
                    v = y
                if nP > 5:
                    y = p5b0 * v + p5z0
                    p5z0 = p5b1 * v - p5a1 * y + p5z1
                    p5z1 = p5b2 * v - p5a2 * y
                    v = y
                loop = v
            if has_noise and k >= delay_S:
                v = noise_std * noise[i, k - delay_S]
                y = s0b0 * v + s0z0
                s0z0 = s0b1 * v - s0a1 * y + s0z1
                s0z1 = s0b2 * v - s0a2 * y
                v = y
                if nS > 1:
                    y = s1b0 * v + s1z0
                    s1z0 = s1b1 * v - s1a1 * y + s1z1
                    s1z1 = s1b2 * v - s1a2 * y
                    v = y
                if nS > 2:
                    y = s2b0 * v + s2z0
                    s2z0 = s2b1 * v - s2a1 * y + s2z1
                    s2z1 = s2b2 * v - s2a2 * y
                    v = y
                if nS > 3:
                    y = s3b0 * v + s3z0
                    s3z0 = s3b1 * v - s3a1 * y + s3z1
                    s3z1 = s3b2 * v - s3a2 * y
                    v = y
                if nS > 4:
                    y = s4b0 * v + s4z0
                    s4z0 = s4b1 * v - s4a1 * y + s4z1
                    s4z1 = s4b2 * v - s4a2 * y
                    v = y
                if nS > 5:
                    y = s5b0 * v + s5z0
                    s5z0 = s5b1 * v - s5a1 * y + s5z1
                    s5z1 = s5b2 * v - s5a2 * y
                    v = y
                sv = v
                loop += sv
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
                s0z0 = _ftz(s0z0)
                s0z1 = _ftz(s0z1)
                s1z0 = _ftz(s1z0)
                s1z1 = _ftz(s1z1)
                s2z0 = _ftz(s2z0)
                s2z1 = _ftz(s2z1)
                s3z0 = _ftz(s3z0)
                s3z1 = _ftz(s3z1)
                s4z0 = _ftz(s4z0)
                s4z1 = _ftz(s4z1)
                s5z0 = _ftz(s5z0)
                s5z1 = _ftz(s5z1)
                p0z0 = _ftz(p0z0)
                p0z1 = _ftz(p0z1)
                p1z0 = _ftz(p1z0)
                p1z1 = _ftz(p1z1)
                p2z0 = _ftz(p2z0)
                p2z1 = _ftz(p2z1)
                p3z0 = _ftz(p3z0)
                p3z1 = _ftz(p3z1)
                p4z0 = _ftz(p4z0)
                p4z1 = _ftz(p4z1)
                p5z0 = _ftz(p5z0)
                p5z1 = _ftz(p5z1)
                c0z0 = _ftz(c0z0)
                c0z1 = _ftz(c0z1)
                c1z0 = _ftz(c1z0)
                c1z1 = _ftz(c1z1)
        cost[i] = acc
        max_abs[i] = peak
        f_finite[i] = finite


@njit(cache=True, error_model="numpy")
def _fast_linear_6(psi, sp_psi, r, Sr, theta, causal, anti, gain, n_ext, S, delay_S, SP, delay_SP,
                   weight, noise, noise_std, dist, E, Y, F, cost, max_abs, f_finite, ext):
    """``run_block_fast`` for mode linear, at most 6 sections of S and of SP."""
    rows, N = E.shape
    has_noise = noise.shape[1] > 0
    has_dist = dist.shape[1] > 0
    per_sample_w = weight.shape[0] > 1
    nS = S.shape[0]
    nP = SP.shape[0]
    s0b0, s0b1, s0b2, s0a1, s0a2 = S[0, 0], S[0, 1], S[0, 2], S[0, 3], S[0, 4]
    s1b0, s1b1, s1b2, s1a1, s1a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nS > 1:
        s1b0, s1b1, s1b2, s1a1, s1a2 = S[1, 0], S[1, 1], S[1, 2], S[1, 3], S[1, 4]
    s2b0, s2b1, s2b2, s2a1, s2a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nS > 2:
        s2b0, s2b1, s2b2, s2a1, s2a2 = S[2, 0], S[2, 1], S[2, 2], S[2, 3], S[2, 4]
    s3b0, s3b1, s3b2, s3a1, s3a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nS > 3:
        s3b0, s3b1, s3b2, s3a1, s3a2 = S[3, 0], S[3, 1], S[3, 2], S[3, 3], S[3, 4]
    s4b0, s4b1, s4b2, s4a1, s4a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nS > 4:
        s4b0, s4b1, s4b2, s4a1, s4a2 = S[4, 0], S[4, 1], S[4, 2], S[4, 3], S[4, 4]
    s5b0, s5b1, s5b2, s5a1, s5a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nS > 5:
        s5b0, s5b1, s5b2, s5a1, s5a2 = S[5, 0], S[5, 1], S[5, 2], S[5, 3], S[5, 4]
    p0b0, p0b1, p0b2, p0a1, p0a2 = SP[0, 0], SP[0, 1], SP[0, 2], SP[0, 3], SP[0, 4]
    p1b0, p1b1, p1b2, p1a1, p1a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nP > 1:
        p1b0, p1b1, p1b2, p1a1, p1a2 = SP[1, 0], SP[1, 1], SP[1, 2], SP[1, 3], SP[1, 4]
    p2b0, p2b1, p2b2, p2a1, p2a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nP > 2:
        p2b0, p2b1, p2b2, p2a1, p2a2 = SP[2, 0], SP[2, 1], SP[2, 2], SP[2, 3], SP[2, 4]
    p3b0, p3b1, p3b2, p3a1, p3a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nP > 3:
        p3b0, p3b1, p3b2, p3a1, p3a2 = SP[3, 0], SP[3, 1], SP[3, 2], SP[3, 3], SP[3, 4]
    p4b0, p4b1, p4b2, p4a1, p4a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nP > 4:
        p4b0, p4b1, p4b2, p4a1, p4a2 = SP[4, 0], SP[4, 1], SP[4, 2], SP[4, 3], SP[4, 4]
    p5b0, p5b1, p5b2, p5a1, p5a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nP > 5:
        p5b0, p5b1, p5b2, p5a1, p5a2 = SP[5, 0], SP[5, 1], SP[5, 2], SP[5, 3], SP[5, 4]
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
        s0z0 = s0z1 = s1z0 = s1z1 = s2z0 = s2z1 = s3z0 = s3z1 = s4z0 = s4z1 = s5z0 = s5z1 = 0.0
        p0z0 = p0z1 = p1z0 = p1z1 = p2z0 = p2z1 = p3z0 = p3z1 = p4z0 = p4z1 = p5z0 = p5z1 = 0.0
        acc = 0.0
        peak = 0.0
        finite = True
        countdown = FLUSH_EVERY
        for k in range(N):
            fk = 0.0
            for j in range(n_cols):
                fk += psi_row[k, j] * th[j]
            f[k] = fk
            if fk - fk != 0.0:
                finite = False
            loop = 0.0
            if has_dist and k >= delay_SP:
                v = dist[i, k - delay_SP]
                y = p0b0 * v + p0z0
                p0z0 = p0b1 * v - p0a1 * y + p0z1
                p0z1 = p0b2 * v - p0a2 * y
                v = y
                if nP > 1:
                    y = p1b0 * v + p1z0
                    p1z0 = p1b1 * v - p1a1 * y + p1z1
                    p1z1 = p1b2 * v - p1a2 * y
                    v = y
                if nP > 2:
                    y = p2b0 * v + p2z0
                    p2z0 = p2b1 * v - p2a1 * y + p2z1
                    p2z1 = p2b2 * v - p2a2 * y
                    v = y
                if nP > 3:
                    y = p3b0 * v + p3z0
                    p3z0 = p3b1 * v - p3a1 * y + p3z1
                    p3z1 = p3b2 * v - p3a2 * y
                    v = y
                if nP > 4:
                    y = p4b0 * v + p4z0
                    p4z0 = p4b1 * v - p4a1 * y + p4z1
                    p4z1 = p4b2 * v - p4a2 * y
                    v = y
                if nP > 5:
                    y = p5b0 * v + p5z0
                    p5z0 = p5b1 * v - p5a1 * y + p5z1
                    p5z1 = p5b2 * v - p5a2 * y
                    v = y
                loop = v
            for j in range(n_cols):
                loop += sp_row[k, j] * th[j]
            if has_noise and k >= delay_S:
                v = noise_std * noise[i, k - delay_S]
                y = s0b0 * v + s0z0
                s0z0 = s0b1 * v - s0a1 * y + s0z1
                s0z1 = s0b2 * v - s0a2 * y
                v = y
                if nS > 1:
                    y = s1b0 * v + s1z0
                    s1z0 = s1b1 * v - s1a1 * y + s1z1
                    s1z1 = s1b2 * v - s1a2 * y
                    v = y
                if nS > 2:
                    y = s2b0 * v + s2z0
                    s2z0 = s2b1 * v - s2a1 * y + s2z1
                    s2z1 = s2b2 * v - s2a2 * y
                    v = y
                if nS > 3:
                    y = s3b0 * v + s3z0
                    s3z0 = s3b1 * v - s3a1 * y + s3z1
                    s3z1 = s3b2 * v - s3a2 * y
                    v = y
                if nS > 4:
                    y = s4b0 * v + s4z0
                    s4z0 = s4b1 * v - s4a1 * y + s4z1
                    s4z1 = s4b2 * v - s4a2 * y
                    v = y
                if nS > 5:
                    y = s5b0 * v + s5z0
                    s5z0 = s5b1 * v - s5a1 * y + s5z1
                    s5z1 = s5b2 * v - s5a2 * y
                    v = y
                sv = v
                loop += sv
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
                s0z0 = _ftz(s0z0)
                s0z1 = _ftz(s0z1)
                s1z0 = _ftz(s1z0)
                s1z1 = _ftz(s1z1)
                s2z0 = _ftz(s2z0)
                s2z1 = _ftz(s2z1)
                s3z0 = _ftz(s3z0)
                s3z1 = _ftz(s3z1)
                s4z0 = _ftz(s4z0)
                s4z1 = _ftz(s4z1)
                s5z0 = _ftz(s5z0)
                s5z1 = _ftz(s5z1)
                p0z0 = _ftz(p0z0)
                p0z1 = _ftz(p0z1)
                p1z0 = _ftz(p1z0)
                p1z1 = _ftz(p1z1)
                p2z0 = _ftz(p2z0)
                p2z1 = _ftz(p2z1)
                p3z0 = _ftz(p3z0)
                p3z1 = _ftz(p3z1)
                p4z0 = _ftz(p4z0)
                p4z1 = _ftz(p4z1)
                p5z0 = _ftz(p5z0)
                p5z1 = _ftz(p5z1)
        cost[i] = acc
        max_abs[i] = peak
        f_finite[i] = finite


@njit(cache=True, error_model="numpy")
def _fast_free_6(psi, sp_psi, r, Sr, theta, causal, anti, gain, n_ext, S, delay_S, SP, delay_SP,
                 weight, noise, noise_std, dist, E, Y, F, cost, max_abs, f_finite, ext):
    """``run_block_fast`` for mode free, at most 6 sections of S and of SP."""
    rows, N = E.shape
    has_noise = noise.shape[1] > 0
    has_dist = dist.shape[1] > 0
    per_sample_w = weight.shape[0] > 1
    nS = S.shape[0]
    nP = SP.shape[0]
    s0b0, s0b1, s0b2, s0a1, s0a2 = S[0, 0], S[0, 1], S[0, 2], S[0, 3], S[0, 4]
    s1b0, s1b1, s1b2, s1a1, s1a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nS > 1:
        s1b0, s1b1, s1b2, s1a1, s1a2 = S[1, 0], S[1, 1], S[1, 2], S[1, 3], S[1, 4]
    s2b0, s2b1, s2b2, s2a1, s2a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nS > 2:
        s2b0, s2b1, s2b2, s2a1, s2a2 = S[2, 0], S[2, 1], S[2, 2], S[2, 3], S[2, 4]
    s3b0, s3b1, s3b2, s3a1, s3a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nS > 3:
        s3b0, s3b1, s3b2, s3a1, s3a2 = S[3, 0], S[3, 1], S[3, 2], S[3, 3], S[3, 4]
    s4b0, s4b1, s4b2, s4a1, s4a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nS > 4:
        s4b0, s4b1, s4b2, s4a1, s4a2 = S[4, 0], S[4, 1], S[4, 2], S[4, 3], S[4, 4]
    s5b0, s5b1, s5b2, s5a1, s5a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nS > 5:
        s5b0, s5b1, s5b2, s5a1, s5a2 = S[5, 0], S[5, 1], S[5, 2], S[5, 3], S[5, 4]
    p0b0, p0b1, p0b2, p0a1, p0a2 = SP[0, 0], SP[0, 1], SP[0, 2], SP[0, 3], SP[0, 4]
    p1b0, p1b1, p1b2, p1a1, p1a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nP > 1:
        p1b0, p1b1, p1b2, p1a1, p1a2 = SP[1, 0], SP[1, 1], SP[1, 2], SP[1, 3], SP[1, 4]
    p2b0, p2b1, p2b2, p2a1, p2a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nP > 2:
        p2b0, p2b1, p2b2, p2a1, p2a2 = SP[2, 0], SP[2, 1], SP[2, 2], SP[2, 3], SP[2, 4]
    p3b0, p3b1, p3b2, p3a1, p3a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nP > 3:
        p3b0, p3b1, p3b2, p3a1, p3a2 = SP[3, 0], SP[3, 1], SP[3, 2], SP[3, 3], SP[3, 4]
    p4b0, p4b1, p4b2, p4a1, p4a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nP > 4:
        p4b0, p4b1, p4b2, p4a1, p4a2 = SP[4, 0], SP[4, 1], SP[4, 2], SP[4, 3], SP[4, 4]
    p5b0, p5b1, p5b2, p5a1, p5a2 = 0.0, 0.0, 0.0, 0.0, 0.0
    if nP > 5:
        p5b0, p5b1, p5b2, p5a1, p5a2 = SP[5, 0], SP[5, 1], SP[5, 2], SP[5, 3], SP[5, 4]
    for i in range(rows):
        th = theta[i]
        f = F[i]
        e_row = E[i]
        y_row = Y[i]
        ti = i if r.shape[0] > 1 else 0
        r_row = r[ti]
        sr_row = Sr[ti]
        s0z0 = s0z1 = s1z0 = s1z1 = s2z0 = s2z1 = s3z0 = s3z1 = s4z0 = s4z1 = s5z0 = s5z1 = 0.0
        p0z0 = p0z1 = p1z0 = p1z1 = p2z0 = p2z1 = p3z0 = p3z1 = p4z0 = p4z1 = p5z0 = p5z1 = 0.0
        acc = 0.0
        peak = 0.0
        finite = True
        countdown = FLUSH_EVERY
        for k in range(N):
            fk = th[k]
            f[k] = fk
            if fk - fk != 0.0:
                finite = False
            loop = 0.0
            if k >= delay_SP:
                force = f[k - delay_SP]
                if has_dist:
                    force += dist[i, k - delay_SP]
                v = force
                y = p0b0 * v + p0z0
                p0z0 = p0b1 * v - p0a1 * y + p0z1
                p0z1 = p0b2 * v - p0a2 * y
                v = y
                if nP > 1:
                    y = p1b0 * v + p1z0
                    p1z0 = p1b1 * v - p1a1 * y + p1z1
                    p1z1 = p1b2 * v - p1a2 * y
                    v = y
                if nP > 2:
                    y = p2b0 * v + p2z0
                    p2z0 = p2b1 * v - p2a1 * y + p2z1
                    p2z1 = p2b2 * v - p2a2 * y
                    v = y
                if nP > 3:
                    y = p3b0 * v + p3z0
                    p3z0 = p3b1 * v - p3a1 * y + p3z1
                    p3z1 = p3b2 * v - p3a2 * y
                    v = y
                if nP > 4:
                    y = p4b0 * v + p4z0
                    p4z0 = p4b1 * v - p4a1 * y + p4z1
                    p4z1 = p4b2 * v - p4a2 * y
                    v = y
                if nP > 5:
                    y = p5b0 * v + p5z0
                    p5z0 = p5b1 * v - p5a1 * y + p5z1
                    p5z1 = p5b2 * v - p5a2 * y
                    v = y
                loop = v
            if has_noise and k >= delay_S:
                v = noise_std * noise[i, k - delay_S]
                y = s0b0 * v + s0z0
                s0z0 = s0b1 * v - s0a1 * y + s0z1
                s0z1 = s0b2 * v - s0a2 * y
                v = y
                if nS > 1:
                    y = s1b0 * v + s1z0
                    s1z0 = s1b1 * v - s1a1 * y + s1z1
                    s1z1 = s1b2 * v - s1a2 * y
                    v = y
                if nS > 2:
                    y = s2b0 * v + s2z0
                    s2z0 = s2b1 * v - s2a1 * y + s2z1
                    s2z1 = s2b2 * v - s2a2 * y
                    v = y
                if nS > 3:
                    y = s3b0 * v + s3z0
                    s3z0 = s3b1 * v - s3a1 * y + s3z1
                    s3z1 = s3b2 * v - s3a2 * y
                    v = y
                if nS > 4:
                    y = s4b0 * v + s4z0
                    s4z0 = s4b1 * v - s4a1 * y + s4z1
                    s4z1 = s4b2 * v - s4a2 * y
                    v = y
                if nS > 5:
                    y = s5b0 * v + s5z0
                    s5z0 = s5b1 * v - s5a1 * y + s5z1
                    s5z1 = s5b2 * v - s5a2 * y
                    v = y
                sv = v
                loop += sv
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
                s0z0 = _ftz(s0z0)
                s0z1 = _ftz(s0z1)
                s1z0 = _ftz(s1z0)
                s1z1 = _ftz(s1z1)
                s2z0 = _ftz(s2z0)
                s2z1 = _ftz(s2z1)
                s3z0 = _ftz(s3z0)
                s3z1 = _ftz(s3z1)
                s4z0 = _ftz(s4z0)
                s4z1 = _ftz(s4z1)
                s5z0 = _ftz(s5z0)
                s5z1 = _ftz(s5z1)
                p0z0 = _ftz(p0z0)
                p0z1 = _ftz(p0z1)
                p1z0 = _ftz(p1z0)
                p1z1 = _ftz(p1z1)
                p2z0 = _ftz(p2z0)
                p2z1 = _ftz(p2z1)
                p3z0 = _ftz(p3z0)
                p3z1 = _ftz(p3z1)
                p4z0 = _ftz(p4z0)
                p4z1 = _ftz(p4z1)
                p5z0 = _ftz(p5z0)
                p5z1 = _ftz(p5z1)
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


def run_block_fast(mode, psi, sp_psi, r, Sr, theta, causal, anti, gain, n_ext, S, delay_S, SP, delay_SP,
                   weight, noise, noise_std, dist, E, Y, F, cost, max_abs, f_finite, ext):
    """``run_block`` with the filter states in local variables: for at most 6 sections of S and of SP
    and 2 of each part of B^-1 (``fits_fast``); one compiled function per mode and loop size (the
    smallest that holds S and SP). Generated by tools/gen_trial_kernel.py."""
    need = max(S.shape[0], SP.shape[0])
    size = next(n for n in _LOOP_SIZES if n >= need)
    _FAST[mode, size](psi, sp_psi, r, Sr, theta, causal, anti, gain, n_ext, S, delay_S, SP, delay_SP,
                      weight, noise, noise_std, dist, E, Y, F, cost, max_abs, f_finite, ext)


def fits_fast(S, SP, causal, anti):
    """True when ``run_block_fast`` can run these filters (at most 6 loop and 2 B^-1 sections)."""
    return S.shape[0] <= 6 and SP.shape[0] <= 6 and causal.shape[1] <= 2 and anti.shape[1] <= 2


FAST_LOOP_SECTIONS = 6
FAST_BINV_SECTIONS = 2
# --- END GENERATED ---
