"""Well-conditioned search coordinates for theta, from physics and priors only.

The raw coefficients of C_ff(theta) = B(theta)^-1 A(theta) are a bad space to search: they span fifteen
decades, and the per-coefficient log/symlog scales of the RL action map (``learners.rl.ThetaMap``) leave the
cost's Gauss-Newton Hessian at the default stage's optimum with condition number 6e7 (measured). Two maps
fix that, both built from what an engineer knows before the first trial (the basis, Ts, the feedback
controller, the reference and prior ranges of mass and resonance frequency), never from another learner's
solution or from the true plant.

1. :class:`PhysicalCoordinates`, theta <-> phi, an invertible map to physical quantities. Numerator A:
   ``log m`` with m the xi^2 coefficient (the rigid-body mass, kg; must be positive); for an even power
   p > 2 whose xi^(p-2) term B also has (A's second-order factor, e.g. xi^4 with B's xi^2), the log
   frequency ``log(w_p / w0)`` with a_p = m / w_p^(p-2); every other numerator power p the coefficient
   relative to the mass at the reference frequency w0, ``kappa_p = a_p / (m w0^(2-p))`` (without a xi^2
   term the prior mass takes m's place). Denominator B, two forms:

   - ``form="coefficients"`` (the default of the search): an even power q gets the log frequency
     ``log(w_q / w0)`` with b_q = 1 / w_q^q, an odd one ``beta_q = b_q w0^q``;
   - ``form="factors"`` (for reading a solution; powers 1..n): B = (1 + t xi) prod_k (1 + 2 zeta_k xi / w_k
     + xi^2 / w_k^2), one factor (1 + t xi) when n is odd; coordinates ``t w0``, and ``log(w_k / w0)`` and
     ``zeta_k`` per second-order factor (ascending w_k; zeta may be negative or above 1: a pair of real
     roots of one sign). Among real roots the first-order factor takes the one of largest magnitude that
     leaves the others in same-signed pairs; t = 0 is B of lower degree.

   Frequencies are those of xi = (1 - z^-1)/tau (rad/s when tau = Ts). ``to_physical`` raises ValueError
   outside the domain (a non-positive mass or log-frequency coefficient; in the factor form a B whose
   second-order factor would have a non-positive xi^2 coefficient, e.g. B = 1).

   Why the coefficient form searches better: at the default stage's optimum B's "resonance" is no
   resonance (roots in the right half plane, zeta = -0.28, and an unstable real root at 1.1 kHz: B
   compensates delays), and the factor coordinates then couple strongly: the diagonally scaled Hessian
   there has condition number 2.9e5 in the factor form against 1.3e2 in the coefficient form (measured
   with the true plant, for this design only; nothing here reads it).

2. :class:`SearchCoordinates`, phi = phi0 + D u, coordinates u in which every coordinate matters about
   equally. phi0 is the prior's nominal stage: a rigid body of the geometric-mean prior mass m0 (or, when
   the known controller does not stabilise that rigid body, of the mass nearest to it in the prior range
   that it does stabilise: a wide prior range of a controller tuned for a light or heavy stage), with A's
   and B's second-order terms at the geometric-mean prior frequency w0, cancelling (C_ff(phi0) = m0 xi^2).
   The prior model is that rigid body 1/(m0 s^2) (ZOH at Ts) in the known feedback loop: G0 = S0 P0. D is
   diagonal, D_ii = ||S0 r|| / ||G0 d f / d phi_i|| at phi0 on the task's reference: one unit of any u_i
   changes the predicted error by about the prior feedback-only error. With a rigid body
   ||G0 d f / d log m|| is about ||S0 r||, so the mass keeps its natural unit (one e-fold) and every other
   coordinate is rescaled to matter as much (measured at the default optimum: the Hessian's diagonal lies
   within 0.4..1.7 in these units). The box ``bounds`` is the image of the prior ranges.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import control as ct
import numpy as np

from ratff_gym.basis import Rational
from ratff_gym.loop import UnstableLoopError, close_loop

#: Default priors (the same as the RL and black-box action map of ``learners.rl``): total moving mass 1..100
#: kg, flexible dynamics 50..1000 Hz.
DEFAULT_MASS_RANGE = (1.0, 100.0)
DEFAULT_RESONANCE_RANGE_HZ = (50.0, 1000.0)
#: The two forms of the denominator coordinates of :class:`PhysicalCoordinates`.
FORMS = ("factors", "coefficients")


def _polymul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Product of two polynomials given in ascending powers."""
    return np.convolve(a, b)


