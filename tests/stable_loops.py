"""Random stable plant/controller pairs of motion stages, for tests of loop acceptance and accuracy.

A plant is a rigid body plus 1-3 flexible modes in modal form (force in N to position in m):

    P(s) = 1/(m s^2) + sum_i g_i / (s^2 + 2 zeta_i w_i s + w_i^2),

with rigid-body mass m (0.5-200 kg), mode frequencies w_i / 2 pi between 20 Hz and Nyquist/4,
damping ratios 0.002-0.05 and modal gains g_i = alpha_i / m; collocated plants have all alpha_i > 0,
non-collocated ones at least one alpha_i < 0. Ts is log-uniform in [1/10000, 1/1000] s. The controller
is ``ratff_gym.plants.pid_lead_lowpass`` at a crossover a factor 4-15 below the first mode, designed on
the rigid-body mass. Pairs whose closed loop is unstable are skipped (checked here, independently of
``ratff_gym.loop``).

Every pair comes in two forms that describe the same system: ``"ss"`` (the modal state-space plant and
the controller's state space) and ``"tf"`` (the plant's continuous transfer function, numerator and
denominator multiplied out from the modal terms as a user would type them, and the controller as a
discrete transfer function). :func:`reference_error` simulates the loop independently of ratff_gym: the
modal plant ZOH-sampled by a matrix exponential and a plain state-space loop (``scipy.signal.dlsim``).
"""

from __future__ import annotations

from dataclasses import dataclass

import control as ct
import numpy as np
import scipy.linalg as sla
from scipy import signal

from ratff_gym.plants import pid_lead_lowpass


@dataclass(frozen=True)
class RandomStage:
    """Physical parameters of one random plant/controller pair (SI units, Hz for frequencies)."""

    mass: float
    mode_hz: tuple[float, ...]
    zeta: tuple[float, ...]
    alpha: tuple[float, ...]
    Ts: float
    crossover_hz: float

    @property
    def collocated(self) -> bool:
        """True when every modal gain is positive."""
        return all(a > 0 for a in self.alpha)

    def plant_ss(self) -> ct.StateSpace:
        """The continuous modal state-space plant."""
        n = 2 + 2 * len(self.mode_hz)
        A = np.zeros((n, n))
        B = np.zeros((n, 1))
        C = np.zeros((1, n))
        A[0, 1] = 1.0
        B[1, 0] = 1.0 / self.mass
        C[0, 0] = 1.0
        for i, (f, z, a) in enumerate(zip(self.mode_hz, self.zeta, self.alpha, strict=True)):
            w = 2 * np.pi * f
            k = 2 + 2 * i
            A[k, k + 1] = 1.0
            A[k + 1, k] = -w * w
            A[k + 1, k + 1] = -2 * z * w
            B[k + 1, 0] = 1.0 / self.mass  # modal gain alpha/m split as (1/m) input, alpha output
            C[0, k] = a
        return ct.ss(A, B, C, 0.0)

    def plant_tf(self) -> ct.TransferFunction:
        """The same plant as one continuous transfer function (coefficients multiplied out)."""
        rigid_num, rigid_den = np.array([1.0 / self.mass]), np.array([1.0, 0.0, 0.0])
        terms = [(rigid_num, rigid_den)]
        for f, z, a in zip(self.mode_hz, self.zeta, self.alpha, strict=True):
            w = 2 * np.pi * f
            terms.append((np.array([a / self.mass]), np.array([1.0, 2 * z * w, w * w])))
        den = np.array([1.0])
        for _, d in terms:
            den = np.polymul(den, d)
        num = np.zeros(1)
        for i, (n_i, _) in enumerate(terms):
            part = n_i
            for j, (_, d_j) in enumerate(terms):
                if j != i:
                    part = np.polymul(part, d_j)
            num = np.polyadd(num, part)
        return ct.tf(num, den)

    def controller_ss(self) -> ct.StateSpace:
        """The discrete PID + lead + low-pass controller."""
        return pid_lead_lowpass(self.crossover_hz, self.mass, self.Ts)

    def controller_tf(self) -> ct.TransferFunction:
        """The same controller as a discrete transfer function."""
        return ct.tf(self.controller_ss())

    def plant_tf_discrete(self) -> ct.TransferFunction:
        """The ZOH-sampled plant as one discrete transfer function (python-control's conversion)."""
        return ct.tf(ct.sample_system(self.plant_ss(), self.Ts, method="zoh"))

    def systems(self, form: str) -> tuple[ct.LTI, ct.LTI, float]:
        """(plant, controller, Ts) given as ``"ss"`` (state space), ``"tf"`` (continuous plant and
        discrete controller transfer functions) or ``"tfd"`` (both as discrete transfer functions)."""
        if form == "ss":
            return self.plant_ss(), self.controller_ss(), self.Ts
        if form == "tf":
            return self.plant_tf(), self.controller_tf(), self.Ts
        if form == "tfd":
            return self.plant_tf_discrete(), self.controller_tf(), self.Ts
        raise ValueError(f"form must be 'ss', 'tf' or 'tfd', got {form!r}")


