"""Stable inversion: bounded noncausal application of a rational filter with unstable poles.

A filter H(z) = gain z^-delay prod(1 - z_i z^-1) / prod(1 - p_i z^-1) whose poles lie on both sides of
the unit circle has no bounded causal impulse response, but it has a bounded two-sided one. It is
applied here as

- each anti-stable pole (|p| > 1) backward in time: 1/(1 - p z^-1) = -sum_{k>=1} p^-k z^k, i.e. in
  reversed time a stable filter with pole 1/p, gain -1/p and one sample of delay; then
- the zeros, the stable poles (|p| < 1) and the delay forward in time.

Backward filtering starts from rest at the end of the window, so the output anticipates its input:
this is the pre-actuation of rational feedforward (Blanken et al. section VI). ``n_pre`` and ``n_post``
give how many samples the noncausal (anti-stable) and causal (stable) tails need to decay to a relative
``eps``. A pole on the unit circle has no bounded inverse in either direction and is refused.

Exactness on a finite window: the output of the anti-stable part does not stop at the first sample of
the window (its pre-actuation starts earlier when the input moves early), and that earlier part sets
the state of the causal part when the window begins. Starting the causal part from rest at the window
would drop it (a relative error of 6.6e-8 at the default stage's rational optimum). The backward pass is
therefore continued before the window (with zero input) until its tail is below ``EXTENSION_EPS`` of its
size, and the causal part starts from rest there: on the window the result equals the modal (parallel)
split H = H_stable + H_antistable applied to the input to float rounding. The continuation is capped at
``max_extension(N)`` samples for poles extremely close to the circle; ``extension_samples`` reports the
relative size of what a cap leaves out (``tail``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .filters import ZpkFilter, shift, two_sided_apply, zpk_response

#: Poles with | |p| - 1 | below this are treated as lying on the unit circle.
UNIT_CIRCLE_TOL = 1e-9


class UnitCircleRootError(ValueError):
    """A pole lies on (or numerically at) the unit circle: no bounded inverse exists."""


#: Relative size below which the anticausal tail before the window is left out (below float rounding).
EXTENSION_EPS = 1e-18


def decay_samples(rho: float, eps: float) -> int:
    """Samples for a geometric tail with ratio rho (< 1) to fall below eps (0 when rho is 0).

    Parameters
    ----------
    rho : float
        Ratio of the geometric tail (a pole magnitude), < 1.
    eps : float
        Relative size at which the tail counts as decayed, in (0, 1).

    Returns
    -------
    int
        Samples n with rho^n <= eps.
    """
    if rho <= 0.0:
        return 0
    return int(np.ceil(np.log(eps) / np.log(rho)))


def max_extension(N: int) -> int:
    """Most samples the backward pass is continued before a window of N samples.

    Parameters
    ----------
    N : int
        Window length (samples).

    Returns
    -------
    int
        The cap, max(4 N, 100000) samples.
    """
    return max(4 * int(N), 100_000)


def extension_samples(rho: float, N: int) -> tuple[int, float]:
    """(samples, tail): how far before a window of N samples the anticausal part with slowest reversed-time
    pole magnitude rho (< 1; 0 for none) is continued, and the relative size rho^samples of what is still
    left out (<= ``EXTENSION_EPS`` unless the cap ``max_extension(N)`` applies; 0 for rho = 0).

    Parameters
    ----------
    rho : float
        Slowest reversed-time pole magnitude of the anticausal part (< 1; 0 for none).
    N : int
        Window length (samples).

    Returns
    -------
    int
        Samples of continuation before the window.
    float
        Relative size rho^samples of the tail left out.
    """
    if rho <= 0.0:
        return 0, 0.0
    n = min(decay_samples(rho, EXTENSION_EPS), max_extension(N))
    return n, float(rho**n)


@dataclass(frozen=True)
class NoncausalFilter:
    """A rational filter with poles anywhere off the unit circle, applied as a bounded two-sided filter.

    ``delay`` may be negative (a time advance). ``eps`` sets the relative size at which ``n_pre`` and
    ``n_post`` consider a tail decayed.
    """

    zeros: np.ndarray
    poles: np.ndarray
    gain: float
    delay: int = 0
    eps: float = 1e-10
    causal: ZpkFilter = field(init=False, repr=False, compare=False)
    anticausal: ZpkFilter | None = field(init=False, repr=False, compare=False)
    _extensions: dict = field(default_factory=dict, init=False, repr=False, compare=False)  # N -> extension(N)

    def __post_init__(self) -> None:
        poles = np.asarray(self.poles, dtype=complex).ravel()
        if poles.size and not np.isfinite(poles).all():
            raise ValueError(f"poles must be finite, got {poles}")
        mag = np.abs(poles)
        on_circle = np.abs(mag - 1.0) < UNIT_CIRCLE_TOL
        if on_circle.any():
            bad = poles[on_circle][0]
            raise UnitCircleRootError(
                f"pole at z = {bad:.12g} (|z| = {abs(bad):.12g}) lies on the unit circle; such a filter "
                "has no bounded inverse (stable inversion needs | |z| - 1 | > "
                f"{UNIT_CIRCLE_TOL:g}); regularise or change the parameters"
            )
        stable, unstable = poles[mag < 1.0], poles[mag > 1.0]
        object.__setattr__(self, "poles", poles)
        object.__setattr__(self, "zeros", np.asarray(self.zeros, dtype=complex).ravel())
        object.__setattr__(self, "causal", ZpkFilter(self.zeros, stable, self.gain, max(self.delay, 0)))
        anti = None
        if unstable.size:
            inv = 1.0 / unstable
            anti = ZpkFilter([], inv, float(np.real(np.prod(-inv))), unstable.size)
        object.__setattr__(self, "anticausal", anti)

    @property
    def needs_stable_inversion(self) -> bool:
        """True when at least one pole lies outside the unit circle."""
        return self.anticausal is not None

    @property
    def n_pre(self) -> int:
        """Samples of pre-actuation the anti-stable part needs to decay to ``eps``."""
        if self.anticausal is None:
            return 0
        return decay_samples(float(np.max(np.abs(self.anticausal.poles))), self.eps)

    @property
    def n_post(self) -> int:
        """Samples of post-actuation the stable part needs to decay to ``eps``."""
        p = self.causal.poles
        return decay_samples(float(np.max(np.abs(p))), self.eps) if p.size else 0

    def extension(self, N: int) -> tuple[int, float]:
        """(samples, tail) of the backward pass's continuation before a window of N samples (see
        :func:`extension_samples`); (0, 0.0) without anti-stable poles.

        Parameters
        ----------
        N : int
            Window length (samples).

        Returns
        -------
        tuple
            Samples of continuation (int) and relative tail left out (float).
        """
        if self.anticausal is None:
            return 0, 0.0
        known = self._extensions.get(N)
        if known is None:
            known = self._extensions[N] = extension_samples(float(np.max(np.abs(self.anticausal.poles))), N)
        return known

    def apply(self, x: np.ndarray, hold_end: bool = True) -> np.ndarray:
        """Filter ``x`` along its last axis, exactly as the two-sided filter on the window with the
        input zero before it: the anti-stable part backward from the end of the window and on before it
        (see the module doc), then the causal part forward from rest. Beyond the end the input is taken
        at rest at its last value (``hold_end=True``, the default: a motion that has settled) or zero;
        this sets the time advance (delay < 0) and the backward pass's initial state. The backward pass
        runs first, on the raw input, so that this assumption is exact for a settled signal.

        Parameters
        ----------
        x : numpy.ndarray
            Input, samples along the last axis (any unit u).
        hold_end : bool, optional
            Whether the input beyond the window holds its last value (True) or is zero.

        Returns
        -------
        numpy.ndarray
            The filtered signal on the window, shape of ``x`` (units of u times the filter's).
        """
        x = np.asarray(x, dtype=float)
        if x.ndim in (1, 2):
            out = two_sided_apply(self.causal, self.anticausal, self.delay, self.extension(x.shape[-1])[0], x,
                                  hold_end)
            if out is not None:
                return out
        return self.apply_reference(x, hold_end)

    def apply_reference(self, x: np.ndarray, hold_end: bool = True) -> np.ndarray:
        """``apply`` by the timeline of copies, reversals and causal ``ZpkFilter`` passes: the reference the
        one-pass compiled filter (``filters.two_sided_apply``, the same numbers) is checked against, and
        the path taken where the CPU cannot flush subnormals or ``RATFF_GYM_KERNEL=0``.

        Parameters
        ----------
        x : numpy.ndarray
            Input, samples along the last axis (any unit u).
        hold_end : bool, optional
            Whether the input beyond the window holds its last value (True) or is zero.

        Returns
        -------
        numpy.ndarray
            The filtered signal on the window, shape of ``x``.
        """
        x = np.asarray(x, dtype=float)
        # an advance moves the first samples before the window, where the causal part still sees them
        ahead = min(-self.delay, x.shape[-1]) if self.delay < 0 else 0
        before = x[..., :ahead]
        if self.delay < 0:
            x = shift(x, self.delay, hold_end=hold_end)
        ext, _ = self.extension(x.shape[-1])
        timeline = x
        if ext or ahead:
            timeline = np.concatenate([np.zeros(x.shape[:-1] + (ext,)), before, x], axis=-1)
        if self.anticausal is not None:
            timeline = self.anticausal.apply(timeline[..., ::-1], at_rest=hold_end)[..., ::-1]
        return np.ascontiguousarray(self.causal.apply(timeline)[..., ext + ahead :])

    def freqresp(self, z: complex | np.ndarray) -> np.ndarray:
        """The transfer function H(z) at complex points (the same for the two-sided realisation).

        Parameters
        ----------
        z : complex or numpy.ndarray
            Complex points, e.g. exp(1j omega Ts).

        Returns
        -------
        numpy.ndarray
            Complex H(z), shape of ``z``.
        """
        return zpk_response(self.zeros, self.poles, self.gain, self.delay, z)


def inverse(filt: ZpkFilter | NoncausalFilter, eps: float = 1e-10) -> NoncausalFilter:
    """The two-sided inverse H^-1 (zeros become poles, delay becomes advance). Raises
    :class:`UnitCircleRootError` if H has a zero on the unit circle and ValueError for a zero gain.

    Parameters
    ----------
    filt : ZpkFilter or NoncausalFilter
        Filter H to invert.
    eps : float, optional
        Relative size at which the inverse's tails count as decayed.

    Returns
    -------
    NoncausalFilter
        H^-1, applied two-sided when H has zeros outside the unit circle.

    Raises
    ------
    UnitCircleRootError
        If H has a zero on the unit circle.
    ValueError
        If the gain of H is zero.
    """
    if filt.gain == 0.0:
        raise ValueError("cannot invert a filter with zero gain")
    return NoncausalFilter(filt.poles, filt.zeros, 1.0 / filt.gain, -filt.delay, eps)
