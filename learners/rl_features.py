"""What an RL policy sees and does on the iterative-tuning env: features of the last trial, steps in
well-conditioned coordinates.

An engineer tuning a feedforward trial by trial looks at the last error: how large it is against the
feedback-only error, where in the move it lies (windowed RMS), at which frequencies (band energies), and how
it projects on what each feedforward parameter can change (the basis regressors of r, filtered by a prior
model of the loop). :class:`TaskFeatures` computes these from what a learner may know - r, e, y, the theta
it applied, the basis, Ts and the feedback controller - never from the true plant, and normalises each of
them so that stages of very different scale (the random family: 0.5-200 kg, first mode 20 Hz to a quarter of
Nyquist, feedback-only costs from 1e-7 to 1e-1 m^2) give features of the same size.

Per task (one episode):

1. Trial 0 is feedback only (theta = 0), as for IV: nothing is known of this plant before it. Its measured
   cost is the J_fb that normalises everything after it.
2. From that trial a rigid-body mass is fitted by least squares, y ~ (1/m) P1 u with u = C_fb e the
   measured plant input and P1 = 1/s^2 (ZOH at Ts): the data and the known controller only.
3. The policy acts in :class:`learners.coordinates.SearchCoordinates` built from priors around that mass
   (``mass_factor`` either side) and resonances from 20 Hz to an eighth of the sample rate: one unit of
   any coordinate changes the prior model's predicted error by about the feedback-only error. u = 0 is the
   rigid-body feedforward of the fitted mass.
4. An action a in [-1, 1]^n is a step from the last applied u: u + ``step_scale`` sqrt(min(J/J_fb, 1)) a,
   clipped to the prior box. The step shrinks with the error, so the same action means the same relative
   move whether the last trial was a decade or eight decades below feedback only: without this a policy
   would have to output steps spanning four decades of size.

Features (float32, clipped to [-5, 5]; n = basis.n_params):

- ``level``: log10(J/J_fb) / 4 of the last error, J_fb the measured cost of the feedback-only trial (before
  the first step: the prior model's prediction of the rigid-body feedforward's error from that trial).
- ``cos_i`` (n): cosines between e and g_i = G0 d f / d u_i, the prior model's sensitivity of the error to
  coordinate i at the current u (f = C_ff(theta(u)) r, G0 = S0 P0 of the fitted rigid body).
- ``gn_i`` (n): the least-squares coefficients beta of e on the g_i (the prior model's Gauss-Newton step,
  u + beta), divided by the step size so that ``a = gn`` takes exactly that step.
- ``window_k`` (n_windows): log10(RMS of e in window k / RMS of e) / 2, equal time windows.
- ``band_k`` (n_bands): log10(share of the energy of e in band k) / 4; octave bands below Nyquist.
- ``u_i`` (n): the current coordinates / 4.
- ``trial``: the trial index / trials per task.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import control as ct
import numpy as np
from gymnasium import spaces
from scipy.signal import lfilter

from ratff_gym.loop import UnstableLoopError, close_loop
from ratff_gym.lti import zpk_of

from .coordinates import SearchCoordinates

__all__ = ["FEATURE_BOUND", "FeatureOptions", "TaskFeatures", "feature_names", "fit_rigid_body_mass"]

#: Bound of every feature (the observation Box is [-5, 5]); features are clipped to it.
FEATURE_BOUND = 5.0
#: Ratios J/J_fb are clipped to this range in the level feature and the step size.
LEVEL_RANGE = (1e-12, 1e3)
#: Lowest resonance of the coordinates' prior range (Hz): the random family's first mode is above it.
RESONANCE_LOW_HZ = 20.0
#: Highest resonance of the prior range as a fraction of the sample rate 1/Ts (an eighth: Nyquist / 4).
RESONANCE_HIGH_FRACTION = 0.125
#: Step of the central differences of theta(u) in the sensitivities (u is of order 1).
DIFF_STEP = 1e-4


def fit_rigid_body_mass(controller, Ts: float, e: np.ndarray, y: np.ndarray, f: np.ndarray | None = None) -> float:
    """The mass (kg) of the rigid body that best explains a trial: least squares of y on P1 u.

    u = C_fb e + f is the plant input the controller and the feedforward produced (computed, not measured) and
    P1 = Ts^2 (z + 1) / (2 (z - 1)^2) the ZOH double integrator (1/s^2); the loop starts at rest, so
    y = P1 u / m for a rigid body. Flexible modes and noise perturb the fit; it is a starting point, not an
    identification.

    Parameters
    ----------
    controller : control.LTI
        The feedback controller C_fb (discrete at Ts).
    Ts : float
        Sample time (s).
    e, y : numpy.ndarray
        The trial's measured error and output (m).
    f : numpy.ndarray or None
        The trial's feedforward force (N); None for a feedback-only trial.

    Returns
    -------
    float
        The fitted mass (kg).

    Raises
    ------
    ValueError
        When the data do not give a positive finite mass (e.g. y = 0).
    """
    u = zpk_of(controller, name="controller").apply(np.asarray(e, dtype=float))
    if f is not None:
        u = u + np.asarray(f, dtype=float)
    x = lfilter([0.0, 0.5 * Ts * Ts, 0.5 * Ts * Ts], [1.0, -2.0, 1.0], u)
    y = np.asarray(y, dtype=float)
    inv_m = float(np.dot(x, y) / max(float(np.dot(x, x)), 1e-300))
    if not (np.isfinite(inv_m) and inv_m > 0):
        raise ValueError(f"the trial gives no positive rigid-body mass (1/m = {inv_m:.3g}); the feedback-only trial "
                         "must move the stage (a reference that moves, y != 0)")
    return 1.0 / inv_m


@dataclass(frozen=True)
class FeatureOptions:
    """Options of :class:`TaskFeatures` (saved with a trained model so that its agent can rebuild them).

    Parameters
    ----------
    step_scale : float
        Step in u of a full action (a = 1) when the last trial cost as much as feedback only; the step is
        this times sqrt(J/J_fb).
    mass_factor : float
        The coordinates' prior mass range is the fitted mass divided and multiplied by this.
    n_windows : int
        Time windows of the RMS features.
    n_bands : int
        Octave bands of the spectral features (the lowest band reaches down to 0 Hz).
    """

    step_scale: float = 3.0
    mass_factor: float = 3.0
    n_windows: int = 8
    n_bands: int = 6

    def __post_init__(self) -> None:
        for name in ("step_scale", "mass_factor"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        if self.mass_factor < 1:
            raise ValueError(f"mass_factor must be >= 1 (the prior mass range m/f..m f), got {self.mass_factor}")
        for name in ("n_windows", "n_bands"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")

    @classmethod
    def from_dict(cls, options: dict | None) -> FeatureOptions:
        """From keyword options; unknown keys raise ValueError naming the known ones.

        Parameters
        ----------
        options : dict or None
            Keyword options (field names of this class); None means all defaults.

        Returns
        -------
        FeatureOptions
            The options.

        Raises
        ------
        ValueError
            If a key is not a field of this class.
        """
        options = dict(options or {})
        known = set(cls.__dataclass_fields__)
        unknown = set(options) - known
        if unknown:
            raise ValueError(f"unknown iterative feature options {sorted(unknown)}; known: {sorted(known)}")
        return cls(**options)

    def to_dict(self) -> dict:
        """JSON-friendly form."""
        return asdict(self)

    def size(self, n_params: int) -> int:
        """Number of features for a basis of ``n_params`` parameters.

        Parameters
        ----------
        n_params : int
            Number of basis parameters.

        Returns
        -------
        int
            1 + 3 n_params + n_windows + n_bands + 1.
        """
        return 1 + 3 * n_params + self.n_windows + self.n_bands + 1

    def space(self, n_params: int) -> spaces.Box:
        """The observation Box.

        Parameters
        ----------
        n_params : int
            Number of basis parameters.

        Returns
        -------
        gymnasium.spaces.Box
            float32 Box [-FEATURE_BOUND, FEATURE_BOUND]^size(n_params).
        """
        return spaces.Box(-FEATURE_BOUND, FEATURE_BOUND, shape=(self.size(n_params),), dtype=np.float32)


def feature_names(n_params: int, options: FeatureOptions | None = None) -> list[str]:
    """Names of the features, in order (see the module docstring).

    Parameters
    ----------
    n_params : int
        Number of basis parameters.
    options : FeatureOptions or None
        Feature options; None: defaults.

    Returns
    -------
    list of str
        One name per feature.
    """
    o = options or FeatureOptions()
    return (["level"] + [f"cos_{i}" for i in range(n_params)] + [f"gn_{i}" for i in range(n_params)]
            + [f"window_{k}" for k in range(o.n_windows)] + [f"band_{k}" for k in range(o.n_bands)]
            + [f"u_{i}" for i in range(n_params)] + ["trial"])


class TaskFeatures:
    """The features and the action map of one task (one episode); see the module docstring.

    Parameters
    ----------
    basis : ratff_gym.basis.Rational
        The env's bound basis.
    controller : control.LTI
        The feedback controller C_fb (discrete at Ts).
    Ts : float
        Sample time (s).
    weight : float or numpy.ndarray
        W of the cost ||e||_W^2 (scalar or per sample).
    trials : int
        Trials per task (normalises the trial feature).
    options : FeatureOptions or None
        Step size, mass prior, windows and bands.
    """

    def __init__(self, basis, controller, Ts: float, weight=1.0, trials: int = 10,
                 options: FeatureOptions | None = None):
        self.basis, self.controller, self.Ts = basis, controller, float(Ts)
        self.weight = np.asarray(weight, dtype=float)
        self.trials = int(trials)
        self.options = options or FeatureOptions()
        self.n = int(basis.n_params)
        self.coordinates: SearchCoordinates | None = None
        self.r: np.ndarray | None = None
        self.feedback_cost: float | None = None
        self.mass: float | None = None
        self.u = np.zeros(self.n)
        self.e: np.ndarray | None = None
        self.trial = 0
        self._sens: np.ndarray | None = None

    @classmethod
    def for_env(cls, env, options: FeatureOptions | None = None) -> TaskFeatures:
        """The features for an iterative-tuning env's stage (its public basis, controller, Ts, weight and
        trials per task only).

        Parameters
        ----------
        env : gymnasium.Env
            A ``ratff_gym/IterativeTuning-v0`` env (possibly wrapped).
        options : FeatureOptions or None
            Feature options; None: defaults.

        Returns
        -------
        TaskFeatures
            The features of a new task (call :meth:`start` with its feedback-only trial).
        """
        u = env.unwrapped
        return cls(u.basis, u.controller, u.Ts, u.weight, u.trials, options)

    # ------------------------------------------------------------------ the task's coordinates
    def start(self, r: np.ndarray, e: np.ndarray, y: np.ndarray) -> None:
        """Set up a task from its feedback-only trial (theta = 0): its measured cost is J_fb, the mass is
        fitted, the coordinates and the prior model are built, and the error of u = 0 (the rigid body), from
        which the first step starts, is predicted.

        Parameters
        ----------
        r : numpy.ndarray
            The task's reference (m).
        e, y : numpy.ndarray
            The feedback-only trial's measured error and output (m).

        Raises
        ------
        ValueError
            When the trial has no error (J_fb = 0), no mass can be fitted or the fitted rigid body is not
            stabilised by the controller.
        """
        self.r = np.asarray(r, dtype=float)
        e = np.asarray(e, dtype=float)
        self.feedback_cost = float(np.sum(self.weight * e * e))
        if not (np.isfinite(self.feedback_cost) and self.feedback_cost > 0):
            raise ValueError(f"the feedback-only trial's cost must be positive and finite (m^2), got "
                             f"{self.feedback_cost!r}: the task needs a reference that moves")
        self.mass = fit_rigid_body_mass(self.controller, self.Ts, e, y)
        f = self.options.mass_factor
        high_hz = RESONANCE_HIGH_FRACTION / self.Ts
        self.coordinates = SearchCoordinates.from_priors(
            self.basis, self.controller, self.Ts, self.r, (self.mass / f, self.mass * f),
            (RESONANCE_LOW_HZ, max(high_hz, RESONANCE_LOW_HZ)))
        P0 = ct.ss([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0 / self.mass]], [[1.0, 0.0]], [[0.0]])
        try:
            self._G0 = close_loop(P0, self.controller, self.Ts).SP
        except UnstableLoopError as exc:
            raise ValueError(f"the fitted rigid body ({self.mass:.4g} kg) is not stabilised by the controller: "
                             f"{exc}") from exc
        self.u = np.zeros(self.n)
        self.trial = 1
        # e(theta(u=0)) predicted by the prior model from the feedback-only error: e_fb - G0 f(u=0)
        self._set_error(e - self._G0.apply(self._feedforward(self.u)))

    def observe(self, e: np.ndarray) -> None:
        """The measured error of the trial that applied the last :meth:`theta_of`.

        Parameters
        ----------
        e : numpy.ndarray
            Measured error of that trial, shape (N,), m.
        """
        self.trial += 1
        self._set_error(np.asarray(e, dtype=float))

    def _feedforward(self, u: np.ndarray) -> np.ndarray:
        return self.basis.apply(self.coordinates.to_theta(u), self.r)

    def _set_error(self, e: np.ndarray) -> None:
        self.e = e
        self._sens = None

    @property
    def ratio(self) -> float:
        """J/J_fb of the current error, clipped to ``LEVEL_RANGE``."""
        cost = float(np.sum(self.weight * self.e * self.e))
        if not np.isfinite(cost):
            return LEVEL_RANGE[1]
        return float(np.clip(cost / self.feedback_cost, *LEVEL_RANGE))

    @property
    def step_size(self) -> float:
        """Step in u of a full action: ``step_scale`` sqrt(min(J/J_fb, 1))."""
        return self.options.step_scale * float(np.sqrt(min(self.ratio, 1.0)))

    def sensitivities(self) -> np.ndarray:
        """(N, n): g_i = G0 d f / d u_i at the current u, the prior model's columns.

        d f / d theta is exact for f = B^-1 A r: B^-1 Psi_A r for A's coefficients and -B^-1 Psi_B f for B's
        (one two-sided filter on all columns); d theta / d u, a map of n numbers, by central differences.
        """
        if self._sens is None:
            b, c = self.basis, self.coordinates
            theta = c.to_theta(self.u)
            f = b.apply(theta, self.r)
            cols = np.concatenate([b.numerator_regressors(self.r), -b.denominator_regressors(f)], axis=-1)
            dfdtheta = b.inverse_denominator_apply(theta, cols.T) if b.n_b else cols.T
            dtheta_du = np.empty((self.n, self.n))
            for i in range(self.n):
                d = np.zeros(self.n)
                d[i] = DIFF_STEP
                dtheta_du[:, i] = (c.to_theta(self.u + d) - c.to_theta(self.u - d)) / (2 * DIFF_STEP)
            self._sens = self._G0.apply(dfdtheta).T @ dtheta_du
        return self._sens

    def gauss_newton(self) -> np.ndarray:
        """beta: least-squares coefficients of e on the prior model's columns (the model's step in u)."""
        G = self.sensitivities()
        sw = np.sqrt(self.weight) * np.ones(self.r.size)
        norms = np.linalg.norm(G * sw[:, None], axis=0)
        scale = np.where(norms > 0, norms, 1.0)
        beta, *_ = np.linalg.lstsq(G * sw[:, None] / scale, sw * self.e, rcond=1e-10)
        return beta / scale

    # ------------------------------------------------------------------ observation and action
    def features(self) -> np.ndarray:
        """The feature vector (float32) of the current error and coordinates."""
        if self.coordinates is None:
            raise RuntimeError("call start() with the feedback-only trial first")
        o, e = self.options, self.e
        G = self.sensitivities()
        e_norm = float(np.linalg.norm(e))
        g_norm = np.linalg.norm(G, axis=0)
        denom = np.maximum(g_norm * e_norm, 1e-300)
        cos = (G.T @ e) / denom
        gn = self.gauss_newton() / self.step_size
        rms = np.sqrt(np.mean(e * e)) if e.size else 0.0
        windows = np.array([np.sqrt(np.mean(w * w)) if w.size else 0.0 for w in np.array_split(e, o.n_windows)])
        window_f = np.log10(np.maximum(windows, 1e-300) / max(rms, 1e-300)) / 2
        power = np.abs(np.fft.rfft(e)) ** 2
        edges = np.concatenate([[0], power.size * 2.0 ** -np.arange(o.n_bands - 1, -1, -1)]).astype(int)
        total = max(float(power.sum()), 1e-300)
        bands = np.array([power[a:b].sum() for a, b in zip(edges[:-1], edges[1:], strict=True)]) / total
        out = np.concatenate([[np.log10(self.ratio) / 4], cos, gn, window_f,
                              np.log10(np.maximum(bands, 1e-20)) / 4, self.u / 4, [self.trial / self.trials]])
        return np.clip(np.nan_to_num(out, nan=0.0), -FEATURE_BOUND, FEATURE_BOUND).astype(np.float32)

    def gauss_newton_action(self) -> np.ndarray:
        """The action that takes the prior model's Gauss-Newton step (clipped to [-1, 1])."""
        return np.clip(self.gauss_newton() / self.step_size, -1.0, 1.0)

    def theta_of(self, action: Sequence[float]) -> np.ndarray:
        """theta of the step ``action`` (clipped to [-1, 1]) from the current u; the new u becomes current.

        Parameters
        ----------
        action : sequence of float
            Step in the search coordinates, n_params entries in [-1, 1] (dimensionless; clipped).

        Returns
        -------
        numpy.ndarray
            theta, shape (n_params,), in the basis' physical units.

        Raises
        ------
        RuntimeError
            If :meth:`start` has not been called.
        ValueError
            If the action does not have n_params entries.
        """
        if self.coordinates is None:
            raise RuntimeError("call start() with the feedback-only trial first")
        a = np.clip(np.asarray(action, dtype=float).reshape(-1), -1.0, 1.0)
        if a.shape != (self.n,):
            raise ValueError(f"action must have {self.n} entries (one per coordinate), got {a.size}")
        lo, hi = self.coordinates.bounds
        self.u = np.clip(self.u + self.step_size * a, lo, hi)
        self._sens = None
        return self.coordinates.to_theta(self.u)
