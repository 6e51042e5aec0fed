"""Feedforward bases over the differentiator xi = (z - 1)/(z tau) = (1 - z^-1)/tau.

C_ff(theta) = B(theta)^-1 A(theta) with

    A(theta) = sum_i theta_A,i xi^p_i,      B(theta) = 1 + sum_i theta_B,i xi^q_i,

theta = [theta_A, theta_B] (the papers' order). ``Polynomial`` is the special case B = 1. With
tau = Ts (the default, Blanken et al.) the parameters have physical units: the xi^2 coefficient of a
polynomial basis is a mass (kg), xi^1 a damping (N s/m), xi^p one of N s^p / m. tau = 1 gives the
unscaled xi = 1 - z^-1 of Bolder et al.

Signals are filtered by xi^p by repeated exact first differences (zero before the first sample), which is
the most accurate way to form them; the columns span many orders of magnitude (xi^5 has gain up to
(2/Ts)^5), so learners must scale them before solving. B(theta)^-1 is applied from the roots of B in xi,
mapped to z by z = 1/(1 - tau xi), through :class:`ratff_gym.inversion.NoncausalFilter` (stable
inversion when a root lies outside the unit circle).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import control as ct
import numpy as np

from .filters import ZpkFilter, _compiled_allowed
from .inversion import NoncausalFilter


def differentiate(x: np.ndarray, power: int, tau: float) -> np.ndarray:
    """xi^power x along the last axis, xi = (1 - z^-1)/tau, zero initial conditions.

    Parameters
    ----------
    x : numpy.ndarray
        Signal, samples along the last axis (any unit u).
    power : int
        Number of times xi is applied (>= 0).
    tau : float
        Time scale of the differentiator (s).

    Returns
    -------
    numpy.ndarray
        xi^power x, same shape as ``x`` (u / s^power).
    """
    y = np.asarray(x, dtype=float)
    for _ in range(power):
        d = np.empty_like(y)
        d[..., 0] = y[..., 0]
        np.subtract(y[..., 1:], y[..., :-1], out=d[..., 1:])
        y = d / tau
    return y


#: Signals of at least this many samples are differentiated in one compiled pass (``_filter_kernel``);
#: shorter ones (e.g. the env's short trials) never load numba for it.
COMPILED_DERIVATIVE_SAMPLES = 4096

#: Largest power of xi a basis may hold. xi^p has gain (2/tau)^p at Nyquist: beyond p ~ 40 its columns
#: leave double precision for any practical tau (and forming xi^p x costs p passes over x).
MAX_POWER = 40


def _powers(values, name: str, allow_empty: bool) -> tuple[int, ...]:
    if isinstance(values, str | bytes) or not hasattr(values, "__iter__"):
        raise ValueError(f"{name} powers must be a sequence of non-negative integers, got {values!r}")
    values = list(values)
    if any(isinstance(v, bool) or not isinstance(v, int | np.integer | float | np.floating) for v in values):
        raise ValueError(f"{name} powers must be integers, got {values!r}")
    if any(not np.isfinite(v) for v in values):
        raise ValueError(f"{name} powers must be finite integers, got {values!r}")
    out = tuple(int(p) for p in values)
    if any(p != v for p, v in zip(out, values, strict=True)):
        raise ValueError(f"{name} powers must be integers, got {list(values)}")
    if any(p > MAX_POWER for p in out):
        raise ValueError(f"{name} powers must be <= {MAX_POWER}, got {list(out)}: xi^p has gain (2/tau)^p, "
                         "which leaves double precision far below that; use low powers")
    if not allow_empty and not out:
        raise ValueError(f"{name} powers must hold at least one power, got {values!r}")
    if any(p < 0 for p in out) or len(set(out)) != len(out):
        raise ValueError(f"{name} powers must be distinct non-negative integers, got {list(values)}")
    if name == "denominator" and 0 in out:
        raise ValueError("denominator powers must be >= 1 (B = 1 + sum theta xi^q has a fixed constant 1)")
    return out


def _real_vector(value, name: str) -> np.ndarray:
    """``value`` as a float64 array; ValueError for complex or non-numeric input (never cast silently)."""
    raw = np.asarray(value)
    if np.iscomplexobj(raw):
        raise ValueError(f"{name} must be real; got a complex array (its imaginary part would be dropped)")
    if raw.dtype.kind not in "biuf":
        try:
            raw = raw.astype(float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{name} must be a numeric array, got dtype {raw.dtype}: {exc}") from exc
    return raw.astype(float)


@dataclass(frozen=True)
class RootInfo:
    """What applying B(theta)^-1 involves: its poles in z, whether stable inversion is needed, and the
    samples of pre- and post-actuation needed for its tails to decay."""

    poles: np.ndarray
    needs_stable_inversion: bool
    n_pre: int
    n_post: int


@dataclass(frozen=True)
class Rational:
    """Rational feedforward basis C_ff = B^-1 A with numerator powers p_i and denominator powers q_i.

    ``tau``: time scale of the differentiator (s); None uses the sample time. ``Ts``: sample time (s),
    normally bound by the environment (``bind``); a basis bound to another Ts is refused there.
    """

    numerator: tuple[int, ...] = (1, 2, 4, 5)
    denominator: tuple[int, ...] = (1, 2, 3)
    tau: float | None = None
    Ts: float | None = None
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False, hash=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "numerator", _powers(self.numerator, "numerator", False))
        object.__setattr__(self, "denominator", _powers(self.denominator, "denominator", True))
        for name in ("tau", "Ts"):
            value = getattr(self, name)
            if value is not None and (isinstance(value, bool) or not isinstance(value, int | float | np.number)
                                      or not (np.isfinite(value) and value > 0)):
                raise ValueError(f"{name} must be a positive time in seconds, got {value}")

    # ----------------------------------------------------------------- structure
    @property
    def n_a(self) -> int:
        """Number of numerator parameters."""
        return len(self.numerator)

    @property
    def n_b(self) -> int:
        """Number of denominator parameters."""
        return len(self.denominator)

    @property
    def n_params(self) -> int:
        """Length of theta."""
        return self.n_a + self.n_b

    @property
    def is_rational(self) -> bool:
        """True when B is not identically 1."""
        return self.n_b > 0

    def for_length(self, N: int) -> Rational:
        """The same basis (its size does not depend on the trial length).

        Parameters
        ----------
        N : int
            Trial length (samples); unused.

        Returns
        -------
        Rational
            ``self``.
        """
        return self

    @property
    def names(self) -> list[str]:
        """Parameter names, e.g. ['a2', 'b1'] for theta_A of xi^2 and theta_B of xi^1."""
        return [f"a{p}" for p in self.numerator] + [f"b{q}" for q in self.denominator]

    @property
    def time_scale(self) -> float:
        """tau (s), the differentiator's time scale."""
        tau = self.tau if self.tau is not None else self.Ts
        if tau is None:
            raise ValueError("basis has no sample time yet: bind it with basis.bind(Ts) or pass it to the env")
        return float(tau)

    def bind(self, Ts: float) -> Rational:
        """This basis at sample time Ts (s). Raises ValueError if it is already bound to another Ts.

        Parameters
        ----------
        Ts : float
            Sample time of the environment (s).

        Returns
        -------
        Rational
            ``self`` if already bound to ``Ts``, else a copy bound to it.

        Raises
        ------
        ValueError
            If the basis is already bound to a different sample time.
        """
        if self.Ts is not None:
            if abs(self.Ts - Ts) > 1e-9 * Ts:
                raise ValueError(f"basis is bound to Ts = {self.Ts} s but the environment runs at Ts = {Ts} s")
            return self
        out = copy.copy(self)
        object.__setattr__(out, "Ts", float(Ts))
        object.__setattr__(out, "_cache", {})
        return out

    def split(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(theta_A, theta_B) of a validated parameter vector.

        Parameters
        ----------
        theta : numpy.ndarray
            Parameter vector, shape (n_params,).

        Returns
        -------
        tuple of numpy.ndarray
            theta_A, shape (n_a,), and theta_B, shape (n_b,).

        Raises
        ------
        ValueError
            As :meth:`check_theta`.
        """
        theta = self.check_theta(theta)
        return theta[: self.n_a], theta[self.n_a :]

    def check_theta(self, theta) -> np.ndarray:
        """theta as a float64 vector of length n_params; ValueError on a wrong shape or non-finite entry.

        Parameters
        ----------
        theta : array_like
            Parameter vector, shape (n_params,), real and finite.

        Returns
        -------
        numpy.ndarray
            ``theta`` as float64, shape (n_params,).

        Raises
        ------
        ValueError
            For a complex or non-numeric array, a wrong shape or a non-finite entry.
        """
        arr = _real_vector(theta, "theta")
        if arr.shape != (self.n_params,):
            raise ValueError(f"theta must have shape ({self.n_params},) for basis {self.names}, got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            bad = [self.names[i] for i in np.flatnonzero(~np.isfinite(arr))]
            raise ValueError(f"theta has non-finite entries: {bad}")
        return arr

    # ----------------------------------------------------------------- signals
    def _derivatives(self, x: np.ndarray, powers: tuple[int, ...]) -> np.ndarray:
        """Columns xi^p x for p in powers, shape x.shape + (len(powers),)."""
        x = np.asarray(x, dtype=float)
        out = np.empty(x.shape + (len(powers),))
        if not self._compiled_derivatives(x, powers, out, as_rows=False):
            for idx, derivative in self._ascending_derivatives(x, powers):
                out[..., idx] = derivative
        return out

    def _compiled_derivatives(self, x: np.ndarray, powers: tuple[int, ...], out: np.ndarray, as_rows: bool) -> bool:
        """Fill ``out`` with xi^p x (rows or columns in the order of ``powers``) in one compiled pass over a
        signal x (N,) (``_compiled_levels_into``); False (nothing written) otherwise."""
        if x.ndim != 1:
            return False
        return self._compiled_levels_into(x, powers, None if as_rows else out, out if as_rows else None, False)

    def _ascending_derivatives(self, x: np.ndarray, powers: tuple[int, ...]):
        """(i, xi^powers[i] x) in ascending powers, each derivative differentiated from the previous one."""
        current, k = x, 0
        for idx in np.argsort(powers):
            current = differentiate(current, powers[idx] - k, self.time_scale)
            k = powers[idx]
            yield idx, current

    def derivative_rows(self, x: np.ndarray, powers: tuple[int, ...]) -> np.ndarray:
        """Rows xi^p x for p in powers of a signal x (N,), shape (len(powers), N), C-contiguous: the
        columns of ``_derivatives`` (the same numbers) laid out as rows, for filters that run along rows.

        Parameters
        ----------
        x : numpy.ndarray
            Signal, shape (N,) (any unit u).
        powers : tuple of int
            Powers of xi (>= 0).

        Returns
        -------
        numpy.ndarray
            Row i is xi^powers[i] x (u / s^powers[i]), shape (len(powers), N).
        """
        x = np.asarray(x, dtype=float)
        out = np.empty((len(powers), x.shape[-1]))
        if not self._compiled_derivatives(x, powers, out, as_rows=True):
            for idx, derivative in self._ascending_derivatives(x, powers):
                out[idx] = derivative
        return out

    def derivatives_into(self, x: np.ndarray, powers: tuple[int, ...], columns: np.ndarray | None = None,
                         rows: np.ndarray | None = None, negate_rows: bool = False) -> None:
        """Write xi^p x for p in powers of a signal x (N,) into ``columns`` (N, len(powers)) and/or ``rows``
        (len(powers), N), the rows negated when ``negate_rows``: the numbers of ``_derivatives`` and
        ``derivative_rows`` (negation is exact), in one pass for long signals and without a temporary
        of either layout (the IV instruments need both: the columns for A(theta) x, the rows for the
        prefilter's pass).

        Parameters
        ----------
        x : numpy.ndarray
            Signal, shape (N,) (any unit u).
        powers : tuple of int
            Powers of xi (>= 0).
        columns : numpy.ndarray or None
            Output, shape (N, len(powers)), float64, written in place (u / s^p); None: not formed.
        rows : numpy.ndarray or None
            Output, shape (len(powers), N), float64, written in place (u / s^p, negated with
            ``negate_rows``); None: not formed.
        negate_rows : bool
            Write -xi^p x to ``rows``.

        Raises
        ------
        ValueError
            If x is not one signal or an output has the wrong shape or type.
        """
        x = np.asarray(x, dtype=float)
        if x.ndim != 1:
            raise ValueError(f"x must be one signal of shape (N,), got shape {x.shape}")
        for name, out, shape in (("columns", columns, (x.size, len(powers))), ("rows", rows, (len(powers), x.size))):
            if out is not None and (out.shape != shape or out.dtype != np.float64):
                raise ValueError(f"{name} must be a float64 array of shape {shape}, got {out.dtype} {out.shape}")
        if columns is None and rows is None:
            return
        if type(self)._derivatives is not Rational._derivatives:  # a subclass's own derivatives (e.g. lifted)
            levels = self._derivatives(x, powers)
            if columns is not None:
                columns[...] = levels
            if rows is not None:
                rows[...] = -levels.T if negate_rows else levels.T
            return
        if self._compiled_levels_into(x, powers, columns, rows, negate_rows):
            return
        for idx, derivative in self._ascending_derivatives(x, powers):
            if columns is not None:
                columns[:, idx] = derivative
            if rows is not None:
                if negate_rows:
                    np.negative(derivative, out=rows[idx])
                else:
                    rows[idx] = derivative

    def _compiled_levels_into(self, x, powers, columns, rows, negate_rows: bool) -> bool:
        """``derivatives_into`` by ``_filter_kernel.derivative_levels_into`` for signals of at least
        ``COMPILED_DERIVATIVE_SAMPLES`` samples (False, nothing written, otherwise)."""
        if x.size < COMPILED_DERIVATIVE_SAMPLES or not powers or not _compiled_allowed():
            return False
        from ._filter_kernel import derivative_levels_into

        slot = np.full(max(powers) + 1, -1, dtype=np.int64)
        slot[list(powers)] = np.arange(len(powers))
        cols = columns if columns is not None else np.empty((x.size, 0))
        out_rows = rows if rows is not None else np.empty((0, x.size))
        derivative_levels_into(x, float(self.time_scale), slot, cols, out_rows, bool(negate_rows))
        return True

    def numerator_regressors(self, x: np.ndarray) -> np.ndarray:
        """Psi_A x: columns xi^p_i x, shape x.shape + (n_a,).

        Parameters
        ----------
        x : numpy.ndarray
            Signal, samples along the last axis (e.g. the reference r, m).

        Returns
        -------
        numpy.ndarray
            Columns xi^p_i x (units of x / s^p_i), shape x.shape + (n_a,).
        """
        return self._derivatives(x, self.numerator)

    def denominator_regressors(self, x: np.ndarray) -> np.ndarray:
        """Psi_B x: columns xi^q_i x, shape x.shape + (n_b,).

        Parameters
        ----------
        x : numpy.ndarray
            Signal, samples along the last axis (e.g. the feedforward f, N).

        Returns
        -------
        numpy.ndarray
            Columns xi^q_i x (units of x / s^q_i), shape x.shape + (n_b,).
        """
        return self._derivatives(x, self.denominator)

    def regressors(self, x: np.ndarray) -> np.ndarray:
        """[Psi_A x, Psi_B x], shape x.shape + (n_params,).

        Parameters
        ----------
        x : numpy.ndarray
            Signal, samples along the last axis.

        Returns
        -------
        numpy.ndarray
            Numerator then denominator columns, shape x.shape + (n_params,).
        """
        return np.concatenate([self.numerator_regressors(x), self.denominator_regressors(x)], axis=-1)

    def numerator_apply(self, theta: np.ndarray, x: np.ndarray) -> np.ndarray:
        """A(theta) x.

        Parameters
        ----------
        theta : numpy.ndarray
            Parameter vector, shape (n_params,); only theta_A is used.
        x : numpy.ndarray
            Signal, samples along the last axis (the reference r, m).

        Returns
        -------
        numpy.ndarray
            A(theta) x, shape of ``x`` (N when x is a position in m and theta has physical units).
        """
        ta, _ = self.split(theta)
        return self.numerator_regressors(x) @ ta

    def denominator_apply(self, theta: np.ndarray, x: np.ndarray) -> np.ndarray:
        """B(theta) x.

        Parameters
        ----------
        theta : numpy.ndarray
            Parameter vector, shape (n_params,); only theta_B is used.
        x : numpy.ndarray
            Signal, samples along the last axis.

        Returns
        -------
        numpy.ndarray
            B(theta) x, shape and units of ``x``.
        """
        _, tb = self.split(theta)
        x = np.asarray(x, dtype=float)
        return x + self.denominator_regressors(x) @ tb if self.n_b else x.copy()

    # ----------------------------------------------------------------- B^-1
    def denominator_roots_xi(self, theta: np.ndarray) -> np.ndarray:
        """Roots of B(theta) as a polynomial in xi.

        Parameters
        ----------
        theta : numpy.ndarray
            Parameter vector, shape (n_params,).

        Returns
        -------
        numpy.ndarray
            Complex roots in xi (1/s); empty for a polynomial basis.
        """
        if not self.n_b:
            return np.zeros(0, dtype=complex)
        return np.roots(self._denominator_coefficients(theta)[::-1]).astype(complex)

    def _denominator_coefficients(self, theta: np.ndarray) -> np.ndarray:
        """Coefficients of B(theta) in ascending powers of xi (the constant term is 1). A term whose
        largest gain |theta_q| (2/tau)^q (at Nyquist) is below 1e-9 of the constant 1 is dropped: it
        cannot change f, but its root (near xi = infinity) would wreck the conditioning of B^-1."""
        _, tb = self.split(theta)
        coeffs = np.zeros(max(self.denominator, default=0) + 1)
        coeffs[0] = 1.0
        q = np.array(self.denominator, dtype=float)
        coeffs[list(self.denominator)] = np.where(np.abs(tb) * (2.0 / self.time_scale) ** q < 1e-9, 0.0, tb)
        return coeffs

    def inverse_denominator(self, theta: np.ndarray, eps: float = 1e-10) -> NoncausalFilter:
        """B(theta)^-1 as a (possibly two-sided) filter; raises UnitCircleRootError for a root on the circle.

        Parameters
        ----------
        theta : numpy.ndarray
            Parameter vector, shape (n_params,).
        eps : float, optional
            Relative size at which the filter's tails count as decayed (sets n_pre, n_post).

        Returns
        -------
        NoncausalFilter
            B(theta)^-1 in z (cached per theta and eps).

        Raises
        ------
        UnitCircleRootError
            If a pole of B^-1 lies on the unit circle.
        ValueError
            If B has a root at xi = 1/tau (a pole at z = infinity), or for an invalid theta.
        """
        if type(theta) is np.ndarray and theta.dtype == np.float64 and theta.shape == (self.n_params,):
            known = self._cache.get(("invB", theta.tobytes(), eps))  # a theta checked when it was stored
            if known is not None:
                return known
        theta = self.check_theta(theta)
        key = ("invB", theta.tobytes(), eps)
        if key in self._cache:
            return self._cache[key]
        tau = self.time_scale
        xi = self.denominator_roots_xi(theta)
        w = 1.0 - tau * xi
        if np.any(np.abs(w) < 1e-12):
            raise ValueError("B(theta) has a root at xi = 1/tau (a pole at z = infinity): C_ff would be "
                             "improper; change theta_B")
        poles = 1.0 / w
        # B(xi) = lead * prod(xi - xi_i) = lead * prod((1 - tau xi_i)/tau) * prod(1 - p_i z^-1)
        lead = np.trim_zeros(self._denominator_coefficients(theta), "b")[-1]
        gain = complex(lead * np.prod(w / tau)).real if xi.size else 1.0
        filt = NoncausalFilter(np.zeros(0), poles, 1.0 / gain, 0, eps)
        if len(self._cache) > 64:
            self._cache.clear()
        self._cache[key] = filt
        return filt

    def denominator_info(self, theta: np.ndarray) -> RootInfo:
        """Poles of B(theta)^-1 and the pre-/post-actuation they need.

        Parameters
        ----------
        theta : numpy.ndarray
            Parameter vector, shape (n_params,).

        Returns
        -------
        RootInfo
            Poles in z, whether stable inversion is needed, and n_pre, n_post (samples).
        """
        if not self.n_b:
            return RootInfo(np.zeros(0, dtype=complex), False, 0, 0)
        filt = self.inverse_denominator(theta)
        return RootInfo(filt.poles, filt.needs_stable_inversion, filt.n_pre, filt.n_post)

    def inverse_denominator_apply(self, theta: np.ndarray, x: np.ndarray,
                                  stable_inversion: bool = True) -> np.ndarray:
        """B(theta)^-1 x: two-sided (stable inversion) by default; with ``stable_inversion=False`` every
        pole is filtered forward in time (unbounded when B has a root outside the circle).

        Parameters
        ----------
        theta : numpy.ndarray
            Parameter vector, shape (n_params,).
        x : numpy.ndarray
            Signal, samples along the last axis.
        stable_inversion : bool, optional
            Two-sided (bounded) application when True; causal only when False.

        Returns
        -------
        numpy.ndarray
            B(theta)^-1 x, shape and units of ``x``.
        """
        if not self.n_b:
            return np.asarray(x, dtype=float).copy()
        filt = self.inverse_denominator(theta)
        if stable_inversion or not filt.needs_stable_inversion:
            return filt.apply(x)
        return ZpkFilter(filt.zeros, filt.poles, filt.gain, filt.delay).apply(x)

    def apply(self, theta: np.ndarray, r: np.ndarray, stable_inversion: bool = True) -> np.ndarray:
        """f = C_ff(theta) r = B(theta)^-1 A(theta) r along the last axis.

        Parameters
        ----------
        theta : numpy.ndarray
            Parameter vector, shape (n_params,).
        r : numpy.ndarray
            Reference (m), samples along the last axis.
        stable_inversion : bool, optional
            Two-sided (bounded) application of B^-1 when True; causal only when False.

        Returns
        -------
        numpy.ndarray
            Feedforward force f (N), shape of ``r``.
        """
        return self.inverse_denominator_apply(theta, self.numerator_apply(theta, r), stable_inversion)

    def zpk(self, theta: np.ndarray) -> ZpkFilter:
        """C_ff(theta) as a zpk filter with accurately placed roots (from the roots of A and B in xi,
        mapped by z = 1/(1 - tau xi)); zeros of A at xi = 0 land exactly on z = 1.

        Parameters
        ----------
        theta : numpy.ndarray
            Parameter vector, shape (n_params,).

        Returns
        -------
        ZpkFilter
            Zeros, poles and gain of C_ff(theta, z); zero gain when theta_A = 0.
        """
        theta = self.check_theta(theta)
        ta, _ = self.split(theta)
        tau = self.time_scale
        coeffs = np.zeros(max(self.numerator) + 1)
        coeffs[list(self.numerator)] = ta
        nonzero = np.flatnonzero(coeffs)
        if nonzero.size == 0:
            return ZpkFilter(np.zeros(0), np.zeros(0), 0.0, 0)
        low, high = nonzero[0], nonzero[-1]
        roots = np.concatenate([np.zeros(low), np.roots(coeffs[low : high + 1][::-1])]).astype(complex)
        w = 1.0 - tau * roots
        gain_a = coeffs[high] * np.prod(w / tau).real
        zeros = 1.0 / w
        inv_b = self.inverse_denominator(theta) if self.n_b else None
        if inv_b is None:
            return ZpkFilter(zeros, np.zeros(0), gain_a, 0)
        return ZpkFilter(zeros, inv_b.poles, gain_a * inv_b.gain, 0)

    # ----------------------------------------------------------------- python-control
    def _xi_poly_z(self, coeffs_by_power: dict[int, float], degree: int) -> np.ndarray:
        """Coefficients in z (descending) of sum_p c_p xi^p times z^degree."""
        tau = self.time_scale
        out = np.zeros(degree + 1)
        for p, c in coeffs_by_power.items():
            term = np.array([1.0])
            for _ in range(p):
                term = np.polymul(term, [1.0, -1.0])
            term = np.polymul(term, np.eye(1, degree - p + 1, 0).ravel()) * (c / tau**p)
            out[degree + 1 - term.size :] += term
        return out

    def transfer_function(self, theta: np.ndarray) -> ct.TransferFunction:
        """C_ff(theta, z) as a discrete python-control transfer function (for analysis and plots;
        simulation uses the root form).

        Parameters
        ----------
        theta : numpy.ndarray
            Parameter vector, shape (n_params,).

        Returns
        -------
        control.TransferFunction
            C_ff(theta, z) with sample time Ts (s).

        Raises
        ------
        ValueError
            If the basis is not bound to a sample time.
        """
        ta, tb = self.split(theta)
        if self.Ts is None:
            raise ValueError("basis has no sample time yet: bind it with basis.bind(Ts)")
        degree = max(self.numerator + self.denominator)
        num = self._xi_poly_z(dict(zip(self.numerator, ta, strict=True)), degree)
        den = self._xi_poly_z({0: 1.0, **dict(zip(self.denominator, tb, strict=True))}, degree)
        return ct.tf(num, den, self.Ts)

    def freqresp(self, theta: np.ndarray, z: np.ndarray) -> np.ndarray:
        """C_ff(theta, z) at complex points, evaluated in xi (accurate).

        Parameters
        ----------
        theta : numpy.ndarray
            Parameter vector, shape (n_params,).
        z : numpy.ndarray
            Complex points, e.g. exp(1j omega Ts).

        Returns
        -------
        numpy.ndarray
            Complex C_ff(theta, z) (N/m for physical parameters), shape of ``z``.
        """
        ta, tb = self.split(theta)
        xi = (1.0 - 1.0 / np.asarray(z, dtype=complex)) / self.time_scale
        a = sum(c * xi**p for p, c in zip(self.numerator, ta, strict=True))
        b = 1.0 + sum(c * xi**q for q, c in zip(self.denominator, tb, strict=True))
        return a / b

    # ----------------------------------------------------------------- priors
    def parameter_scale(self, mass: float, omega_low: float, omega_high: float) -> np.ndarray:
        """Typical magnitude of each parameter from physical priors: a largest mass (kg) and the range
        of angular frequencies (rad/s) where the plant's dynamics may lie.

        For a plant ~ 1/(M s^2) with dynamics between omega_low and omega_high, the xi^p numerator
        coefficient is at most ~ M w^(2-p) (w = omega_high for p < 2, omega_low for p >= 2) and the
        xi^q denominator coefficient ~ omega_low^-q, all divided by tau^p for the differentiator scale.

        Parameters
        ----------
        mass : float
            Largest plausible mass (kg), > 0.
        omega_low : float
            Lowest angular frequency of the plant's dynamics (rad/s), > 0.
        omega_high : float
            Highest angular frequency of the plant's dynamics (rad/s), >= omega_low.

        Returns
        -------
        numpy.ndarray
            Typical magnitude of each parameter, shape (n_params,), in theta's units.

        Raises
        ------
        ValueError
            Unless mass > 0 and 0 < omega_low <= omega_high.
        """
        if not (mass > 0 and 0 < omega_low <= omega_high):
            raise ValueError("need mass > 0 and 0 < omega_low <= omega_high")
        tau = self.time_scale
        ts = self.Ts if self.Ts is not None else tau
        scale_t = tau / ts  # physical xi has tau = Ts
        a = [mass * (omega_high if p < 2 else omega_low) ** (2 - p) * scale_t**p for p in self.numerator]
        b = [omega_low ** (-q) * scale_t**q for q in self.denominator]
        return np.array(a + b, dtype=float)


class Polynomial(Rational):
    """Polynomial (FIR) feedforward basis C_ff = sum_i theta_i xi^p_i (B = 1)."""

    def __init__(self, powers=(1, 2, 3, 4, 5), tau: float | None = None, Ts: float | None = None):
        super().__init__(numerator=powers, denominator=(), tau=tau, Ts=Ts)

    @property
    def powers(self) -> tuple[int, ...]:
        """The powers of xi."""
        return self.numerator

    def __repr__(self) -> str:
        return f"Polynomial(powers={list(self.numerator)}, tau={self.tau}, Ts={self.Ts})"


@dataclass(frozen=True)
class FreeSignal:
    """No basis at all (Psi = I): theta is the feedforward signal f itself (N), one value per sample.

    This is the setting of classical (lifted) norm-optimal ILC: any f can be learned, but what is
    learned belongs to one reference and does not extrapolate. ``n_samples`` is set by the environment
    from the trial length.
    """

    n_samples: int | None = None
    Ts: float | None = None

    @property
    def n_params(self) -> int:
        """Length of theta (= N)."""
        if self.n_samples is None:
            raise ValueError("FreeSignal has no trial length yet; the environment sets it")
        return int(self.n_samples)

    @property
    def names(self) -> list[str]:
        """Parameter names f[0] ... f[N-1]."""
        return [f"f[{k}]" for k in range(self.n_params)]

    is_rational = False
    n_b = 0

    def bind(self, Ts: float) -> FreeSignal:
        """This basis at sample time Ts (s).

        Parameters
        ----------
        Ts : float
            Sample time of the environment (s).

        Returns
        -------
        FreeSignal
            A copy bound to ``Ts``.

        Raises
        ------
        ValueError
            If the basis is already bound to a different sample time.
        """
        if self.Ts is not None and abs(self.Ts - Ts) > 1e-9 * Ts:
            raise ValueError(f"basis is bound to Ts = {self.Ts} s but the environment runs at Ts = {Ts} s")
        return FreeSignal(self.n_samples, float(Ts))

    def for_length(self, N: int) -> FreeSignal:
        """This basis for trials of N samples.

        Parameters
        ----------
        N : int
            Trial length (samples).

        Returns
        -------
        FreeSignal
            A copy with ``n_samples = N``.

        Raises
        ------
        ValueError
            If the basis is already set for another length.
        """
        if self.n_samples is not None and self.n_samples != N:
            raise ValueError(f"FreeSignal is set for N = {self.n_samples} samples but trials have N = {N}")
        return FreeSignal(int(N), self.Ts)

    def check_theta(self, theta) -> np.ndarray:
        """theta as a float64 vector of length N; ValueError on a wrong shape or non-finite entry.

        Parameters
        ----------
        theta : array_like
            The feedforward signal (N), shape (N,), real and finite.

        Returns
        -------
        numpy.ndarray
            ``theta`` as float64, shape (N,).

        Raises
        ------
        ValueError
            For a complex or non-numeric array, a wrong shape or a non-finite entry.
        """
        arr = _real_vector(theta, "theta (the feedforward signal)")
        if arr.shape != (self.n_params,):
            raise ValueError(f"theta (the feedforward signal) must have shape ({self.n_params},), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"theta has non-finite entries at samples {np.flatnonzero(~np.isfinite(arr))[:5]}")
        return arr

    def apply(self, theta: np.ndarray, r: np.ndarray, stable_inversion: bool = True) -> np.ndarray:
        """f = theta (independent of r).

        Parameters
        ----------
        theta : numpy.ndarray
            The feedforward signal (N), shape (N,).
        r : numpy.ndarray
            Reference (m); only its shape is used.
        stable_inversion : bool, optional
            Unused (no denominator).

        Returns
        -------
        numpy.ndarray
            ``theta`` broadcast to the shape of ``r`` (N).
        """
        theta = self.check_theta(theta)
        return np.broadcast_to(theta, np.shape(r)).copy()

    def denominator_info(self, theta: np.ndarray) -> RootInfo:
        """No denominator: nothing to invert.

        Parameters
        ----------
        theta : numpy.ndarray
            Unused.

        Returns
        -------
        RootInfo
            No poles, no stable inversion, zero pre-/post-actuation.
        """
        return RootInfo(np.zeros(0, dtype=complex), False, 0, 0)

    def parameter_scale(self, mass: float, omega_low: float, omega_high: float) -> np.ndarray:
        """Force bound per sample (N): the largest mass times 100 m/s^2.

        Parameters
        ----------
        mass : float
            Largest plausible mass (kg).
        omega_low : float
            Unused (rad/s).
        omega_high : float
            Unused (rad/s).

        Returns
        -------
        numpy.ndarray
            100 mass (N) for every sample, shape (N,).
        """
        return np.full(self.n_params, 100.0 * mass)