def prior_ranges(mass_range: Sequence[float], resonance_range_hz: Sequence[float]
                 ) -> tuple[tuple[float, float], tuple[float, float]]:
    """The checked prior ranges ((m_lo, m_hi) in kg, (f_lo, f_hi) in Hz); ValueError naming a bad one.

    Parameters
    ----------
    mass_range : sequence of two floats
        Lowest and highest plausible moving mass, kg.
    resonance_range_hz : sequence of two floats
        Lowest and highest frequency of the dynamics feedforward should handle, Hz.

    Returns
    -------
    tuple
        ``((m_lo, m_hi), (f_lo, f_hi))`` as floats.
    """
    m_lo, m_hi = (float(v) for v in mass_range)
    f_lo, f_hi = (float(v) for v in resonance_range_hz)
    if not (0 < m_lo <= m_hi and np.isfinite(m_hi)):
        raise ValueError(f"mass_range must be 0 < low <= high (kg), got {tuple(mass_range)}")
    if not (0 < f_lo <= f_hi and np.isfinite(f_hi)):
        raise ValueError(f"resonance_range_hz must be 0 < low <= high (Hz), got {tuple(resonance_range_hz)}")
    return (m_lo, m_hi), (f_lo, f_hi)


@dataclass(frozen=True)
class PhysicalCoordinates:
    """theta <-> phi (physical quantities) for a bound ``Rational``/``Polynomial`` basis; see the module doc.

    Parameters
    ----------
    basis : ratff_gym.basis.Rational
        The env's bound basis.
    w0 : float
        Reference frequency (rad/s of the physical time scale; converted to xi units by Ts/tau).
    mass : float
        Prior mass (kg) used in place of m when the numerator has no xi^2 term.
    form : str
        ``"factors"``: B by its first- and second-order factors (log w_k / w0, zeta_k, t w0) when its powers
        are 1..n; ``"coefficients"``: B by its scaled coefficients beta_q = b_q w0^q.
    """

    basis: Rational
    w0: float
    mass: float
    form: str = "factors"

    def __post_init__(self) -> None:
        if self.form not in FORMS:
            raise ValueError(f"form must be one of {FORMS}, got {self.form!r}")
        if not isinstance(self.basis, Rational):
            raise ValueError(f"physical coordinates need a Rational or Polynomial basis, got "
                             f"{type(self.basis).__name__} (a FreeSignal theta has one entry per sample)")
        if not (np.isfinite(self.w0) and self.w0 > 0 and np.isfinite(self.mass) and self.mass > 0):
            raise ValueError(f"w0 (rad/s) and mass (kg) must be positive, got {self.w0}, {self.mass}")

    # ------------------------------------------------------------------ structure
    @property
    def n_params(self) -> int:
        """Length of theta and phi."""
        return self.basis.n_params

    @property
    def _w(self) -> float:
        """w0 in xi units (xi ~ s Ts / tau)."""
        b = self.basis
        return float(self.w0 * b.time_scale / (b.Ts if b.Ts is not None else b.time_scale))

    @property
    def _mass_index(self) -> int | None:
        return self.basis.numerator.index(2) if 2 in self.basis.numerator else None

    @property
    def root_form(self) -> bool:
        """True when B is parameterised by its factors (``form="factors"`` and denominator powers 1..n)."""
        q = self.basis.denominator
        return self.form == "factors" and len(q) > 0 and tuple(q) == tuple(range(1, len(q) + 1))

    @property
    def n_pairs(self) -> int:
        """Second-order factors of B in the root form."""
        return self.basis.n_b // 2 if self.root_form else 0

    @property
    def has_first_order(self) -> bool:
        """True when B has a first-order factor (1 + t xi) in the root form."""
        return self.root_form and self.basis.n_b % 2 == 1

    @property
    def numerator_kinds(self) -> list[str]:
        """Per numerator power: ``"log_mass"`` (p = 2), ``"log_freq"`` (an even p > 2 whose xi^(p-2) term B
        also has: A's second-order factor, a_p = m / w_p^(p-2) with w_p > 0) or ``"relative"`` (kappa_p)."""
        b = self.basis
        out = []
        for p in b.numerator:
            if p == 2:
                out.append("log_mass")
            elif p > 2 and p % 2 == 0 and (p - 2) in b.denominator:
                out.append("log_freq")
            else:
                out.append("relative")
        return out

    @property
    def denominator_kinds(self) -> list[str]:
        """Per denominator power in the coefficient form: ``"log_freq"`` (even q: b_q = 1 / w_q^q, w_q > 0)
        or ``"relative"`` (beta_q = b_q w0^q)."""
        return ["log_freq" if q % 2 == 0 else "relative" for q in self.basis.denominator]

    @property
    def names(self) -> list[str]:
        """Names of the physical coordinates."""
        out = []
        for p, kind in zip(self.basis.numerator, self.numerator_kinds, strict=True):
            out.append({"log_mass": "log_mass", "log_freq": f"log_wA{p}_w0"}.get(kind, f"kappa{p}"))
        if self.root_form:
            if self.has_first_order:
                out.append("t_w0")
            for k in range(self.n_pairs):
                out += [f"log_w{k + 1}_w0", f"zeta{k + 1}"]
        else:
            out += [f"log_wB{q}_w0" if kind == "log_freq" else f"beta{q}"
                    for q, kind in zip(self.basis.denominator, self.denominator_kinds, strict=True)]
        return out

    # ------------------------------------------------------------------ maps
    def to_theta(self, phi) -> np.ndarray:
        """theta (physical units of the basis) of physical coordinates phi.

        Parameters
        ----------
        phi : array_like
            Physical coordinates, n_params entries (log mass in ln kg, log frequency ratios or dimensionless
            coefficient ratios, per ``numerator_kinds``/``denominator_kinds``).

        Returns
        -------
        numpy.ndarray
            theta, shape (n_params,), in the basis' physical units.

        Raises
        ------
        ValueError
            If phi does not have n_params entries or has non-finite entries.
        """
        b, w = self.basis, self._w
        phi = np.asarray(phi, dtype=float).reshape(-1)
        if phi.shape != (self.n_params,):
            raise ValueError(f"phi must have {self.n_params} entries ({self.names}), got {phi.size}")
        if not np.all(np.isfinite(phi)):
            raise ValueError(f"phi has non-finite entries: {phi}")
        theta = np.empty(self.n_params)
        mi = self._mass_index
        m = float(np.exp(phi[mi])) if mi is not None else self.mass
        for i, (p, kind) in enumerate(zip(b.numerator, self.numerator_kinds, strict=True)):
            kappa = np.exp((2 - p) * phi[i]) if kind == "log_freq" else phi[i]
            theta[i] = m if i == mi else kappa * m * w ** (2 - p)
        pb = phi[b.n_a :]
        if not self.root_form:
            for j, (q, kind) in enumerate(zip(b.denominator, self.denominator_kinds, strict=True)):
                beta = np.exp(-q * pb[j]) if kind == "log_freq" else pb[j]
                theta[b.n_a + j] = beta / w**q
            return theta
        poly = np.array([1.0])
        k = 0
        if self.has_first_order:
            poly = np.array([1.0, pb[0] / w])
            k = 1
        for _ in range(self.n_pairs):
            wk = w * np.exp(pb[k])
            poly = _polymul(poly, np.array([1.0, 2.0 * pb[k + 1] / wk, 1.0 / wk**2]))
            k += 2
        theta[b.n_a :] = poly[1 : b.n_b + 1]
        return theta

    def to_physical(self, theta) -> np.ndarray:
        """phi of theta; ValueError outside the map's domain (a non-positive mass, B without the factor form).

        Parameters
        ----------
        theta : array_like
            Feedforward parameters, n_params entries, in the basis' physical units.

        Returns
        -------
        numpy.ndarray
            phi, shape (n_params,).

        Raises
        ------
        ValueError
            If the mass (or another log-mapped coefficient) is not positive, or B has no factor form.
        """
        b, w = self.basis, self._w
        theta = b.check_theta(theta)
        phi = np.empty(self.n_params)
        mi = self._mass_index
        if mi is not None and not theta[mi] > 0:
            raise ValueError(f"the mass coefficient a2 = {theta[mi]} must be positive for physical coordinates")
        m = float(theta[mi]) if mi is not None else self.mass
        for i, (p, kind) in enumerate(zip(b.numerator, self.numerator_kinds, strict=True)):
            kappa = theta[i] / (m * w ** (2 - p))
            if i == mi:
                phi[i] = np.log(m)
            elif kind == "log_freq":
                if not kappa > 0:
                    raise ValueError(f"a{p} = {theta[i]} must be positive (A's second-order factor m/w^{p - 2}) "
                                     "for these physical coordinates")
                phi[i] = np.log(kappa) / (2 - p)
            else:
                phi[i] = kappa
        tb = theta[b.n_a :]
        if not self.root_form:
            for j, (q, kind) in enumerate(zip(b.denominator, self.denominator_kinds, strict=True)):
                beta = tb[j] * w**q
                if kind == "log_freq":
                    if not beta > 0:
                        raise ValueError(f"b{q} = {tb[j]} must be positive (B's term 1/w^{q}) for these "
                                         "physical coordinates")
                    phi[b.n_a + j] = -np.log(beta) / q
                else:
                    phi[b.n_a + j] = beta
            return phi
        beta = np.concatenate([[1.0], tb * w ** np.arange(1, b.n_b + 1)])  # B in x = xi / w, ascending
        t, pairs = _factor(beta)
        k = 0
        if self.has_first_order:
            phi[b.n_a] = t
            k = 1
        for c1, c2 in pairs:  # 1 + c1 x + c2 x^2 = 1 + 2 zeta x / v + x^2 / v^2, v = w_k / w0
            v = 1.0 / np.sqrt(c2)
            phi[b.n_a + k] = np.log(v)
            phi[b.n_a + k + 1] = 0.5 * c1 * v
            k += 2
        if not np.all(np.isfinite(phi)):
            raise ValueError(f"B(theta) = 1 + {list(tb)} is (numerically) of lower degree than its basis: its "
                             "factor form has a root at infinity; use form='coefficients'")
        return phi