def _zoh(A: np.ndarray, B: np.ndarray, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """ZOH sampling by the matrix exponential of [[A, B], [0, 0]] Ts."""
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A * Ts
    M[:n, n:] = B * Ts
    E = sla.expm(M)
    return E[:n, :n], E[:n, n:]


def reference_loop(stage: RandomStage) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C, D) of the discrete loop with inputs [r, f] and output e = r - y, built from the modal
    plant and the controller's state space without ratff_gym.loop."""
    P = stage.plant_ss()
    Ap, Bp = _zoh(np.asarray(P.A), np.asarray(P.B), stage.Ts)
    Cp = np.asarray(P.C)
    K = stage.controller_ss()
    Ac, Bc, Cc, Dc = (np.asarray(m, float) for m in (K.A, K.B, K.C, K.D))
    n, q = Ap.shape[0], Ac.shape[0]
    # e = r - Cp xp; u = Cc xc + Dc e + f; xp+ = Ap xp + Bp u; xc+ = Ac xc + Bc e
    A = np.block([[Ap - Bp @ Dc @ Cp, Bp @ Cc], [-Bc @ Cp, Ac]])
    B = np.block([[Bp @ Dc, Bp], [Bc, np.zeros((q, 1))]])
    C = np.hstack([-Cp, np.zeros((1, q))])
    D = np.array([[1.0, 0.0]])
    assert A.shape == (n + q, n + q)
    return A, B, C, D


def closed_loop_radius(stage: RandomStage) -> float:
    """Spectral radius of the discrete closed loop (balanced before the eigenvalues)."""
    A = reference_loop(stage)[0]
    return float(np.max(np.abs(np.linalg.eigvals(sla.matrix_balance(A, permute=False)[0]))))


def reference_error(stage: RandomStage, r: np.ndarray, f: np.ndarray) -> np.ndarray:
    """e (m) of the loop for reference r (m) and feedforward f (N), zero initial state, by dlsim."""
    A, B, C, D = reference_loop(stage)
    _, e, _ = signal.dlsim((A, B, C, D, stage.Ts), np.column_stack([r, f]))
    return e[:, 0]


def draw_stage(rng: np.random.Generator, collocated: bool | None = None,
               max_radius: float = 1.0 - 1e-9) -> RandomStage:
    """One random stable pair (redrawn until the closed loop's spectral radius is below max_radius).

    ``collocated``: force collocated (True) or non-collocated (False); None draws either, half-half.
    """
    while True:
        coll = bool(rng.integers(2)) if collocated is None else collocated
        Ts = float(np.exp(rng.uniform(np.log(1e-4), np.log(1e-3))))
        nyq = 0.5 / Ts
        n_modes = int(rng.integers(1, 4))
        hz = np.sort(np.exp(rng.uniform(np.log(20.0), np.log(nyq / 4), n_modes)))
        if n_modes > 1 and np.min(np.diff(hz) / hz[1:]) < 0.05:
            continue  # modes closer than 5 %: redraw (a repeated mode is another test)
        zeta = np.exp(rng.uniform(np.log(0.002), np.log(0.05), n_modes))
        alpha = np.exp(rng.uniform(np.log(0.1), np.log(3.0), n_modes))
        if not coll:
            flip = rng.random(n_modes) < 0.5
            flip[rng.integers(n_modes)] = True
            alpha = np.where(flip, -alpha, alpha)
        mass = float(np.exp(rng.uniform(np.log(0.5), np.log(200.0))))
        crossover = float(hz[0] / rng.uniform(4.0, 15.0))
        stage = RandomStage(mass, tuple(map(float, hz)), tuple(map(float, zeta)), tuple(map(float, alpha)),
                            Ts, crossover)
        if closed_loop_radius(stage) < max_radius:
            return stage


