"""Model-based norm-optimal ILC: without a basis (lifted), with a polynomial or rational basis, and
the extended-FIR variant (Bolder et al. 2015; Blanken et al. 2016 section IV).

These learners get an explicit plant model (a python-control system, e.g. the true stage with 10 %
errors) and form SP_hat with the known controller through ``ratff_gym.loop.close_loop``. With it,

    e_hat(theta) = e_tilde - SP_hat C_ff(theta) r,     e_tilde = e_j + SP_hat f_j,

and theta_{j+1} minimises J = weight ||e_hat||^2 + wf ||f||^2 + wdf ||f - f_j||^2 (``learners.nls``).
Robustness to model error comes from wf, wdf, the learning gain and the trial-level safeguard.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.sparse.linalg import LinearOperator, lsqr

from ratff_gym.basis import FreeSignal, Rational
from ratff_gym.inversion import UnitCircleRootError
from ratff_gym.kernels import single_threaded_blas
from ratff_gym.loop import close_loop
from ratff_gym.trial import motion_window

from .agent import Agent
from .nls import Prediction, TrialTrustRegion, levenberg_marquardt, noise_tolerance, sm_iterations
from .oracle import grid_candidates


def _model_loop(model, controller, Ts):
    try:
        return close_loop(model, controller, Ts)
    except ValueError as exc:
        raise ValueError(f"model: {exc}") from exc


def _max_gain(filt) -> float:
    """max |filt(e^{j w})| over 0 < w <= pi."""
    w = np.exp(1j * np.linspace(1e-4, np.pi, 2048))
    return float(np.max(np.abs(filt.freqresp(w))))


def _legacy_weight(weight, we):
    """``weight``, or the former keyword ``we`` when it is given instead (a DeprecationWarning)."""
    if we is None:
        return weight
    if weight is not None:
        raise ValueError("give the error weight as weight=..., not both weight and the former we=")
    warnings.warn("the keyword 'we' is now 'weight' (as in the env and IV)", DeprecationWarning, stacklevel=3)
    return we


def _check_weights(weight, wf, wdf) -> tuple[float | np.ndarray, float, float | None]:
    """weight (scalar or per-sample vector, >= 0, not all zero; None: 1), wf >= 0, wdf >= 0 or None;
    ValueError otherwise."""
    if weight is None:
        weight = 1.0
    w = np.asarray(weight, dtype=float)
    if w.ndim > 1 or not np.all(np.isfinite(w)) or np.any(w < 0) or not np.any(w > 0):
        raise ValueError(f"weight must be a finite non-negative weight (scalar or per-sample vector) that is not "
                         f"all zero, got {weight!r}: use e.g. weight=1.0")
    for name, value in (("wf", wf), ("wdf", wdf)):
        if value is None and name == "wdf":
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)) \
                or not (np.isfinite(value) and value >= 0):
            raise ValueError(f"{name} must be a finite non-negative number, got {value!r}: use {name}=0.0 for none")
    return (float(w) if w.ndim == 0 else w), float(wf), (None if wdf is None else float(wdf))


TRUST_REGIONS = ("adaptive", "fixed")


def _check_trust_region(trust_region: str) -> str:
    if trust_region not in TRUST_REGIONS:
        raise ValueError(f"trust_region must be one of {TRUST_REGIONS}, got {trust_region!r}")
    return trust_region


class _TrialTrustRegionMixin:
    """The adaptive trust region shared by BasisILC and LiftedILC (see ``nls.TrialTrustRegion``).

    Keeps the base trial (theta, e, measured cost), the proposal made from it (theta, predicted cost),
    and an estimate of the measurement noise; subclasses provide ``_propose(r, e_base, theta_base, wdf)
    -> (theta, predicted error cost, record)`` and ``_feedforward(theta, r)``."""

    trust: TrialTrustRegion

    def _tr_reset(self) -> None:
        self.trust.reset()
        self._base: tuple[np.ndarray, np.ndarray, float] | None = None
        self._proposal: tuple[np.ndarray, float] | None = None
        self._noise_var: float | None = None
        self._repeats = 1  # trials at the base theta whose errors are averaged into the base
        self._repeating = False  # the proposal is the base theta again (see ``average_repeats``)
        self._floor_offset = 0.0  # N q (1 - 1/repeats): the noise floor a single trial has above the base
        # per band of the DFT, summed over the measured steps (``band_check``): sum c |DF|^2, sum c D conj(DF),
        # sum c |D|^2 and the noise energy expected in the last (D = sqrt(weight) (e - e_hat), c the bin weight)
        self._bands: list[np.ndarray] | None = None

    #: Further narrowings (mu x tighten each) of a step whose worst case still exceeds the base's cost after
    #: the one to the model-error floor (0: none, BasisILC; see LiftedILC).
    extra_narrowing = 0

    #: Apply the base theta again, and average the errors of the trials at it, when the best step predicts a
    #: gain the noise in the base's data could account for (see the BasisILC class doc).
    average_repeats = False
    #: Apply the base theta again (averaged) while the base's cost is within the noise tolerance of its
    #: noise floor N q (LiftedILC).
    hold_at_floor = False

    def _measured_cost(self, e: np.ndarray) -> float:
        return float(np.sum(self.weight * e * e))

    def _estimate_noise(self, r: np.ndarray, e: np.ndarray, theta: np.ndarray) -> float:
        """Weighted noise variance per sample (m^2), from the samples before the motion starts, where the
        model's prediction of e (S_hat r - SP_hat f) is subtracted; 0 if fewer than 50 such samples."""
        start, _ = motion_window(r)
        if start < 50:
            return 0.0
        f = self._feedforward(theta, r)
        e_model = self.model_loop.S.apply(r) - self.model_loop.SP.apply(f)
        w = self.weight if np.ndim(self.weight) == 0 else self.weight[:start]
        return float(np.mean(w * (e - e_model)[:start] ** 2))

    def _tolerance(self, J: float, n: int) -> float:
        return noise_tolerance(J, self._noise_var or 0.0, n)

    #: Judge a step also by the model error measured per frequency band on the task's steps
    #: (``_measured_model_cost``; LiftedILC, ExtendedFIR).
    band_check = False
    #: Bins of the zero-padded (2 N) DFT per band of that estimate.
    error_band = 4

    @staticmethod
    def _bin_weights(n: int) -> np.ndarray:
        """Per bin of the one-sided 2n-point DFT, what |X|^2 counts for in ||x||^2 (Parseval: every bin but
        0 and n stands for its mirror too), shape (n + 1,)."""
        c = np.full(n + 1, 2.0 / (2 * n))
        c[[0, -1]] = 1.0 / (2 * n)
        return c

    def _spectrum(self, x: np.ndarray) -> np.ndarray:
        """The 2N-point DFT of x (shape (N,)), scaled so that sum |X|^2 over its bins is ||x||^2."""
        return np.fft.rfft(x, 2 * x.size) * np.sqrt(self._bin_weights(x.size))

    def _per_band(self, x: np.ndarray) -> np.ndarray:
        """Sums of x over consecutive bands of ``error_band`` bins (the last band zero-padded)."""
        bands = -(-x.size // self.error_band)
        return np.pad(x, (0, bands * self.error_band - x.size)).reshape(bands, self.error_band).sum(axis=1)

    def _measure_bands(self, d: np.ndarray, df: np.ndarray, response: np.ndarray, q2: float) -> None:
        """Add one measured step to the banded model-error estimate: d = sqrt(weight) (e - e_hat) (m), df the
        step (N), response = sqrt(weight) SP_hat df (m), q2 the noise variance per sample of d (m^2)."""
        D, F = self._spectrum(d), self._spectrum(df)
        noise = q2 * self.error_band  # white noise of variance q2 per sample: q2 per bin of _spectrum
        # a band is used where the step's predicted response there is well above the noise of two trials
        ok = np.repeat(self._per_band(np.abs(self._spectrum(response)) ** 2) > 10 * noise, self.error_band)[:F.size]
        D, F = np.where(ok, D, 0.0), np.where(ok, F, 0.0)
        sums = [self._per_band(np.abs(F) ** 2), self._per_band(D * np.conj(F)), self._per_band(np.abs(D) ** 2),
                self._per_band(ok * q2)]
        self._bands = sums if self._bands is None else [a + b for a, b in zip(self._bands, sums, strict=True)]

    def _band_model(self) -> tuple[np.ndarray, np.ndarray]:
        """Per band: the least-squares estimate H of the (weighted) model error SP - SP_hat from the measured
        steps (D = -H DF), and the energy per unit step energy of what H leaves unexplained beyond the
        noise (five standard deviations of it taken off: a chi-square of ~error_band / 2 degrees per step)."""
        FF, DF, DD, noise = self._bands
        has = FF > 0
        H = np.where(has, -DF / np.where(has, FF, 1.0), 0.0)
        left = DD - np.abs(DF) ** 2 / np.where(has, FF, 1.0) - noise * (1 + 5 * np.sqrt(2 / self.error_band))
        return H, np.where(has, np.maximum(left, 0.0) / np.where(has, FF, 1.0), 0.0)

    def _measured_model_cost(self, r, e_base, theta_base, theta, J_pred: float) -> float:
        """The cost of the step from the base to theta predicted with the model error measured per frequency
        band on the steps of the task (``_band_model``), plus what that estimate leaves unexplained, by the
        triangle inequality (m^2; -inf without ``band_check`` or before a step was measured; see LiftedILC)."""
        if not self.band_check or self._bands is None or not np.isfinite(J_pred):
            return -np.inf
        H, left = self._band_model()
        try:
            df = self._feedforward(theta, r) - self._feedforward(theta_base, r)
        except UnitCircleRootError:
            return np.inf
        n = df.size
        F = self._spectrum(df)
        correction = np.fft.irfft(np.repeat(H, self.error_band)[:F.size] * F / np.sqrt(self._bin_weights(n)),
                                  2 * n)[:n]
        e_hat = self._predicted_error(r, e_base, theta_base, theta)
        if e_hat is None:
            return np.inf
        J_model = float(np.sum((np.sqrt(self.weight) * e_hat - correction) ** 2))
        unexplained = float(np.sum(left * self._per_band(np.abs(F) ** 2)))
        return float((np.sqrt(J_model) + np.sqrt(unexplained)) ** 2)

    def _predicted_error_cost(self, r, e_base, theta_base, theta) -> float:
        e_hat = self._predicted_error(r, e_base, theta_base, theta)
        return np.inf if e_hat is None else self._measured_cost(e_hat)

    def _robust_cost(self, r, e_base, theta_base, theta, energy, response: bool) -> tuple[float, float]:
        """(J_pred, worst case) of the step from the base to theta, whose ||f - f_base||^2 / max(weight)
        is ``energy`` (``nls.TrialTrustRegion.robust_cost``: by the step's predicted response if
        ``response``, else by the largest gain of SP_hat)."""
        e_hat = self._predicted_error(r, e_base, theta_base, theta)
        if e_hat is None:
            return np.inf, np.inf
        J_pred = self._measured_cost(e_hat)
        # e_base - e_hat = SP_hat df: the step's predicted response
        response_energy = float(np.max(self.weight)) * float(np.sum((e_base - e_hat) ** 2)) if response else None
        return J_pred, self.trust.robust_cost(J_pred, energy, response_energy)

    def _tr_update(self, r, e, theta_j) -> tuple[np.ndarray, dict]:
        J = self._measured_cost(e)
        if self._noise_var is None:
            self._noise_var = self._estimate_noise(r, e, theta_j)
        verdict, extra = "start", {}
        same = self._base is not None and self._proposal is not None and self._repeating \
            and np.array_equal(theta_j, self._base[0])
        if same:
            # the base theta applied again: its errors are averaged, which divides the noise in the base by k
            k = self._repeats
            e_avg = (k * self._base[1] + e) / (k + 1)
            self._base, self._repeats = (self._base[0], e_avg, self._measured_cost(e_avg)), k + 1
            self.trust.judge(self._base[2], self._base[2], self._base[2], 0.0)  # a stall: widen by one decade
            verdict = f"repeat: {k + 1} trials averaged"
        elif self._base is not None and self._proposal is not None:
            expected = self._proposal[0]
            if np.allclose(theta_j, expected, rtol=1e-9, atol=1e-12 * float(np.max(np.abs(expected), initial=0.0))):
                # a step too small to be resolved above the noise says nothing about the model error
                resolvable = self._base[2] - self._proposal[1] > 10 * self._tolerance(self._base[2], e.size)
                extra = self._discrepancy(r, e, theta_j) if resolvable else {}
                # an averaged base has a lower noise floor than the single trial it is compared with
                J_base, J_pred = self._base[2] + self._floor_offset, self._proposal[1] + self._floor_offset
                verdict = self.trust.judge(J_base, J_pred, J, self._tolerance(J_base, e.size),
                                           extra.get("eps2", np.nan), extra.get("step_energy", np.nan),
                                           extra.get("eps2_response", np.nan))
            else:
                verdict = "restart: the applied theta is not the one proposed"
        if verdict != "step back" and not same:
            self._base, self._repeats = (np.array(theta_j, dtype=float), e.copy(), J), 1
        theta_b, e_b, J_b = self._base
        f_b = self._feedforward(theta_b, r)
        previous, narrowed = None, 0
        q = (self._noise_var or 0.0) / self._repeats
        # the base is at its noise floor N q (``hold_at_floor``): no step can gain what one trial resolves, and
        # a step fitted to the base's noise only moves the noise-free cost; the base theta is applied again
        # (its errors averaged) without solving for a step
        hold = self.hold_at_floor and self.trust.adaptive and q > 0 \
            and not J_b - e.size * q > self._tolerance(J_b, e.size)
        if hold:
            desired, record, J_pred, robust, banded = theta_b.copy(), {"hold": True}, J_b, J_b, -np.inf
            wdf = self.trust.wdf
        for _ in range(0 if hold else 2 + self.extra_narrowing):
            wdf = self.trust.wdf
            desired, record = self._propose(r, e_b, theta_b, wdf)
            if self.gain != 1.0:  # the agent moves gain x (target - applied): aim at theta_b + gain (desired - theta_b)
                desired = theta_b + self.gain * (desired - theta_b)
            try:
                step = float(np.sum((self._feedforward(desired, r) - f_b) ** 2))
            except UnitCircleRootError:
                step = np.inf
            energy = step / float(np.max(self.weight))
            # the step applied is checked by the largest gain of SP_hat: a step into frequencies where the
            # model is worse than along the steps measured so far is still covered
            J_pred, robust = self._robust_cost(r, e_b, theta_b, desired, energy, response=False)
            banded = self._measured_model_cost(r, e_b, theta_b, desired, J_pred)
            if previous is not None and not J_pred < J_b:  # narrowed until nothing is predicted: one back
                desired, record, J_pred, robust, banded, wdf, self.trust.mu = previous
                break
            # a step whose worst case (with the model error measured at its size) could raise the cost is
            # shortened: re-solved straight at that model-error floor; one whose cost under the model error
            # measured per frequency band (``_measured_model_cost``) exceeds the base's is shortened up to
            # ``extra_narrowing`` times by mu x tighten
            if robust <= J_b and not banded > J_b:
                break
            if robust > J_b and self.trust.can_narrow(energy):
                mu = self.trust.model_floor * self.trust.model_error(energy)
            elif banded > J_b and self.trust.adaptive and narrowed < self.extra_narrowing:
                mu, narrowed = max(self.trust.mu * self.trust.tighten, self.trust.restart), narrowed + 1
            else:
                break
            previous = (desired, record, J_pred, robust, banded, wdf, self.trust.mu)
            self.trust.mu = mu
        if not self.trust.adaptive and banded > J_b:
            # the fixed W_df (the paper's update) is kept: a step that the model error measured per band
            # predicts to raise the cost is shortened along its line, halved up to ``extra_narrowing`` times,
            # else the base theta is applied again
            for k in range(1, self.extra_narrowing + 1):
                shorter = theta_b + 0.5**k * (desired - theta_b)
                J_short = self._predicted_error_cost(r, e_b, theta_b, shorter)
                if self._measured_model_cost(r, e_b, theta_b, shorter, J_short) <= J_b:
                    desired, J_pred, record = shorter, J_short, {**record, "shortened": 0.5**k}
                    break
            else:
                desired, J_pred, record = theta_b.copy(), J_b, {**record, "shortened": 0.0}
            banded = self._measured_model_cost(r, e_b, theta_b, desired, J_pred)
        self._repeating = False
        if self.average_repeats and self.trust.adaptive and q > 0:
            # J_base - J_pred = 2 <e_base, G df> - ||G df||^2 carries the noise of the base as 2 <n, G df>, of
            # standard deviation 2 sqrt(q) ||G df|| (q: noise variance per sample of the base). A gain below
            # three of those the noise alone can give (a least-squares fit of pure noise gains n_params q,
            # 0.5 sqrt(n_params) of them): the base theta is applied again and its errors averaged
            e_hat = self._predicted_error(r, e_b, theta_b, desired)
            change = np.inf if e_hat is None else np.sqrt(self._measured_cost(e_b - e_hat))
            if not J_b - J_pred > 6 * np.sqrt(q) * change:
                desired, J_pred, self._repeating = theta_b.copy(), J_b, True
                record = {**record, "repeat": True}
        if hold:
            self._repeating = True
        self._floor_offset = e.size * (self._noise_var or 0.0) * (1 - 1 / self._repeats)
        self._proposal = (desired.copy(), J_pred)
        target = theta_j + (desired - theta_j) / self.gain
        if np.isfinite(banded):
            record["banded_cost"] = banded
        record.update(trust_region=verdict, wdf=wdf, robust_cost=robust, mu=self.trust.mu, predicted_error_cost=J_pred,
                      noise_tolerance=self._tolerance(J, e.size), **extra)
        return target, record

    def _discrepancy(self, r, e, theta_j) -> dict:
        """How far the trial was from its prediction, relative to the step: eps2 = ||e - e_hat||^2 /
        (max|SP_hat|^2 ||f_j - f_base||^2), a lower bound on the squared relative model error."""
        theta_b, e_b, _ = self._base
        e_hat = self._predicted_error(r, e_b, theta_b, theta_j)
        if e_hat is None:
            return {}
        df = self._feedforward(theta_j, r) - self._feedforward(theta_b, r)
        # e - e_hat carries the noise of both trials, per sample variance q (1 + 1/k) for a base of k averaged
        # trials: its expected energy, and five standard deviations of it (sqrt(2 N) per unit of variance),
        # are taken off, so that eps2 stays a lower bound when the step is small against the noise
        q2 = (1 + 1 / self._repeats) * (self._noise_var or 0.0)
        d2 = float(np.sum((e - e_hat) ** 2)) - q2 * (e.size + 5 * np.sqrt(2 * e.size))
        energy = float(np.sum(df * df)) / float(np.max(self.weight))
        den = self.trust.scale * energy
        response = float(np.sum((e_b - e_hat) ** 2))  # ||SP_hat df||^2
        if self.band_check:
            sw = np.sqrt(self.weight)
            self._measure_bands(sw * (e - e_hat), df, sw * (e_b - e_hat), q2)
        return {"eps2": max(d2, 0.0) / den if den > 0 else np.nan, "step_energy": energy,
                "eps2_response": max(d2, 0.0) / response if response > 0 else np.nan}

    def observe(self, obs, reward, terminated, truncated, info) -> None:
        super().observe(obs, reward, terminated, truncated, info)
        if self.last_update.get("rejected") and self.trust.adaptive:
            # the agent's safeguard went back to the best theta: that trial becomes the base, tighter, and
            # the model error the failed step showed bounds every later step of the task
            extra = self._failed_step_discrepancy(obs, info)
            if extra is not None:
                self.trust.failed(extra.get("eps2", np.nan), extra.get("eps2_response", np.nan))
            self.trust.narrow()
            self.trust.mu = max(self.trust.mu, self.trust.model_floor * self.trust.eps2)
            self._proposal = None
            self.last_update.update(trust_region="rejected: tighten", mu=self.trust.mu, **(extra or {}))
        elif self.last_update.get("rejected") and self.band_check:
            # the fixed rule keeps W_df, but the failed step's model error is measured per band all the same
            self._failed_step_discrepancy(obs, info)

    def _failed_step_discrepancy(self, obs, info) -> dict | None:
        """``_discrepancy`` of the trial the agent's safeguard rejected, when it ran the step proposed from
        the current base (its model error measured, per band too with ``band_check``); None otherwise."""
        applied = np.asarray(info.get("theta", self.theta), dtype=float)
        if self._base is None or self._proposal is None or not np.allclose(applied, self._proposal[0]):
            return None
        r, e = np.asarray(obs["r"], dtype=float), np.asarray(obs["e"], dtype=float)
        with single_threaded_blas():
            return self._discrepancy(r, e, applied)


class BasisILC(_TrialTrustRegionMixin, Agent):
    """Norm-optimal ILC with basis functions and a model (Bolder Thm 2 for B = 1, Thm 4 / Procedure 5
    = Blanken Procedure 1 for a rational basis), with a trust region that adapts to the trials.

    Each update minimises J(theta) = weight ||e_hat||^2 + wf ||f||^2 + W_df ||f - f_j||^2 (Bolder (3);
    Thm 2 solves it in closed form for a polynomial basis, Thm 4 / Procedure 5 iterate it with the frozen
    B^-1 weight, polished by Levenberg-Marquardt on J where Steiglitz-McBride cannot lower J).

    **Why adapt W_df.** W_df is a trust region: it limits the step to where the model is believed. A fixed
    W_df has no right value: the paper's W_df = 0 with an exact model gives the optimum in one trial, and
    with a 10 %-wrong model makes the iteration oscillate (23 <-> 580 x the oracle on the default stage);
    a fixed W_df = 1e-3 weight max|SP_hat|^2 keeps it stable but stalls at 21 x the oracle whatever the model,
    even an exact one (the damped update stops in a local minimum of J that the plain update jumps over).
    The trials themselves say how far the model can be trusted.

    **The rule** (``trust_region="adaptive"``, ``nls.TrialTrustRegion``): a trial-level
    Levenberg-Marquardt on W_df = mu weight max|SP_hat|^2. Every update is computed from the data of a *base*
    trial and predicts its own error cost J_pred = weight ||e_hat(theta_next)||^2. The next trial measures
    J_meas. Both contain one noise floor of the same expected size, so they are compared directly, with a
    tolerance of five standard deviations of the difference of two trials' noise terms (the noise
    variance is estimated from the samples before the motion starts in the first trial, where the model
    predicts e exactly; ``nls.noise_tolerance``):

    - a trial worse than its base (J_meas > J_base + tol) is a failed step: *step back*, i.e. compute
      the next theta again from the base trial's data with mu x 10 (from 0: 1e-4);
    - otherwise the trial is the new base, and alpha = log(J_base/J_meas) / log(J_base/J_pred), the
      share of the predicted decades the trial achieved, decides: alpha >= 0.8 (the model predicted
      well) loosens, mu / 100, and below 1e-6 mu is 0 (Bolder's plain update, W_df = 0); alpha < 0.25
      tightens, mu x 10; in between mu is kept; when the predicted improvement is within the noise
      tolerance mu / 10 (a stalled prediction must not freeze the iteration);
    - *model-error floor* (``robust``, default for rational bases and LiftedILC): every step resolvable
      above the noise measures eps2 = ||e_meas - e_hat||^2 / (max|SP_hat|^2 ||f - f_base||^2), a lower
      bound on the squared relative model error along that step. Reason: ||(SP - SP_hat) df||^2 <=
      eps^2 max|SP_hat|^2 ||df||^2, so with W_df >= eps^2 weight max|SP_hat|^2 the penalty of (3) on the
      step covers the worst effect of the model error on it. mu never goes below the eps2 of the latest
      step that agreed with its prediction, nor below that of any step that failed (a step back, or the
      agent's safeguard). A proposal is checked with the error measured at its own size: its worst case
      must not exceed J_base, else it is re-solved at that floor. The worst case is (sqrt(J_pred) + eps
      ||SP_hat|| ||df||)^2, with eps2 the largest measured along any step of the task no larger than it
      (``nls.TrialTrustRegion.model_error``). Why by size: the relative model error grows with the step. The first
      steps from feedback only are large and measure an eps2 one to three decades above the small
      steps near convergence; holding W_df at the largest error seen slowed convergence by decades
      (BolderMotion, 10 % model error: 2.8e4 instead of 28 x the oracle by trial 10), while following
      only the latest small step let a large step into another basin through (default stage, 10 %
      model, W_df started at 0: one trial 27 x worse than the one before). For a polynomial basis the
      floor is off: the Thm 2 update (7) is one linear least squares that converged monotonically with
      10 % model errors on every built-in stage, and the floor slowed it.
    - *loosening to the floor*: with the model-error floor on, a trial that agreed (alpha >= 0.8) and
      measured eps2 along its step sets mu to that floor at once instead of mu / 100: W_df = eps2 weight
      max|SP_hat|^2 already covers the error the step showed, and the robust check bounds the next step.
      With an exact model the plain update then comes at trial 1, not trial 3-4. eps2 takes off the
      expected noise energy of the two trials and five standard deviations of it, so a small step on a
      noisy trial does not read the noise as model error (which held W_df at 1e-6 with an exact model).
    - *other basins* (rational basis, Procedure 5): J(theta) has local minima and iterations from the
      base stay in its basin. At the first update after trial 0, and again whenever the step from a new
      base predicts no gain beyond the noise tolerance (``search_when_stalled``: the iteration has
      reached the bottom of its basin, so only another basin can still gain), the best denominators of
      ``oracle.denominator_grid`` on four frequencies, each with its least-squares numerator and
      polished by Levenberg-Marquardt on J, and, while mu is at most ``floor``, a start from theta = 0
      in every update, compete with the step from the base; the lowest *worst case* (the robust cost
      above, with the error measured so far) wins, so a jump to another basin is taken only when the
      model error measured on the task cannot undo its predicted gain. The grid is searched at most
      once per base theta (a repeat keeps the base). At a stall the starts are ranked by the worst case
      of a relative error of their response (``response_bound``): (sqrt(J_pred) + eps_r ||SP_hat
      df||)^2, with eps_r^2 = ||e_meas - e_hat||^2 / ||SP_hat df||^2 the largest measured along any step
      of the task no larger than it (``nls.TrialTrustRegion.response_error``). Reason: a relative plant
      error P = P_hat (1 + delta) gives SP - SP_hat = SP_hat delta S_hat / (1 + T_hat delta), a relative
      error of SP, so ||(SP - SP_hat) df|| <= eps_r ||SP_hat df||, and ||SP_hat df|| = ||e_base -
      e_hat|| is known for every start; the bound by the largest gain counts a step at that gain
      whatever its frequencies (random stage 48, 2 % model, at its stall: a start of noise-free cost
      1.5 x the oracle against the base's 9.3 had a worst case of 18.9 and was refused). Only at a stall:
      ranking every update's starts so let the default stage with a 5 % model end at 13.1 instead of 8.2
      x the oracle, and checking the step applied so let the wafer stage with a 10 % model rise 30x in
      one trial (a step into the frequencies where the model is worst; small steps near convergence
      measured eps_r^2 up to 1.9 there). The step applied is always checked at the largest gain.
    - *repeats* (``average_repeats``, BasisILC): J_base - J_pred = 2 <e_base, SP_hat df> - ||SP_hat
      df||^2 carries the noise of the base trial as 2 <n, SP_hat df>, of standard deviation 2 sqrt(q)
      ||SP_hat df|| (q: noise variance per sample). When the best step predicts a gain below three of
      those (a least-squares fit of pure noise gains about n_params q, 0.5 sqrt(n_params) of them), the
      base theta is applied again and the errors of the trials at it are averaged (q / k after k
      trials), instead of stepping on one trial's noise; the averaged base is compared with a single
      trial after adding back the noise floor N q (1 - 1/k) it lacks.

    Comparing decades rather than the LM gain ratio (J_base - J_meas)/(J_base - J_pred) matters at the
    trial level: from feedback only a 10 %-wrong model still achieves 99.6 % of the predicted reduction
    while its trial costs 1600 x the prediction, and the gain ratio would loosen straight into the
    oscillation. The agent's ``reject_factor`` safeguard stays as the outer net; when it fires the trust
    region tightens too. ``trust_region="fixed"`` is the papers' update with W_df as given (Bolder Thm 2,
    Thm 4 / Procedure 5, Blanken Procedure 1).

    Parameters
    ----------
    basis : Rational
        A polynomial or rational basis (``ratff_gym.Polynomial`` / ``Rational``).
    controller, Ts : the feedback controller and the sample time (s) of the env.
    model : python-control system
        The plant model (never the env's own plant); SP_hat is formed with ``controller``.
    weight : float or ndarray
        Weight of the error (per sample, scalar or vector; >= 0, not all zero).
    wf : float
        Weight of ||f||^2 (N^-2 m^2: J is in m^2), >= 0.
    wdf : float or None
        Weight of ||f - f_j||^2 (N^-2 m^2), >= 0: the start of the adaptive trust region, or the fixed
        value. None: 1e-3 weight max|SP_hat|^2 for a rational basis, 0 for a polynomial one (``default_wdf``).
    trust_region : {"adaptive", "fixed"}
        Adapt W_df to the trials (default) or keep it (the papers' update).
    gain : float
        Learning gain in (0, 1].
    optimal : bool
        Polish every update with Levenberg-Marquardt on J itself (the SM fixed point is not a minimiser).
    prefilter : bool
        Keep the frozen B^-1 weight (False gives the extended FIR of Bolder IV-B).
    max_iter, tol : inner Steiglitz-McBride iterations (>= 1) and their relative tolerance (> 0).
    theta0 : ndarray or None
        Start (zeros: feedback only).
    reject_factor : float
        The agent's safeguard (``learners.agent.Agent``).
    """

    name = "ILC"
    average_repeats = True
    #: Rank the starts of an update (``_worst_case``) by the worst case of a relative error of their predicted
    #: response instead of by the largest gain of SP_hat (see the class doc).
    response_bound = True
    #: Use ``response_bound`` only where the step from the base is stalled (elsewhere it let the default stage
    #: with a 5 % model end at 13.1 instead of 8.2 x the oracle).
    response_bound_at_stalls_only = True
    #: Search the grid of denominators again when the step from a new base predicts no gain beyond the noise.
    search_when_stalled = True

    def __init__(self, basis: Rational, controller, Ts: float, model, weight: float | np.ndarray | None = None,
                 wf: float = 0.0, wdf: float | None = None, gain: float = 1.0, optimal: bool = False,
                 prefilter: bool = True, max_iter: int = 30, tol: float = 1e-10,
                 theta0: np.ndarray | None = None, reject_factor: float = 2.0, trust_region: str = "adaptive",
                 robust: bool | None = None, *, we: float | np.ndarray | None = None):
        if not isinstance(basis, Rational):
            raise ValueError("BasisILC needs a Polynomial or Rational basis (use LiftedILC for Psi = I)")
        self.weight, self.wf, wdf = _check_weights(_legacy_weight(weight, we), wf, wdf)
        if isinstance(max_iter, bool) or not float(max_iter).is_integer() or max_iter < 1:
            raise ValueError(f"max_iter must be a positive integer, got {max_iter!r}")
        if not (np.isfinite(tol) and tol > 0):
            raise ValueError(f"tol must be a positive number, got {tol!r}")
        self.trust_region = _check_trust_region(trust_region)
        self.basis = basis.bind(Ts)
        self.controller = controller  # the known feedback controller (python-control), as the env has it
        self.model_loop = _model_loop(model, controller, Ts)
        self.optimal, self.prefilter = bool(optimal), bool(prefilter)
        self.max_iter, self.tol = int(max_iter), float(tol)
        scale = float(np.max(self.weight)) * _max_gain(self.model_loop.SP) ** 2
        start = self.default_wdf() if wdf is None else wdf
        robust = self.basis.is_rational if robust is None else bool(robust)
        self.trust = TrialTrustRegion(scale, start / scale, adaptive=trust_region == "adaptive",
                                      model_floor=1.0 if robust else 0.0)
        kind = "rational" if self.basis.is_rational else "polynomial"
        self.name = ("ILC-optimal " if optimal else "ILC ") + kind if prefilter else "extended FIR"
        super().__init__(self.basis.n_params, theta0, gain, reject_factor)

    @property
    def wdf(self) -> float:
        """The current weight on the change of f (N^-2 m^2)."""
        return self.trust.wdf

    def default_wdf(self) -> float:
        """The default start of the weight on the change of f (see the class doc)."""
        if not self.basis.is_rational:
            return 0.0
        return 1e-3 * float(np.max(self.weight)) * _max_gain(self.model_loop.SP) ** 2

    @classmethod
    def for_env(cls, env, model, **options) -> BasisILC:
        """An ILC learner for env with an explicit plant ``model`` (never the env's own plant).

        Parameters
        ----------
        env : gymnasium.Env
            The env (possibly wrapped); only its basis, controller, Ts and weight are read.
        model : object
            The plant model the learner uses (not the env's plant).
        **options
            Keyword arguments of :class:`BasisILC` (``weight`` defaults to the env's unless ``we`` is given).

        Returns
        -------
        BasisILC
            The learner.
        """
        u = env.unwrapped
        if "we" not in options:
            options.setdefault("weight", u.weight)
        learner = cls(u.basis, u.controller, u.Ts, model, **options)
        learner.n_samples = int(u.N)  # trials of another length are refused, also when fed by hand
        return learner

    def _on_reset(self) -> None:
        self._cache: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._tr_reset()

    def _on_new_task(self, r: np.ndarray) -> None:
        psi = self.basis.numerator_regressors(r)
        self._cache = (r, psi, self.model_loop.SP.apply(psi.T).T)
        self._base, self._proposal, self._noise_var = None, None, None
        self._searched, self._searched_at = False, None

    def _feedforward(self, theta: np.ndarray, r: np.ndarray) -> np.ndarray:
        return self.basis.apply(theta, r)

    def _prediction(self, r, e_base, theta_base, wdf) -> Prediction:
        _, psi, g_psi = self._cache
        f_b = self.basis.apply(theta_base, r)
        e_tilde = e_base + self.model_loop.SP.apply(f_b)
        return Prediction(self.basis, self.model_loop.SP, r, e_tilde, f_b, self.weight, self.wf, wdf, psi, g_psi)

    def _predicted_error(self, r, e_base, theta_base, theta) -> np.ndarray | None:
        pred = self._prediction(r, e_base, theta_base, 0.0)
        try:
            e_hat = pred.residuals(theta)[0]
        except UnitCircleRootError:
            return None
        return e_hat if np.all(np.isfinite(e_hat)) else None

    def _solve_from(self, pred: Prediction, start: np.ndarray, theta_base: np.ndarray) -> tuple[np.ndarray, dict]:
        """Procedure 5 from ``start`` on the prediction of the base trial, polished by Levenberg-Marquardt
        when asked (``optimal``) or when it could not lower J below its value at the base."""
        # the best iterate is kept, so a Steiglitz-McBride step that first raises J may go on (it often
        # crosses from a local minimum of J into a better basin)
        rise = 1e3 if self.trust.adaptive else 1.1
        theta, record = sm_iterations(pred, start, self.max_iter, self.tol, self.prefilter, rise_factor=rise)
        stalled = record["predicted_cost"] >= (1 - 1e-9) * pred.cost(theta_base)
        if self.basis.is_rational and self.prefilter and (self.optimal or stalled):
            # Steiglitz-McBride is no descent method: polish (optimal) or, when it could not lower the
            # predicted cost at all, take a Levenberg-Marquardt step on J instead
            theta, lm = levenberg_marquardt(pred, theta)
            record.update(lm, fallback="levenberg-marquardt" if stalled else "")
            if stalled and self.trust.adaptive:
                # Procedure 5's fixed point is not a stationary point of J, so from the minimum of J that
                # Levenberg-Marquardt found the iteration moves on, often into a better basin: kept if lower
                again, rec = sm_iterations(pred, theta, self.max_iter, self.tol, self.prefilter, rise_factor=rise)
                if rec["predicted_cost"] < lm["predicted_cost"]:
                    theta, record = levenberg_marquardt(pred, again)[0], {**rec, "fallback": "sm after lm"}
        return theta, record

    def _worst_case(self, r, e_base, theta_base, theta, response: bool) -> float:
        """The robust cost (``nls.TrialTrustRegion.robust_cost``) of moving from the base to ``theta``, by the
        step's predicted response if ``response``, else by the largest gain of SP_hat."""
        try:
            df = self._feedforward(theta, r) - self._feedforward(theta_base, r)
        except UnitCircleRootError:
            return np.inf
        energy = float(np.sum(df * df)) / float(np.max(self.weight))
        return self._robust_cost(r, e_base, theta_base, theta, energy, response)[1]

    def _stalled(self, r, e_base, theta_base, theta) -> bool:
        """Whether the step from the base to theta predicts no gain beyond the noise tolerance."""
        J_b = self._measured_cost(e_base)
        return not J_b - self._predicted_error_cost(r, e_base, theta_base, theta) > self._tolerance(J_b, e_base.size)

    def _propose(self, r, e_base, theta_base, wdf):
        pred = self._prediction(r, e_base, theta_base, wdf)
        theta, record = self._solve_from(pred, theta_base, theta_base)
        if self.trust.adaptive and self.basis.is_rational and self.prefilter and np.any(theta_base != 0):
            # J of a rational theta has local minima, and iterations from the base stay in its basin. Once
            # per task (at the first update with a measured model error) the best denominators of a grid,
            # and while the trust region is as loose as the plain update (mu at most ``floor``; a tighter
            # W_df pulls the start back towards the base) a start from theta = 0 (B = 1: the first step is
            # the linear least squares of the numerator), are polished on J and kept if their worst case
            # under the model error measured so far is lower than that of the step from the base
            starts = [("zero", np.zeros_like(theta_base))] if self.trust.mu <= self.trust.floor else []
            # at a stall (the step from a new base predicts no gain beyond the noise) only another basin can
            # gain: the grid is searched again, and the starts are ranked by the worst case of their response
            stalled = self.search_when_stalled and self._stalled(r, e_base, theta_base, theta) \
                and not np.array_equal(theta_base, self._searched_at)
            if not self._searched or stalled:
                self._searched, self._searched_at = True, np.array(theta_base, dtype=float)
                starts += [("grid", t) for _, t in grid_candidates(pred, points=4)[:4]]
            response = self.response_bound and (stalled or not self.response_bound_at_stalls_only)
            best = self._worst_case(r, e_base, theta_base, theta, response)
            for label, start in starts:
                if label == "grid":
                    other, rec = levenberg_marquardt(pred, start)
                else:
                    other, rec = self._solve_from(pred, start, theta_base)
                worst = self._worst_case(r, e_base, theta_base, other, response)
                if worst < best:  # the record keeps the Procedure-5 iterations of the step from the base
                    theta, record, best = other, {**record, **rec, "start": label}, worst
        return theta, record

    def _update(self, r, e, y, theta_j, info):
        with single_threaded_blas():  # tall, thin least squares: threads only contend for the cores
            return self._tr_update(r, e, theta_j)


class ExtendedFIR(BasisILC):
    """Extended FIR (Bolder et al. IV-B): a rational basis learned with the B^-1 weight ignored, i.e.
    one linear least-squares problem in B(theta) e_hat per trial; options as ``BasisILC``.

    The default is the paper's fixed W_df (``trust_region="fixed"``): its equation-error step is no
    descent step for J, so the adaptive rule misjudges it. Measured with ``trust_region="adaptive"``:
    without the model-error floor (``robust=False``) it rises 3x (default stage, 10 % model error) and
    12.5x (non-collocated stage); with it the step is refused and the iteration stalls (1.6e3 x the
    oracle at 10 %).

    **A step predicted to rise is shortened** (``band_check``, as in LiftedILC): W_df stays the paper's,
    but each step is also predicted with the model error SP - SP_hat measured per frequency band on the
    task's steps (``_measured_model_cost``); where that exceeds the base's cost the step is halved along
    its line up to ``extra_narrowing`` times, else the base theta is applied again. Why: with the fixed
    W_df nothing but the agent's reject_factor (2, after the fact) stopped a rise; random stage 25 with
    a 10 % model drifted 4.4e3 -> 8.8e3 x the rational oracle by steps of 1.14-1.24x (floor 1e-12) and
    jumped 2.08x (1e-10). Measured since (32 random stages, floors 1e-12 / 1e-10): no rise > 1.2x on
    any run at 0, 2 and 10 %; at 10 % 195 of 640 updates were not taken and 8 shortened, and the median
    at trial 10 rose from 2.9e3 / 1.2e4 to 3.6e3 / 1.7e4 x the rational oracle (0 and 2 % unchanged)."""

    name = "extended FIR"
    band_check = True
    extra_narrowing = 6

    def __init__(self, basis: Rational, controller, Ts: float, model, **options):
        if not basis.is_rational:
            raise ValueError("ExtendedFIR needs a rational basis (numerator and denominator powers)")
        for name, value in (("optimal", False), ("prefilter", False)):
            if options.pop(name, value) != value:
                raise ValueError(f"ExtendedFIR is the update without the B^-1 weight and without a polish, so "
                                 f"{name}={value!r} is fixed; use BasisILC({name}=...) for the other update")
        options["prefilter"] = False
        options.setdefault("trust_region", "fixed")
        options.setdefault("robust", False)
        super().__init__(basis, controller, Ts, model, **options)


class LiftedILC(_TrialTrustRegionMixin, Agent):
    """Classical norm-optimal ILC without basis functions (Psi = I): theta is f itself.

    Each update solves min weight ||e_tilde - SP_hat f||^2 + wf ||f||^2 + W_df ||f - f_j||^2 over the whole
    signal with LSQR, where SP_hat and its adjoint are applied by filtering (forward and time-reversed),
    so no N x N matrix is formed; LSQR runs to its tolerance (``atol``, ``btol``; ``iter_lim`` is only
    a cap against a stall, default 20 N). Needs an env with ``basis=FreeSignal()``; learns one reference
    only.

    W_df adapts to the trials by the rule of ``BasisILC`` (``trust_region="adaptive"``: step back,
    loosen or tighten from the measured against the predicted cost, and the model-error floor, which is
    always on here), with two differences. The model-error floor is the largest error measured on the
    task, not that of the latest step: f has N free samples, so one step says little about the
    direction of the next (following the latest step let the non-collocated stage with a 10 % model
    rise 16x from one trial to the next). And the trust region starts at
    ``wdf`` = 0.01 weight max|SP_hat|^2 (None), ten times BasisILC's rational start, because f has N
    free samples instead of a few parameters and a step can put energy at every frequency, where the
    model is least accurate.

    **A step is also judged by the model error measured per frequency band.** In the frequency domain
    the update is E_new = E (W_df - Delta |SP_hat|^2) / (|SP_hat|^2 + W_df) with Delta = SP / SP_hat - 1:
    where the model's phase is wrong by more than 90 degrees (near a lightly damped mode a 2 % error in
    mass or stiffness can do that) the error grows at that frequency whatever W_df, slowly while other
    frequencies still dominate the cost. Near convergence the error is mostly there, the step goes
    there, and a bound with one relative error for every frequency (measured along earlier, broadband
    steps) lets it through: measured on random stages, one-trial rises of 4.7x (stage 28, 2 %), 1.7x
    (stage 19, 2 %), 1.55x and 1.47x (stages 15 and 25, 10 %) before the step back. Every measured step
    gives d = e_meas - e_hat = -(SP - SP_hat) df; in bands of ``error_band`` bins of the 2N-point DFT,
    where the step's predicted response is ten times the noise, the least-squares estimate H of
    SP - SP_hat is pooled over the task's steps (``_band_model``). A proposed step is predicted with
    it, e_hat - H df, plus what H leaves unexplained beyond the noise by the triangle inequality
    (``_measured_model_cost``); while that exceeds the base's cost the step is re-solved with mu x
    ``tighten``, up to ``extra_narrowing`` times. The bound by the largest gain keeps its former role
    (one narrowing to the model-error floor; a step it alone refuses is still applied). The estimate
    is a prediction, not a bound (the filtered transients cut at the trial's end and the width of a
    band make it approximate); on the four failed steps above it gave 1.3-2.1x their measured cost,
    above the base's each time (the max-gain bound: 0.05-0.9x), so they are shortened now.

    **At the noise floor the base is held** (``hold_at_floor``): where the base's cost is within the
    noise tolerance of its floor N q, no step can gain what one trial resolves, and a step fitted to the
    base's noise (LSQR, N free samples) only moves the noise-free cost (+-30 % from trial to trial on
    random stages 1 and 7 with a 2 % model at the floor 1e-10, up to 1.31x rises). The base theta is
    applied again, without a solve, and its trials are averaged (as BasisILC's repeats). Measured with
    both rules (32 random stages, floors 1e-12 / 1e-10): no rise > 1.2x on any run at 2 % and 10 %;
    exact model still below the rational oracle by trial 3 on 0.969 / 0.656 (every miss noise-bound),
    median at trial 10 0.0027 / 0.141 x the rational oracle (was 0.0031 / 0.179); docs/robustness.md,
    session 9.

    Without any trust region a 10 %-wrong model makes lifted ILC alternate
    between good and bad trials; with a fixed one (``trust_region="fixed"``) it converges slowly (665 x
    the rational oracle after 10 trials with an exact model).

    **LSQR at the plain update stops at the noise** (``discrepancy``, tau): where W_df = wf = 0 the
    update is the least-squares fit of e_tilde by SP_hat f with N free samples, an ill-posed problem
    (SP_hat is a square Toeplitz operator whose gain spans decades). At the true f the residual
    e_tilde - SP f is the measurement noise, of expected weighted energy N q (q: the noise variance per
    sample estimated from the first trial); iterates whose residual is below that only fit the noise.
    So LSQR stops at the first iterate with ||e_tilde - SP_hat f||^2 <= tau N q (Morozov's discrepancy
    principle; LSQR's iterations regularise by themselves, and the stop is its ``btol`` set to
    sqrt(tau N q) / ||e_tilde||). With W_df > 0 the problem is regularised by the trust region and LSQR
    runs to its tolerance as before. Measured (random stages, exact model, trial 10 / the rational
    oracle, tau = 1 against running to the tolerance): stage 0 at noise floors 1e-10 and 1e-12 of the
    feedback cost 3.74 and 0.029 (6.65 and 0.067), stage 1 at 1e-10 2.08 (4.27); the updates took 84-110
    LSQR iterations at 1e-10 where 18600 (the cap 20 N) were spent before, so a trial costs O(N) filterings
    again. Where W_df > 0 (2 % and 10 % models) nothing changes.

    Parameters
    ----------
    N : int
        Trial length (samples).
    controller, Ts, model, weight, wf, wdf, gain, reject_factor, trust_region : as in ``BasisILC``.
    iter_lim : int or None
        Cap on LSQR iterations (None: 20 N).
    atol, btol : float
        LSQR's stopping tolerances (relative residual of the normal equations and of the data).
    discrepancy : float
        tau of the stop at the noise at the plain update (>= 0; 0: LSQR to ``atol``, ``btol``).
    """

    name = "lifted ILC"

    def __init__(self, N: int, controller, Ts: float, model, weight: float | np.ndarray | None = None,
                 wf: float = 0.0, wdf: float | None = None, gain: float = 1.0, iter_lim: int | None = None,
                 reject_factor: float = 2.0, trust_region: str = "adaptive", atol: float = 1e-12, btol: float = 1e-12,
                 discrepancy: float = 1.0, *, we: float | np.ndarray | None = None):
        self.weight, self.wf, wdf = _check_weights(_legacy_weight(weight, we), wf, wdf)
        if iter_lim is not None and (isinstance(iter_lim, bool) or not float(iter_lim).is_integer() or iter_lim < 1):
            raise ValueError(f"iter_lim must be a positive integer or None, got {iter_lim!r}")
        for name, value in (("atol", atol), ("btol", btol)):
            if not (np.isfinite(value) and 0 < value < 1):
                raise ValueError(f"{name} must be in (0, 1), got {value!r}")
        if isinstance(discrepancy, bool) or not isinstance(discrepancy, (int, float, np.floating)) \
                or not (np.isfinite(discrepancy) and discrepancy >= 0):
            raise ValueError(f"discrepancy must be a number >= 0 (tau of the stop at the noise; 0: off), "
                             f"got {discrepancy!r}")
        self.discrepancy = float(discrepancy)
        self.trust_region = _check_trust_region(trust_region)
        self.controller = controller
        self.n_samples = int(N)  # lifted ILC's free signal has the trial length
        self.model_loop = _model_loop(model, controller, Ts)
        self._scale = _max_gain(self.model_loop.SP)
        scale = float(np.max(self.weight)) * self._scale**2
        start = 0.01 * scale if wdf is None else wdf
        self.trust = TrialTrustRegion(scale, start / scale, adaptive=trust_region == "adaptive", follow_latest=False)
        self.iter_lim = None if iter_lim is None else int(iter_lim)
        self.atol, self.btol = float(atol), float(btol)
        super().__init__(N, None, gain, reject_factor)

    @property
    def wdf(self) -> float:
        """The current weight on the change of f (N^-2 m^2)."""
        return self.trust.wdf

    @classmethod
    def for_env(cls, env, model, **options) -> LiftedILC:
        """A lifted ILC for an env built with ``basis=FreeSignal()``.

        Parameters
        ----------
        env : gymnasium.Env
            An env with ``basis=FreeSignal()`` (possibly wrapped).
        model : object
            The plant model the learner uses (not the env's plant).
        **options
            Keyword arguments of :class:`LiftedILC` (``weight`` defaults to the env's unless ``we`` is given).

        Returns
        -------
        LiftedILC
            The learner.

        Raises
        ------
        ValueError
            If the env's basis is not a FreeSignal.
        """
        u = env.unwrapped
        if not isinstance(u.basis, FreeSignal):
            raise ValueError("LiftedILC needs an env with basis=ratff_gym.FreeSignal() (theta is f itself)")
        if "we" not in options:
            options.setdefault("weight", u.weight)
        return cls(u.N, u.controller, u.Ts, model, **options)

    band_check = True
    extra_narrowing = 6
    hold_at_floor = True

    def _on_reset(self) -> None:
        self._tr_reset()

    def _on_new_task(self, r: np.ndarray) -> None:
        self._base, self._proposal, self._noise_var = None, None, None

    def _feedforward(self, theta: np.ndarray, r: np.ndarray) -> np.ndarray:
        return theta

    def _predicted_error(self, r, e_base, f_base, f) -> np.ndarray:
        return e_base - self.model_loop.SP.apply(f - f_base)

    def solve(self, e_tilde: np.ndarray, f_prev: np.ndarray, wdf: float) -> tuple[np.ndarray, dict]:
        """argmin_f weight ||e_tilde - SP_hat f||^2 + wf ||f||^2 + wdf ||f - f_prev||^2 by LSQR (filtering only);
        with wf = wdf = 0 and a noise estimate, stopped at the noise (``discrepancy``, see the class doc).

        Parameters
        ----------
        e_tilde : numpy.ndarray
            e_j + SP_hat f_j, shape (N,), m.
        f_prev : numpy.ndarray
            Feedforward of trial j, shape (N,), N.
        wdf : float
            Weight on the change of f, m^2/N^2.

        Returns
        -------
        tuple of (numpy.ndarray, dict)
            The new f, shape (N,), N, and a record with ``iterations`` and ``status`` of LSQR.
        """
        SP = self.model_loop.SP
        n = f_prev.size
        g = self._scale
        reg = self.wf + wdf
        sw = np.sqrt(self.weight)

        def matvec(x):  # x = g f: the operator has unit gain in its first block
            out = sw * SP.apply(x) / g
            return np.concatenate([out, np.sqrt(reg) * x / g]) if reg > 0 else out

        def rmatvec(v):
            out = SP.apply((sw * v[:n])[::-1])[::-1] / g
            return out + np.sqrt(reg) * v[n:] / g if reg > 0 else out

        m = 2 * n if reg > 0 else n
        op = LinearOperator((m, n), matvec=matvec, rmatvec=rmatvec, dtype=float)
        rhs = sw * e_tilde
        if reg > 0:
            rhs = np.concatenate([rhs, np.sqrt(reg) * (wdf / reg) * f_prev])
        limit = 20 * n if self.iter_lim is None else self.iter_lim
        btol = self.btol
        q = self._noise_var or 0.0
        if reg == 0 and self.discrepancy > 0 and q > 0:
            # the plain update fits the noise below ||residual||^2 = tau N q: stop there (discrepancy principle)
            norm = float(np.linalg.norm(rhs))
            if norm > 0:
                btol = max(btol, min(0.5, float(np.sqrt(self.discrepancy * n * q)) / norm))
        sol = lsqr(op, rhs, iter_lim=limit, atol=self.atol, btol=btol)
        status = {1: "converged (residual)", 2: "converged (least squares)", 7: "stopped: iter_lim"}
        return sol[0] / g, {"iterations": int(sol[2]), "status": status.get(int(sol[1]), f"lsqr stop {sol[1]}"),
                            "btol": btol}

    def _propose(self, r, e_base, f_base, wdf):
        e_tilde = e_base + self.model_loop.SP.apply(f_base)
        return self.solve(e_tilde, f_base, wdf)

    def _update(self, r, e, y, f_j, info):
        with single_threaded_blas():
            return self._tr_update(r, e, f_j)