def _factor(beta: np.ndarray) -> tuple[float, list[tuple[float, float]]]:
    """Factor 1 + sum beta_q x^q (ascending, beta[0] = 1) as (1 + t x) prod (1 + c1 x + c2 x^2), c2 > 0.

    Works with the inverse roots y = 1/x (the roots of the reversed polynomial sum beta_q y^(n-q)): a factor
    (1 - y x) has t = -y, and a root of B near infinity (a tiny top coefficient) is a small, well-conditioned
    y. Returns t (0 for an even degree) and the (c1, c2) pairs, ascending in 1/sqrt(c2). ValueError when
    the roots cannot be grouped that way."""
    n = beta.size - 1
    y = np.roots(beta)  # numpy wants descending powers: beta ascending is the reversed polynomial in y
    y = np.concatenate([y, np.zeros(n - y.size)])  # leading zeros of beta[n] drop roots at y = 0
    t = 0.0
    rest = beta
    if n % 2 == 1:
        real = np.sort(y[np.abs(y.imag) <= 1e-12 * np.maximum(1e-300, np.abs(y))].real)
        best = None
        for cand in sorted(real, key=abs):  # the smallest |y|: the largest root of B
            others = np.delete(real, np.argmin(np.abs(real - cand)))
            if np.sum(others > 0) % 2 == 0:
                best = cand
                break
        if best is None:
            raise ValueError("B has no real root whose removal leaves same-signed pairs of roots")
        t = -_newton(beta[::-1], float(best))
        rest = _deflate(beta, t)
    return t, _pairs(rest)