def stages(n: int, seed: int = 0, collocated: bool | None = None) -> list[RandomStage]:
    """n random stable pairs from one seed."""
    rng = np.random.default_rng(seed)
    return [draw_stage(rng, collocated) for _ in range(n)]


def test_signals(stage: RandomStage, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A smooth move r (m, 0.1 m over the first half) and a random force f (N) of n samples."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    half = n // 2
    s = np.clip(k / half, 0.0, 1.0)
    r = 0.1 * (35 * s**4 - 84 * s**5 + 70 * s**6 - 20 * s**7)
    f = stage.mass * rng.standard_normal(n)
    return r, f


test_signals.__test__ = False  # a helper, not a pytest test


def measure(n_pairs: int, seed: int = 0, n_samples: int = 300, forms=("tf", "tfd", "ss")
            ) -> dict[str, dict[str, object]]:
    """Accept/refuse every pair in each form; for accepted loops the relative error of e against the
    reference (:func:`reference_error` of the modal plant for "ss", :func:`exact_error` of the given
    transfer functions otherwise). For "tfd" (python-control's discrete transfer function of the sampled
    plant, a slightly different system) each pair's own closed loop is also judged exactly
    (:func:`exact_closed_loop_radius`): ``refused_unstable`` counts refusals whose loop is truly unstable,
    ``accepted_unstable`` acceptances whose loop is not stable (both by radius 1 +- 1e-9).
    Returns {form: {"accepted", "refused", "max_rel_err", ...}}."""
    from ratff_gym.loop import close_loop

    out: dict[str, dict[str, object]] = {}
    pairs = stages(n_pairs, seed)
    for form in forms:
        accepted, errs, reasons = 0, [], {}
        refused_unstable = accepted_unstable = 0
        for stage in pairs:
            systems = stage.systems(form)
            radius = exact_closed_loop_radius(systems[0], systems[1]) if form == "tfd" else 0.0
            try:
                loop = close_loop(*systems)
            except ValueError as exc:
                key = str(exc)[:90]
                reasons[key] = reasons.get(key, 0) + 1
                refused_unstable += radius > 1 + 1e-9
                continue
            accepted += 1
            accepted_unstable += radius > 1 - 1e-9
            r, f = test_signals(stage, n_samples)
            ref = reference_error(stage, r, f) if form == "ss" else exact_error(*systems, r, f)
            got = loop.error(r, f)
            errs.append(float(np.max(np.abs(got - ref)) / np.max(np.abs(ref))))
        out[form] = {"accepted": accepted, "refused": len(pairs) - accepted,
                     "max_rel_err": max(errs, default=float("nan")),
                     "median_rel_err": float(np.median(errs)) if errs else float("nan"),
                     "over_1e-9": int(np.sum(np.array(errs) > 1e-9)), "reasons": reasons,
                     "refused_unstable": int(refused_unstable), "accepted_unstable": int(accepted_unstable)}
    return out


# ------------------------------------------------------------------ exact reference (mpmath)
def _mp_realization(sys: ct.LTI, mp):
    """(A, B, C, D) as mpmath matrices of exactly the system given: a transfer function's float
    coefficients in controllable canonical form, a state space's matrices as they are."""
    if isinstance(sys, ct.TransferFunction):
        num = [mp.mpf(float(x)) for x in np.atleast_1d(np.squeeze(sys.num[0][0]))]
        den = [mp.mpf(float(x)) for x in np.atleast_1d(np.squeeze(sys.den[0][0]))]
        while den and den[0] == 0:
            den.pop(0)
        while num and num[0] == 0:
            num.pop(0)
        n = len(den) - 1
        lead = den[0]
        den = [x / lead for x in den]
        num = [mp.mpf(0)] * (n + 1 - len(num)) + [x / lead for x in num]
        A = mp.zeros(n, n)
        for k in range(n):
            A[0, k] = -den[k + 1]
            if k + 1 < n:
                A[k + 1, k] = 1
        B = mp.zeros(n, 1)
        if n:
            B[0, 0] = 1
        C = mp.zeros(1, n)
        for k in range(n):
            C[0, k] = num[k + 1] - num[0] * den[k + 1]
        return A, B, C, mp.matrix([[num[0]]])
    return tuple(mp.matrix(np.asarray(m, float).tolist()) if np.size(m) else mp.zeros(*np.shape(m))
                 for m in (sys.A, sys.B, sys.C, sys.D))


def exact_error(plant: ct.LTI, controller: ct.LTI, Ts: float, r: np.ndarray, f: np.ndarray,
                dps: int = 50) -> np.ndarray:
    """e (m) of the loop of exactly the given systems (their float coefficients taken as exact), ZOH
    sampling of a continuous plant and the simulation done in ``dps``-digit arithmetic (mpmath): the
    reference for loops given as transfer functions, whose float conversions are ill-conditioned."""
    import mpmath

    mp = mpmath.mp.clone() if hasattr(mpmath.mp, "clone") else mpmath.mp
    old = mp.dps
    mp.dps = dps
    try:
        Ap, Bp, Cp, Dp = _mp_realization(plant, mp)
        if not (plant.dt is not None and plant.dt not in (0, False)):
            n = Ap.rows
            M = mp.zeros(n + 1, n + 1)
            for i in range(n):
                for j in range(n):
                    M[i, j] = Ap[i, j] * Ts
                M[i, n] = Bp[i, 0] * Ts
            E = mp.expm(M)
            Ap = E[:n, :n]
            Bp = E[:n, n]
        Ac, Bc, Cc, Dc = _mp_realization(controller, mp)
        assert Dp[0, 0] == 0, "the reference assumes a strictly proper plant"
        xp = mp.zeros(Ap.rows, 1)
        xc = mp.zeros(Ac.rows, 1)
        out = np.empty(len(r))
        for k, (rk, fk) in enumerate(zip(r, f, strict=True)):
            y = (Cp * xp)[0, 0] if Ap.rows else mp.mpf(0)
            e = mp.mpf(float(rk)) - y
            u = ((Cc * xc)[0, 0] if Ac.rows else 0) + Dc[0, 0] * e + mp.mpf(float(fk))
            xp = Ap * xp + Bp * u
            if Ac.rows:
                xc = Ac * xc + Bc * e
            out[k] = float(e)
        return out
    finally:
        mp.dps = old


def exact_closed_loop_radius(plant: ct.TransferFunction, controller: ct.TransferFunction, dps: int = 40) -> float:
    """Spectral radius of the loop of two discrete transfer functions, from the roots of their exact
    characteristic polynomial den_P den_C + num_P num_C (mpmath, ``dps`` digits)."""
    import mpmath

    def coeffs(poly) -> list:
        return [mpmath.mpf(float(x)) for x in np.atleast_1d(np.squeeze(poly))]

    def mul(a, b):
        out = [mpmath.mpf(0)] * (len(a) + len(b) - 1)
        for i, x in enumerate(a):
            for j, y in enumerate(b):
                out[i + j] += x * y
        return out

    with mpmath.workdps(dps):
        den = mul(coeffs(plant.den[0][0]), coeffs(controller.den[0][0]))
        num = mul(coeffs(plant.num[0][0]), coeffs(controller.num[0][0]))
        num = [mpmath.mpf(0)] * (len(den) - len(num)) + num
        char = [a + b for a, b in zip(den, num, strict=True)]
        while char and char[0] == 0:
            char.pop(0)
        roots = mpmath.polyroots(char, maxsteps=500, extraprec=4 * dps)
        return float(max(abs(r) for r in roots))


if __name__ == "__main__":
    import sys

    n_pairs = int(sys.argv[1]) if len(sys.argv) > 1 else 200
    forms = tuple(sys.argv[2].split(",")) if len(sys.argv) > 2 else ("tf", "tfd", "ss")
    for form, res in measure(n_pairs, forms=forms).items():
        print(f"{form}: accepted {res['accepted']}/{n_pairs} ({100 * res['accepted'] / n_pairs:.1f} %), "
              f"rel err of e: max {res['max_rel_err']:.2e}, median {res['median_rel_err']:.2e}, "
              f"{res['over_1e-9']} above 1e-9")
        if form == "tfd":
            print(f"    exact closed-loop radius of the given coefficients: {res['refused_unstable']} of "
                  f"{res['refused']} refused are unstable, {res['accepted_unstable']} accepted are not stable")
        for reason, count in res["reasons"].items():
            print(f"    refused {count}: {reason}")
