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
from numba import njit

#: States below this magnitude are zeroed (far below anything physical: metres, newtons).
FLUSH_THRESHOLD = 1e-200
#: Samples between two flushes of the filter states. From 1e-200 to the subnormal range (2.2e-308) a
#: state needs 108 decades, which a pole of magnitude > 0.38 cannot fall in 256 samples.
FLUSH_EVERY = 256

MODE_RATIONAL = 0  # f = B(theta)^-1 (Psi_A r) theta_A (anticausal part backward, causal part forward)
MODE_LINEAR = 1  # f = (Psi r) theta and SP f = (SP Psi r) theta from the task's cache
MODE_FREE = 2  # f = theta (a signal of N samples)


@njit(cache=True)
def _section_chain(sec, z, x):
    """Push one sample x through the cascade ``sec`` with states ``z`` (updated); return the output."""
    for s in range(sec.shape[0]):
        y = sec[s, 0] * x + z[s, 0]
        z[s, 0] = sec[s, 1] * x - sec[s, 3] * y + z[s, 1]
        z[s, 1] = sec[s, 2] * x - sec[s, 4] * y
        x = y
    return x


@njit(cache=True)
def _flush(z):
    for s in range(z.shape[0]):
        for j in range(2):
            if abs(z[s, j]) < FLUSH_THRESHOLD:
                z[s, j] = 0.0


@njit(cache=True)
def _steady_state(sec, z, c):
    """Set the states of the cascade to the steady state of a constant input c (no pole at z = 1)."""
    for s in range(sec.shape[0]):
        y = c * (sec[s, 0] + sec[s, 1] + sec[s, 2]) / (1.0 + sec[s, 3] + sec[s, 4])
        z[s, 0] = y - sec[s, 0] * c
        z[s, 1] = sec[s, 2] * c - sec[s, 4] * y
        c = y


@njit(cache=True)
def _dot(a, b):
    acc = 0.0
    for j in range(a.shape[0]):
        acc += a[j] * b[j]
    return acc


@njit(cache=True)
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
        if mode == MODE_RATIONAL:
            # backward: u = anticausal part of B^-1 applied to x = (Psi_A r) theta_A, the input held at its
            # last value beyond the window (a settled move), then continued with zero input before it
            sec_a = anti[i]
            _steady_state(sec_a, za, _dot(psi[ri, N - 1], th))
            for k in range(N - 1, -1, -1):
                f[k] = _section_chain(sec_a, za, _dot(psi[ri, k], th))
                if k % FLUSH_EVERY == 0:
                    _flush(za)
            m = n_ext[i]
            for j in range(m):  # ext[j] is u at time -1 - j (pre-actuation before the window)
                ext[j] = _section_chain(sec_a, za, 0.0)
                if j % FLUSH_EVERY == 0:
                    _flush(za)
            sec_c = causal[i]
            zc[:, :] = 0.0
            g = gain[i]
            for j in range(m - 1, -1, -1):  # the causal part from rest, long before the window
                _section_chain(sec_c, zc, g * ext[j])
                if j % FLUSH_EVERY == 0:
                    _flush(zc)
        zS[:, :] = 0.0
        zSP[:, :] = 0.0
        acc = 0.0
        peak = 0.0
        finite = True
        for k in range(N):
            if mode == MODE_RATIONAL:
                fk = _section_chain(causal[i], zc, gain[i] * f[k])
            elif mode == MODE_LINEAR:
                fk = _dot(psi[ri, k], th)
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
                loop += _dot(sp_psi[ri, k], th)
            if has_noise and k >= delay_S:
                loop += _section_chain(S, zS, noise_std * noise[i, k - delay_S])
            ek = Sr[ti, k] - loop
            E[i, k] = ek
            Y[i, k] = r[ti, k] - ek
            wk = weight[k] if per_sample_w else weight[0]
            acc += wk * ek * ek
            a = abs(ek)
            if a > peak:
                peak = a
            if k % FLUSH_EVERY == 0:
                _flush(zS)
                _flush(zSP)
                if mode == MODE_RATIONAL:
                    _flush(zc)
        cost[i] = acc
        max_abs[i] = peak
        f_finite[i] = finite