def _newton(coeffs_ascending: np.ndarray, y: float, steps: int = 3) -> float:
    """Polish a real root of a polynomial (ascending coefficients) by Newton steps kept only while they help."""
    p = np.polynomial.Polynomial(coeffs_ascending)
    dp = p.deriv()
    for _ in range(steps):
        d = dp(y)
        if d == 0:
            break
        new = y - p(y) / d
        if not abs(p(new)) < abs(p(y)):
            break
        y = new
    return float(y)


def _deflate(beta: np.ndarray, t: float) -> np.ndarray:
    """The quotient of 1 + sum beta_q x^q by (1 + t x), from the low powers up (exact at a root)."""
    out = np.empty(beta.size - 1)
    out[0] = 1.0
    for q in range(1, out.size):
        out[q] = beta[q] - t * out[q - 1]
    return out


def _pairs(poly: np.ndarray) -> list[tuple[float, float]]:
    """(c1, c2) second-order factors (c2 > 0) of an even-degree ascending polynomial with constant 1."""
    n = poly.size - 1
    if n == 0:
        return []
    if n == 2:
        if not poly[2] > 0:
            raise ValueError(f"B's second-order factor 1 + {poly[1]:.6g} x + {poly[2]:.6g} x^2 has no resonance "
                             "form (its x^2 coefficient must be positive: roots complex or real of one sign)")
        return [(float(poly[1]), float(poly[2]))]
    y = np.roots(poly)
    if y.size < n or np.any(y == 0):
        raise ValueError("B is of lower degree than its basis: a second-order factor would lie at infinity")
    cplx = y[y.imag > 1e-12 * np.abs(y)]
    real = np.sort(y[np.abs(y.imag) <= 1e-12 * np.abs(y)].real)
    quads = [(-2.0 * z.real, abs(z) ** 2) for z in cplx]  # (1 - y x)(1 - conj(y) x)
    for sign in (1.0, -1.0):
        side = real[np.sign(real) == sign]
        if side.size % 2:
            raise ValueError("B's real roots cannot be grouped in same-signed pairs: no resonance form")
        for y1, y2 in zip(side[0::2], side[1::2], strict=True):
            quads.append((-(y1 + y2), y1 * y2))
    if len(quads) != n // 2 or any(not c2 > 0 for _, c2 in quads):
        raise ValueError("B has a root at infinity: no resonance form for its second-order factor")
    return sorted(quads, key=lambda c: -c[1])


@dataclass(frozen=True)
class SearchCoordinates:
    """u <-> theta through phi = phi0 + scale * u (see the module doc), with a box ``bounds`` from the priors.

    Build it with :meth:`from_priors` or :meth:`for_env`. ``to_theta(u)`` and ``to_coordinates(theta)`` are
    inverse to each other (``to_coordinates`` raises ValueError outside the physical map's domain).
    """

    physical: PhysicalCoordinates
    center: np.ndarray
    scale: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    mass_range: tuple[float, float]
    resonance_range_hz: tuple[float, float]

    @classmethod
    def from_priors(cls, basis: Rational, controller: ct.LTI, Ts: float, reference: np.ndarray,
                    mass_range: Sequence[float] = DEFAULT_MASS_RANGE,
                    resonance_range_hz: Sequence[float] = DEFAULT_RESONANCE_RANGE_HZ,
                    form: str = "coefficients") -> SearchCoordinates:
        """The coordinates from what is known before the first trial.

        Parameters
        ----------
        basis : ratff_gym.basis.Rational
            The bound basis.
        controller : control.LTI
            The feedback controller C_fb (discrete at Ts).
        Ts : float
            Sample time (s).
        reference : numpy.ndarray
            The task's reference r (m).
        mass_range : (float, float)
            Prior range of the moving mass (kg).
        resonance_range_hz : (float, float)
            Prior range of the flexible dynamics (Hz).
        form : str
            The denominator form of the physical coordinates (see :class:`PhysicalCoordinates`). The default
            ``"coefficients"`` is the better conditioned one near the optima measured (see the module doc).

        Returns
        -------
        SearchCoordinates
        """
        (m_lo, m_hi), (f_lo, f_hi) = prior_ranges(mass_range, resonance_range_hz)
        m0 = _nominal_mass(controller, Ts, m_lo, m_hi)
        w0 = float(2 * np.pi * np.sqrt(f_lo * f_hi))
        phys = PhysicalCoordinates(basis, w0, m0, form)
        center = _nominal(phys, m0)
        G0, S0r = _prior_model(controller, Ts, m0, reference)
        sens = _sensitivities(phys, center, G0, reference)
        scale = S0r / np.maximum(sens, 1e-300)
        lo_phi, hi_phi = _prior_box(phys, (m_lo, m_hi), (f_lo, f_hi))
        lower = (lo_phi - center) / scale
        upper = (hi_phi - center) / scale
        return cls(phys, center, scale, lower, upper, (m_lo, m_hi), (f_lo, f_hi))

    @classmethod
    def for_env(cls, env, mass_range: Sequence[float] = DEFAULT_MASS_RANGE,
                resonance_range_hz: Sequence[float] = DEFAULT_RESONANCE_RANGE_HZ,
                form: str = "coefficients") -> SearchCoordinates:
        """The coordinates for env's basis, controller, Ts and current reference (all public).

        Parameters
        ----------
        env : gymnasium.Env
            The env (possibly wrapped); only its basis, controller, Ts and reference are read.
        mass_range : sequence of float
            Prior range of the moving mass, kg.
        resonance_range_hz : sequence of float
            Prior range of the flexible dynamics, Hz.
        form : str
            The denominator form of the physical coordinates (see :class:`PhysicalCoordinates`).

        Returns
        -------
        SearchCoordinates
            The coordinates (see :meth:`from_priors`).
        """
        u = env.unwrapped
        return cls.from_priors(u.basis, u.controller, u.Ts, np.asarray(u.reference), mass_range, resonance_range_hz,
                               form)

    @property
    def n_params(self) -> int:
        """Length of theta and u."""
        return self.physical.n_params

    @property
    def names(self) -> list[str]:
        """Names of the coordinates (those of the physical quantities they scale)."""
        return self.physical.names

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper): the box of u that the prior ranges span (u = 0 is the nominal stage)."""
        return self.lower.copy(), self.upper.copy()

    def to_physical(self, u) -> np.ndarray:
        """phi of u.

        Parameters
        ----------
        u : array_like
            Search coordinates, n_params entries (dimensionless).

        Returns
        -------
        numpy.ndarray
            phi = center + scale u, shape (n_params,).

        Raises
        ------
        ValueError
            If u does not have n_params entries.
        """
        u = np.asarray(u, dtype=float).reshape(-1)
        if u.shape != (self.n_params,):
            raise ValueError(f"u must have {self.n_params} entries ({self.names}), got {u.size}")
        return self.center + self.scale * u

    def to_theta(self, u) -> np.ndarray:
        """theta of coordinates u.

        Parameters
        ----------
        u : array_like
            Search coordinates, n_params entries (dimensionless).

        Returns
        -------
        numpy.ndarray
            theta, shape (n_params,), in the basis' physical units.
        """
        return self.physical.to_theta(self.to_physical(u))

    def to_coordinates(self, theta) -> np.ndarray:
        """u of theta (ValueError outside the physical map's domain).

        Parameters
        ----------
        theta : array_like
            Feedforward parameters, n_params entries, in the basis' physical units.

        Returns
        -------
        numpy.ndarray
            u, shape (n_params,) (dimensionless).
        """
        return (self.physical.to_physical(theta) - self.center) / self.scale

    def restart_point(self, rng: np.random.Generator, u_best) -> np.ndarray:
        """A start for a restarted search: the nominal stage with the mass of ``u_best`` (the best trial so
        far: the mass is the coordinate any run identifies first) and every log-frequency coordinate at one
        frequency drawn log-uniformly from the prior range (A's and B's second-order terms still cancel: a
        rigid body), so that restarts try other resonance frequencies instead of the fork at w0.

        Parameters
        ----------
        rng : numpy.random.Generator
            The searcher's random stream.
        u_best : array_like
            Coordinates u of the best trial so far.

        Returns
        -------
        numpy.ndarray
            u of the start, inside ``bounds``.
        """
        u_best = np.asarray(u_best, dtype=float).reshape(-1)
        if u_best.shape != (self.n_params,):
            raise ValueError(f"u_best must have {self.n_params} entries ({self.names}), got {u_best.size}")
        phys = self.physical
        kinds = list(phys.numerator_kinds) + (["log_freq" if k == "log_freq" else "other"
                                               for k in phys.denominator_kinds] if not phys.root_form else
                                              ["log_freq" if n.startswith("log_w") else "other"
                                               for n in self.names[phys.basis.n_a:]])
        f_lo, f_hi = self.resonance_range_hz
        log_freq = rng.uniform(np.log(2 * np.pi * f_lo / phys.w0), np.log(2 * np.pi * f_hi / phys.w0))
        u = np.zeros(self.n_params)
        for i, kind in enumerate(kinds):
            if kind == "log_mass":
                u[i] = u_best[i]
            elif kind == "log_freq":
                u[i] = (log_freq - self.center[i]) / self.scale[i]
        return np.clip(u, self.lower, self.upper)

    def describe(self) -> list[dict]:
        """One row per coordinate: name, nominal phi0, scale (phi per unit u), u bounds."""
        return [{"name": n, "phi0": float(c), "scale": float(s), "lower": float(lo), "upper": float(hi)}
                for n, c, s, lo, hi in zip(self.names, self.center, self.scale, self.lower, self.upper, strict=True)]


def _nominal(phys: PhysicalCoordinates, m0: float) -> np.ndarray:
    """phi0: a rigid body of mass m0. When the basis has a numerator xi^4 and a denominator xi^2 term, B gets
    the factor 1 + xi^2 / w0^2 (an undamped pair at w0) and A the same factor times m0 xi^2, so that
    C_ff(phi0) = m0 xi^2 still (kappa4 = 1, beta2 = 1 or log w1/w0 = 0, zeta1 = 0); otherwise B = 1, which the
    factor form cannot represent (it then raises ValueError: use ``form="coefficients"``)."""
    b = phys.basis
    theta = np.zeros(phys.n_params)
    mi = phys._mass_index
    m = m0 if mi is not None else phys.mass
    if mi is not None:
        theta[mi] = m0
    w = phys._w
    if 4 in b.numerator and 2 in b.denominator:
        theta[b.numerator.index(4)] = m / w**2
        theta[b.n_a + b.denominator.index(2)] = 1.0 / w**2
    return phys.to_physical(theta)


#: Masses tried (log-spaced over the prior range) when the known controller does not stabilise the nominal one.
NOMINAL_MASS_GRID = 41


def _nominal_mass(controller, Ts: float, m_lo: float, m_hi: float) -> float:
    """The nominal mass m0 (kg): the geometric mean of the prior range when the known feedback controller
    stabilises that rigid body; otherwise the mass of the range, on a log grid, nearest to it (in log) that the
    controller stabilises (a controller tuned for a light stage may not hold a heavy one, and the other way
    round). ValueError when it stabilises none."""
    m_mid = float(np.sqrt(m_lo * m_hi))
    grid = np.exp(np.linspace(np.log(m_lo), np.log(m_hi), NOMINAL_MASS_GRID))
    for m in [m_mid, *sorted(grid, key=lambda v: abs(np.log(v / m_mid)))]:
        try:
            _rigid_body_loop(controller, Ts, float(m))
        except UnstableLoopError:
            continue
        return float(m)
    raise ValueError(f"the feedback controller stabilises no rigid body of the prior mass_range ({m_lo:.4g}.."
                     f"{m_hi:.4g} kg, {NOMINAL_MASS_GRID} masses tried); give a mass_range around the stage's mass")


def _rigid_body_loop(controller, Ts: float, m: float):
    """The known loop around a rigid body 1/(m s^2) (UnstableLoopError when the controller does not hold it)."""
    P0 = ct.ss([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0 / m]], [[1.0, 0.0]], [[0.0]])
    return close_loop(P0, controller, Ts)


def _prior_model(controller, Ts: float, m0: float, r: np.ndarray):
    """(G0 = S0 P0 filter, ||S0 r||) of the prior rigid body 1/(m0 s^2) in the known loop."""
    loop = _rigid_body_loop(controller, Ts, m0)
    return loop.SP, float(np.linalg.norm(loop.S.apply(r)))


def _sensitivities(phys: PhysicalCoordinates, phi0: np.ndarray, G0, r: np.ndarray) -> np.ndarray:
    """||G0 d f / d phi_i|| at phi0 on reference r, by central differences of f(theta(phi))."""
    b = phys.basis
    out = np.empty(phys.n_params)
    for i in range(phys.n_params):
        h = 1e-5 * max(1.0, abs(phi0[i]))
        d = np.zeros(phys.n_params)
        d[i] = h
        df = (b.apply(phys.to_theta(phi0 + d), r) - b.apply(phys.to_theta(phi0 - d), r)) / (2 * h)
        out[i] = float(np.linalg.norm(G0.apply(df)))
    return out


def _prior_box(phys: PhysicalCoordinates, mass_range, freq_range) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of phi from the priors: log m in the mass range; log frequencies log(w/w0) in the frequency
    range; relative coefficients kappa_p and beta_q up to the largest value a stage in the frequency range
    gives, (w0/w_lo)^(p-2) or (w0/w_lo)^q (and at least 1); |zeta| <= 1; |t w0| <= w0 / w_lo."""
    b = phys.basis
    w0 = phys.w0
    ratio = w0 / (2 * np.pi * freq_range[0])
    ratio_hi = (2 * np.pi * freq_range[1]) / w0
    lo, hi = np.empty(phys.n_params), np.empty(phys.n_params)
    for i, (p, kind) in enumerate(zip(b.numerator, phys.numerator_kinds, strict=True)):
        if kind == "log_mass":
            lo[i], hi[i] = np.log(mass_range[0]), np.log(mass_range[1])
        elif kind == "log_freq":
            lo[i], hi[i] = -np.log(ratio), np.log(ratio_hi)
        else:
            bound = max(1.0, (ratio if p > 2 else ratio_hi) ** abs(p - 2))
            lo[i], hi[i] = -bound, bound
    k = b.n_a
    if phys.root_form:
        if phys.has_first_order:
            lo[k], hi[k] = -ratio, ratio
            k += 1
        for _ in range(phys.n_pairs):
            lo[k], hi[k] = -np.log(ratio), np.log(ratio_hi)
            lo[k + 1], hi[k + 1] = -1.0, 1.0
            k += 2
    else:
        for j, (q, kind) in enumerate(zip(b.denominator, phys.denominator_kinds, strict=True)):
            if kind == "log_freq":
                lo[k + j], hi[k + j] = -np.log(ratio), np.log(ratio_hi)
            else:
                bound = max(1.0, ratio**q)
                lo[k + j], hi[k + j] = -bound, bound
    return lo, hi


__all__ = ["DEFAULT_MASS_RANGE", "DEFAULT_RESONANCE_RANGE_HZ", "PhysicalCoordinates", "SearchCoordinates"]
