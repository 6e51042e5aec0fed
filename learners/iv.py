"""Instrumental-variable iterative feedforward tuning (Blanken et al. section V, Procedure 2).

Data only: the learner knows the feedback controller C_fb, the basis and what it measured (r, e, y);
never the plant. With C = C_fb + C_ff(theta_j), the relation C^-1 y_j = S P r (eq. 12) turns the
measurements into the model-free predicted error

    e_hat(theta) = e_tilde - C_ff(theta) w,    w = C^-1 y_j,   e_tilde = e_j + C_ff(theta_j) w,

linear in theta after multiplying by B(theta): B e_hat = e_tilde - [Psi_A w, -Psi_B e_tilde] theta.
Since w and e_tilde carry the measurement noise, plain least squares on these regressors is biased;
the instruments of eq. (14), built from r alone,

    Z = B_k^-1 [Psi_A w_k, -Psi_B C_ff(theta_k) w_k],   w_k = (C_fb + C_ff(theta_k))^-1 r,

are not (here prefiltered by B_k^-1 like the regressors, the refined-IV form). At theta = 0 the second
block vanishes (C_ff = 0): the first iteration then uses the regressors themselves (a least-squares
start) and the IV iterations take over from its theta.

Safeguard (beyond the papers; for every IV variant): from the second update of a task on, the next
theta is the candidate among the proposals (Procedure 2's estimate and, with ``optimal``, its polished
step) and their halved steps from the theta just applied whose estimated change of the cost, plus its
optimism and one standard deviation, is lowest, or that theta when no such bound is below zero
(``step`` in the record: 1 = a full step, 0 = refused; ``accepted``: the proposal it lies on). Costs
that rounding cannot tell apart are equal, and an iteration that does not converge returns its best
early iterate, so a change of the filters at the level of rounding does not change the path
(``_checked_step``, ``_lowest_iterate``). Near the noise floor the IV estimate scatters around a fixed
point that is no minimiser, so without this a new estimate can be worse than the last. The cost estimate
keeps the measurement noise from favouring one candidate over another (see ``_checked_step``).

Near the noise floor the check may refuse every step after the first update: when the first estimate
already sits at IV's fixed point, later estimates only scatter around it. The averaging then shows in
``record["estimate"]`` (Procedure 2's theta before the safeguards) rather than in the applied theta.

Pre-actuation (``_within_lead_in``): stable inversion of B(theta) needs samples before the move; a
theta that needs more than the window has before the move has its slow anti-stable poles moved out and
its numerator refitted to the data, since the env would cut the tail and the trial's data would then
break eq. (12). With ``optimal``, the polish searches that set itself where its optimum does not fit
(a projected Levenberg-Marquardt, ``_polish``) rather than projecting the optimum afterwards.

Trial data (``TrialData``): w = C_j^-1 y_j needs y beyond the window where C_j has a time advance
(extrapolated) or zeros outside the unit circle (y taken at rest after the window). A trial whose w
changes by more than ``RELIABLE_TOL`` when y is continued along its final slope instead is unreliable
(a slow loop that has not settled, e.g. the Bolder stage); its w is replaced by the mean w of the
reliable trials of the window (noise-free, w = S P r whatever theta was applied) where that mean is the
nearer to the trial's w continued along the slope, i.e. where its noise is below the trial's own error
(``_remember``).

``optimal=True`` (beyond the papers): the IV fixed point satisfies Z^T e_hat = 0, which is a stationary
point of ||e||^2 only when Z is the gradient of e_hat, i.e. when w_k equals S P r: true only if the
basis contains the plant inverse. From the second trial of a task on, the optimal variant therefore
polishes the IV solution by Levenberg-Marquardt on

    ||e_tilde - C_ff(theta) w_prev||_W^2,

where w_prev is the mean of w = C^-1 y over the earlier trials of the task: an estimate of S P r that is
independent of the current trial's noise, so the current noise enters only additively (no
errors-in-variables bias), and that is exact without noise, so the minimiser is the minimiser of the
trial cost within the basis. The noise of w_prev still adds ||C_ff(theta) n_prev||^2, which depends on
theta and pulls the minimiser off the optimum; a second stage therefore minimises
the cross product <e_hat_j, e_hat_prev>_W of this trial's data and the earlier trials' data, whose noise
is independent: an unbiased estimate of the noise-free cost (``_polish``).
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TypeVar

import numpy as np

from ratff_gym.basis import Rational
from ratff_gym.filters import ZpkFilter, two_sided_apply, unit_circle_grid, zpk_power_response
from ratff_gym.inversion import NoncausalFilter, UnitCircleRootError, inverse
from ratff_gym.kernels import single_threaded_blas
from ratff_gym.lti import add_filters, zpk_of

from .agent import Agent
from .linalg import Anderson, SingularSystemError, scaled_iv, scaled_lstsq
from .nls import Prediction, cross_cost, cross_levenberg_marquardt, levenberg_marquardt

T = TypeVar("T")

#: Anderson acceleration starts once the plain IV iteration changes theta by less than this
#: (relative): early acceleration can jump to another fixed point.
ACCELERATE_BELOW = 1e-2

#: A trial costing more than this many times the feedback-only cost is treated as diverged (not learned
#: from): e.g. an unstable B^-1 applied forward by an env without stable inversion.
DIVERGED_RATIO = 1e6

#: A trial's w is unreliable when continuing y beyond the window along its final slope instead of at rest
#: changes w by more than this (relative).
RELIABLE_TOL = 1e-7

#: Largest relative size of B^-1's pre-actuation tail that may fall before the window's lead-in. Above it
#: the plant is already moving when the window starts and the trial's data break eq. (12); the default
#: stage's optimum leaves 2e-4 out, harmlessly.
PREACTUATION_TAIL = 1e-3

#: Thetas whose filters an IV learner keeps (an update visits a few dozen at most).
FILTER_CACHE_SIZE = 64

#: Signals whose Psi_A x an IV learner keeps (the data of the latest update: w, w_j, the earlier w).
NUMERATOR_CACHE_SIZE = 4

#: Relative error that rounding may leave in a filtered signal of the update (C_ff(theta) w, w = C^-1 y):
#: the filters' roots and gains are formed to about 1e-15, and poles near the unit circle amplify that;
#: 1e-12 leaves a factor of ~1000. Estimated costs closer than the resolution this gives them
#: (``_cost_resolution``) are equal: the choice between them goes by a fixed preference.
ROUNDING = 1e-12

#: The step check takes a candidate only where its estimated change of the cost (with its optimism) plus
#: this many of the estimate's standard deviations is below zero (``_checked_step``, ``step_change``).
#: Measured on random stages 0-135 at 1e-8 (before ``CONSISTENT``): 0.5 left rises above 1.2x in 9.6 % of
#: the runs (0.7 % at 1.0) for one run more within 2x of the oracle by trial 5 (0.551 against 0.544); at
#: 1e-10 0.7 % (0) for none.
STEP_MARGIN = 1.0

#: An earlier trial's estimate of a step's change (``step_change``) is used only where it agrees with the
#: latest trial's within this many standard deviations of their difference: beyond that the two differ by
#: more than noise (a trial whose pre-actuation was cut, or whose w depends on y beyond the window).
#: Measured: random stage 40 without noise, the earlier trials estimated a sixteenth of the polished step at
#: +6.3e4 oracle costs (true -319, the latest trial -180), and the learner stayed at 2.2e3x instead of 1.29x.
CONSISTENT = 3.0

#: The identity filter: the IV prediction needs no plant filter (w already is S P r).
IDENTITY = ZpkFilter(np.zeros(0), np.zeros(0), 1.0)


@dataclass(frozen=True)
class TrialData:
    """What one trial of a task gives the update."""

    w: np.ndarray  #: C_j^-1 y_j, the data-based estimate of S P r (eq. 12), m
    e_tilde: np.ndarray  #: e_j + C_ff(theta_j) w, the error without feedforward (eq. 10), m
    feedback_only: bool  #: theta_A was zero (no feedforward): its w carries C_fb^-1-amplified noise
    e: np.ndarray  #: the measured error e_j, m
    theta: np.ndarray  #: theta_j, the parameters applied
    reliable: bool  #: C_j^-1 y_j could be formed within the window (``IVFeedforward._reliable``)
    #: C_j^-1 y_j with y continued along its final slope beyond the window instead of at rest (m); None
    #: where w does not depend on y beyond the window
    w_sloped: np.ndarray | None = None


def _averaging_set(data: list[TrialData]) -> list[TrialData]:
    """The trials whose data are averaged: those with feedforward (a feedback-only trial's C_fb^-1 y is
    far noisier) once there are any, else the latest trial."""
    return [d for d in data if not d.feedback_only] or data[-1:]


class IVFeedforward(Agent):
    """Data-driven feedforward tuning with a polynomial or rational basis (no plant model).

    basis: the env's bound basis; controller: C_fb (discrete python-control system at Ts); optimal:
    see the module doc; method: "iv" (instruments of eq. 14) or "ls" (plain least squares, biased under
    noise: for comparison); max_iter/tol: inner iterations and their relative tolerance on theta;
    weight: W of ||e||_W^2 (scalar or per-sample vector); average: number of recent trials of the task
    whose data are averaged (see below). gain and reject_factor: see ``Agent``.

    Data averaging: without noise w = C^-1 y = S P r and e_tilde = S r do not depend on the theta of
    the trial, so the learner averages them over the last ``average`` trials of the task (leaving out
    feedback-only trials, whose C_fb^-1 y is far noisier, once others exist). The instruments stay
    noise-free, so the estimate stays consistent while its variance falls with the number of trials.
    """

    name = "IV"

    def __init__(self, basis: Rational, controller, Ts: float, optimal: bool = False, method: str = "iv",
                 max_iter: int = 40, tol: float = 1e-5, weight: float | np.ndarray = 1.0,
                 theta0: np.ndarray | None = None, gain: float = 1.0, reject_factor: float = 2.0,
                 average: int = 10):
        if method not in ("iv", "ls"):
            raise ValueError(f"method must be 'iv' or 'ls', got {method!r}")
        if not isinstance(basis, Rational):
            raise ValueError("IVFeedforward needs a Polynomial or Rational basis")
        self.basis = basis.bind(Ts)
        self.Ts = float(Ts)
        self.controller = controller  # the known feedback controller (python-control), as the env has it
        self.controller_filter = zpk_of(controller, name="controller")
        self.optimal, self.method = bool(optimal), method
        if isinstance(max_iter, bool) or not isinstance(max_iter, int | np.integer) or max_iter < 1:
            raise ValueError(f"max_iter must be a positive integer number of inner iterations, got {max_iter!r}")
        if not (isinstance(tol, int | float | np.floating) and np.isfinite(tol) and tol > 0):
            raise ValueError(f"tol must be a positive finite relative tolerance, got {tol!r}")
        if not (isinstance(reject_factor, int | float | np.floating) and reject_factor >= 1):
            raise ValueError(f"reject_factor must be a number >= 1 (a trial may cost that many times the best "
                             f"before it is rejected), got {reject_factor!r}")
        self.max_iter, self.tol = int(max_iter), float(tol)
        self.weight = weight
        self.name = ("IV-optimal" if optimal else ("LS" if method == "ls" else "IV")) + \
            (" rational" if self.basis.is_rational else " polynomial")
        if int(average) < 1:
            raise ValueError(f"average must be a positive number of trials, got {average}")
        self.average = int(average)
        super().__init__(self.basis.n_params, theta0, gain, reject_factor)

    @classmethod
    def for_env(cls, env, **options) -> IVFeedforward:
        """An IV learner reading only what an engineer knows: the controller, Ts, basis, weight.

        Parameters
        ----------
        env : gymnasium.Env
            The env (possibly wrapped); only its basis, controller, Ts and weight are read.
        **options
            Keyword arguments of :class:`IVFeedforward` (e.g. ``method``, ``max_iter``, ``tol``).

        Returns
        -------
        IVFeedforward
            The learner.
        """
        u = env.unwrapped
        learner = cls(u.basis, u.controller, u.Ts, weight=u.weight, **options)
        learner.n_samples = int(u.N)  # trials of another length are refused, also when fed by hand
        return learner

    def _on_reset(self) -> None:
        self._data: list[TrialData] = []
        self._good: tuple[float, np.ndarray] | None = None  # best trial that did not diverge
        self._causal_only = False  # an env without stable inversion: B(theta)^-1 must be stable

    def observe(self, obs: dict, reward: float, terminated: bool, truncated: bool, info: dict) -> None:
        """As ``Agent.observe``, except that a diverged trial is not learned from.

        A trial is diverged when ``info["diverged"]`` or its normalised cost exceeds ``DIVERGED_RATIO``:
        its e is the blow-up of the feedforward, not data. Its data are dropped, and the next theta is
        the best theta of a trial that did not diverge (feedback only if there is none). When the env
        applies B^-1 forward (``stable_inversion_used`` False while ``needs_stable_inversion``), later
        steps are shortened until B(theta)^-1 is stable (``_causal_step``).

        Parameters
        ----------
        obs : dict
            The trial's observation (``r``, ``e``, ``y`` in m).
        reward : float
            The env's reward.
        terminated, truncated : bool
            Episode flags.
        info : dict
            The trial's info (``cost`` in m^2, ``normalized_cost``, ``diverged``, ``theta``, inversion flags).
        """
        if info.get("needs_stable_inversion") and not info.get("stable_inversion_used", True):
            self._causal_only = True
        if not _diverged(info):
            cost = float(info["cost"]) if "cost" in info else float(np.sum(np.asarray(obs["e"]) ** 2))
            applied = np.asarray(info.get("theta", self.theta), dtype=float)
            if self._good is None or cost < self._good[0]:
                self._good = (cost, applied.copy())
            super().observe(obs, reward, terminated, truncated, info)
            return
        start = time.perf_counter()
        self.theta = self._good[1].copy() if self._good is not None else np.zeros(self.n_params)
        self.last_update = {"rejected": True, "status": "diverged trial: data ignored, back to the best "
                            "trial that did not diverge", "gain": self.gain,
                            "update_s": time.perf_counter() - start}

    def _on_new_task(self, r: np.ndarray) -> None:
        self._data = []

    # ------------------------------------------------------------------ filters from what is known
    def _filters_at(self, theta: np.ndarray) -> dict:
        """The filters already built at this theta (C, C^-1, the prefilter), kept for the update that
        asks for them again: an update visits each theta several times (iteration, step check, the
        next trial's data), and building C = C_fb + C_ff(theta) and its sections dominates small N."""
        key = np.asarray(theta, dtype=float).tobytes()
        cache = self.__dict__.setdefault("_theta_filters", {})
        if key not in cache:
            while len(cache) >= FILTER_CACHE_SIZE:
                cache.pop(next(k for k in cache if k != "scratch"))
            cache[key] = {}
        return cache[key]

    def _update_scratch(self) -> dict:
        """Arrays one update reuses (Psi_A of its data, the rows X of ``procedure_2``), kept beside the
        filters of its thetas (the str keys never equal a theta's bytes) and dropped with them."""
        return self.__dict__.setdefault("_theta_filters", {}).setdefault("scratch", {})

    def controller_sum(self, theta: np.ndarray) -> ZpkFilter:
        """C = C_fb + C_ff(theta) as an accurate zpk filter (built once per theta).

        Parameters
        ----------
        theta : numpy.ndarray
            Feedforward parameters, shape (n_params,), in the basis' physical units.

        Returns
        -------
        ZpkFilter
            C_fb + C_ff(theta), from error (m) to force (N).
        """
        filters = self._filters_at(theta)
        if "C" not in filters:
            filters["C"] = add_filters(self.controller_filter, self.basis.zpk(theta), self.Ts)
        return filters["C"]

    def controller_inverse(self, theta: np.ndarray) -> NoncausalFilter:
        """(C_fb + C_ff(theta))^-1 as a two-sided filter (built once per theta).

        Parameters
        ----------
        theta : numpy.ndarray
            Feedforward parameters, shape (n_params,), in the basis' physical units.

        Returns
        -------
        NoncausalFilter
            (C_fb + C_ff(theta))^-1, from force (N) to m.
        """
        filters = self._filters_at(theta)
        if "C_inv" not in filters:
            filters["C_inv"] = inverse(self.controller_sum(theta))
        return filters["C_inv"]

    def measured_sp_r(self, theta_j: np.ndarray, y: np.ndarray) -> np.ndarray:
        """w = (C_fb + C_ff(theta_j))^-1 y_j, the data-based estimate of S P r (eq. 12).

        The inverse of a strictly proper C (C_fb alone, in the feedback-only trial) needs y one or more
        samples beyond the window: they are extrapolated by a quadratic through the last three samples
        instead of held (held, the error of the last sample, amplified by xi^5, dominated the first
        update's prediction on a slow loop whose y has not settled at the end of the window).

        Parameters
        ----------
        theta_j : numpy.ndarray
            The parameters applied in trial j, shape (n_params,).
        y : numpy.ndarray
            Measured output of trial j, shape (N,), m.

        Returns
        -------
        numpy.ndarray
            w, shape (N,), m^2/N (S P r: P in m/N times r in m).
        """
        C_inv = self.controller_inverse(theta_j)  # a filter on any length (the window plus pad)
        pad = max(-C_inv.delay, 0)
        if pad == 0 or y.size < 3:
            return _two_sided(C_inv, y)
        k = np.arange(1, pad + 1)
        y2, y1, y0 = y[-3], y[-2], y[-1]
        tail = y0 + k * (y0 - y1) + 0.5 * k * (k + 1) * (y0 - 2 * y1 + y2)
        return _two_sided(C_inv, np.concatenate([y, tail]))[: y.size]

    def prefilter(self, theta: np.ndarray) -> NoncausalFilter:
        """B(theta)^-1 C_fb C(theta)^-1 (``_prefilter``), built once per theta.

        Parameters
        ----------
        theta : numpy.ndarray
            Feedforward parameters, shape (n_params,), in the basis' physical units.

        Returns
        -------
        NoncausalFilter
            The prefilter (dimensionless).
        """
        filters = self._filters_at(theta)
        if "prefilter" not in filters:
            filters["prefilter"] = self._prefilter(self.controller_sum(theta), theta)
        return filters["prefilter"]

    def _prefilter(self, C: ZpkFilter, theta: np.ndarray) -> NoncausalFilter:
        """B(theta)^-1 C_fb C^-1 with C = C_fb + C_ff(theta), roots shared by the factors cancelled.

        B^-1 is the frozen weight of the Steiglitz-McBride iteration (eq. 11); C_fb C^-1 whitens the
        equation error, whose noise is (C / C_j) S v for data taken at theta_j: without it the first
        update from feedback-only data (C_j = C_fb) amplifies the measurement noise by |C_ff / C_fb|
        (about 500 at Nyquist on the wafer stage). Using it in every trial keeps the weighting of the
        fixed point the same from trial to trial."""
        Cfb = self.controller_filter
        gain = Cfb.gain / C.gain
        den = Cfb.poles
        if self.basis.is_rational:
            inv_b = self.basis.inverse_denominator(theta)
            den, gain = np.concatenate([den, inv_b.poles]), gain * inv_b.gain
        zeros, poles = _cancel_common(np.concatenate([Cfb.zeros, C.poles]), den)
        return NoncausalFilter(zeros, np.concatenate([poles, C.zeros]), gain, Cfb.delay - C.delay)

    def _feedforward(self, theta: np.ndarray, x: np.ndarray) -> np.ndarray:
        """C_ff(theta) x = ``basis.apply(theta, x)`` (the same numbers): Psi_A x kept for the signals the
        update filters at many thetas (w, the data), B(theta)^-1 applied by ``_two_sided``."""
        b = self.basis
        ta, _ = b.split(theta)
        cache = self._update_scratch().setdefault("numerator_columns", {})
        entry = cache.get(id(x))
        if entry is None or entry[0] is not x:  # the entry holds x, so its id names no other array
            while len(cache) >= NUMERATOR_CACHE_SIZE:
                cache.pop(next(iter(cache)))
            entry = cache[id(x)] = (x, b.numerator_regressors(x))
        numerator = entry[1] @ ta
        return _two_sided(b.inverse_denominator(theta), numerator) if b.n_b else numerator

    def _weighted(self, M: np.ndarray) -> np.ndarray:
        """M (rows of samples) times sqrt(W); M itself for the unit weight (the same numbers, no copy)."""
        sw = np.sqrt(np.asarray(self.weight, dtype=float))
        if sw.ndim == 0 and sw == 1.0:
            return M
        return M * (sw[:, None] if sw.ndim and M.ndim == 2 else sw)

    # ------------------------------------------------------------------ the update
    def _update(self, r, e, y, theta_j, info):
        """theta^{j+1} from the trial at theta^j: the data of the trial (eq. 10, 12), Procedure 2 on the
        averaged data, then the safeguards (each its own method)."""
        self._theta_filters = {}  # filters of earlier updates' thetas are not reused (see _filters_at)
        trial = self._trial_data(e, y, theta_j)
        data = self._remember(trial)
        used = _averaging_set(data)
        w, e_tilde = self._mean_data(used)
        theta, record = self.procedure_2(r, theta_j, w, e_tilde)
        with_feedforward = [d for d in data if not d.feedback_only]
        record.update(averaged_trials=len(used), estimate=theta.copy(),  # Procedure 2's theta
                      unreliable_w=sum(not d.reliable for d in data))
        proposals = {"estimate": theta}
        lead_in = _lead_in(r, info)
        if self.optimal and len(with_feedforward) >= 2 and not trial.feedback_only:
            proposals = {"polished": self._polished_step(theta, theta_j, data, record, lead_in), **proposals}
        projected = {key: self._within_lead_in(p, w, e_tilde, lead_in) for key, p in proposals.items()}
        record["preactuation_projected"] = next(iter(projected.values()))[1]
        proposals = {key: p for key, (p, _) in projected.items()}
        if with_feedforward and not trial.feedback_only:
            theta, record["step"], record["accepted"] = self._checked_step(theta_j, proposals, data)
        else:
            theta = next(iter(proposals.values()))
        if self._causal_only:
            theta, record["causal_step"] = self._causal_step(theta_j, theta)
        return theta, record

    def procedure_2(self, r, theta_j, w, e_tilde, every_prediction: bool = False) -> tuple[np.ndarray, dict]:
        """Blanken et al. Procedure 2: the IV iteration theta_<k> -> theta_<k+1> for task j + 1.

        Initialise theta_<0> = theta^j; then repeat
          1) / 3) construct the instruments Z(theta_<k>) (eq. 14) and the regressors Phi_IV(theta_<k>)
             (eq. 11, prefiltered by B(theta_<k>)^-1 and, beyond the paper, by C_fb C^-1);
          2) theta_<k+1> solves Z^T W (B^-1 e_tilde - Phi_IV theta) = 0 (update law 9);
        until the relative change of theta is below ``tol`` (or ``max_iter``). At theta = 0 the
        denominator instruments vanish: that iteration is a least-squares step (``ls_start``).
        Safeguards: Anderson acceleration once the plain iteration has slowed down (reset if it leaves
        the invertible set), a stop at the first iterate whose predicted cost is not finite (B(theta)
        not invertible, or an overflow), and a fall back to the last iterate at which C_fb + C_ff could
        be formed. The predicted cost costs a pass of B(theta)^-1 over the data: per iterate only
        invertibility is tested, the cost of the returned theta is evaluated once, and only where that
        is not finite (an overflow on the way) is the iteration rerun with every iterate's cost tested
        (``every_prediction``): a fifth less work at N = 1e5, and the result of testing every iterate
        unless an iterate overflows and a later one recovers.

        Parameters
        ----------
        r : numpy.ndarray
            Reference of the task, shape (N,), m.
        theta_j : numpy.ndarray
            Parameters of trial j, shape (n_params,); the first iterate.
        w : numpy.ndarray
            Data-based S P r of trial j (:meth:`measured_sp_r`), shape (N,), m^2/N.
        e_tilde : numpy.ndarray
            e_j + C_ff(theta_j) w, shape (N,), m.
        every_prediction : bool, optional
            Evaluate the predicted cost of every iterate (the stop test above), not only invertibility.

        Returns
        -------
        tuple of (numpy.ndarray, dict)
            The new theta and a record with ``iterations``, ``status``, ``predicted_cost`` (m^2), ``ls_start`` and
            ``instruments``.
        """
        b = self.basis
        X = np.concatenate([b.numerator_regressors(w).T, -b.denominator_regressors(e_tilde).T, e_tilde[None]])
        theta_k = theta_j.copy()  # theta_<0>^{j+1} = theta^j
        result = theta_k.copy()
        status, ls_start, k, accel, formable = "max_iter", False, 0, None, theta_j.copy()
        visited: list[np.ndarray] = []  # the iterates theta_<1>, theta_<2>, ...
        for k in range(1, self.max_iter + 1):  # noqa: B007 (k is reported after the loop)
            try:  # steps 1) - 2)
                theta_next, used_iv = self._iteration(theta_k, r, X)
            except UnitCircleRootError:
                status = "stopped: B(theta) has a root on the unit circle"
                break
            except (ValueError, np.linalg.LinAlgError) as exc:
                status = f"stopped: {exc}"
                break
            formable = theta_k.copy()  # C_fb + C_ff(theta_<k>) could be formed and inverted
            ls_start = ls_start or (self.method == "iv" and not used_iv)
            if not np.all(np.isfinite(theta_next)) or not (
                    np.isfinite(self.predicted_cost(theta_next, w, e_tilde)) if every_prediction
                    else _invertible(self.basis, theta_next)):
                status = "stopped: the step gave a non-finite prediction"
                break
            change = _relative_change(theta_k, theta_next)
            result = theta_next.copy()
            visited.append(result)
            if change < self.tol and (used_iv or self.method == "ls"):  # the convergence condition
                status = "converged"
                break
            theta_k, accel = self._accelerated(theta_k, theta_next, used_iv, change, accel)  # step 3)
        if status == "max_iter" and visited:  # no fixed point reached: the iterate the data rank first
            result = self._lowest_iterate(visited, theta_j, w, e_tilde)
        if not self._formable(result):  # the last step left the set where C_fb + C_ff can be formed
            result = formable
        result_J = self.predicted_cost(result, w, e_tilde)
        if not every_prediction and visited and not np.isfinite(result_J):  # an overflow on the way?
            return self.procedure_2(r, theta_j, w, e_tilde, every_prediction=True)
        return result, {"iterations": k, "status": status, "predicted_cost": result_J, "ls_start": ls_start,
                        "instruments": "regressors (ls)" if self.method == "ls" else "eq. 14"}

    def _lowest_iterate(self, visited: list[np.ndarray], theta_j, w, e_tilde) -> np.ndarray:
        """Safeguard for an iteration that reached ``max_iter`` without converging: the first of the
        iterates whose whitened predicted cost (``whitened_cost`` with C_j = C_fb + C_ff(theta_j)) is
        lowest to the cost's resolution (``_cost_resolution``).

        Such an iteration can wander chaotically (measured: random stage 18 without noise, the first
        update's iterates alternating between 2 and 5 oracle costs for 40 iterations), so its last
        iterate is decided by rounding: filters equal to 1e-15 gave a first update at 2.1 or 2.6
        oracle costs and trial 5 at 1.00 or 1.97. The early iterates agree however the filters round and
        the lowest cost among them does not move with rounding, and the earliest of near-equal costs
        is taken. The whitened cost is the ranking: its noise term is the trial's noise itself whatever
        theta, where the plain predicted cost of feedback-only data carries the noise
        amplified by |C(theta) / C_fb| and would favour iterates with little feedforward at high
        frequencies."""
        C_j = self.controller_sum(theta_j)
        scored = [(theta, J) for theta in visited if np.isfinite(J := self.whitened_cost(theta, C_j, w, e_tilde))]
        if not scored:
            return visited[-1]
        return _first_lowest(scored, _cost_resolution(e_tilde, self.weight, self.tol))[0]

    def _accelerated(self, theta_k, theta_next, used_iv: bool, change: float, accel: Anderson | None):
        """Safeguard/speed-up: the next iterate, Anderson-accelerated once the plain IV iteration changes
        theta by less than ACCELERATE_BELOW (earlier, acceleration can jump to another fixed point)."""
        if not used_iv or (accel is None and change > ACCELERATE_BELOW):
            return theta_next, accel
        accel = accel or Anderson(np.abs(theta_next))
        theta = accel.step(theta_k, theta_next)
        if self.basis.is_rational and not _invertible(self.basis, theta):
            accel.reset()
            theta = theta_next
        return theta, accel

    # ------------------------------------------------------------------ the data of the trials
    def _trial_data(self, e, y, theta_j) -> TrialData:
        """This trial's w = C_j^-1 y (eq. 12) and e_tilde = e + C_ff(theta_j) w (eq. 10)."""
        w = self.measured_sp_r(theta_j, y)
        sloped = self._sloped_w(theta_j, y)
        return TrialData(w, e + self.basis.apply(theta_j, w), not np.any(self.basis.split(theta_j)[0]),
                         e, theta_j.copy(), self._reliable(theta_j, y, w, sloped), sloped)

    def _sloped_w(self, theta_j, y: np.ndarray) -> np.ndarray | None:
        """C_j^-1 y_j (m) with y continued beyond the window along its final slope instead of at rest;
        None when C_j^-1 needs no samples beyond the window (w does not depend on y's future)."""
        C_inv = self.controller_inverse(theta_j)
        if not C_inv.needs_stable_inversion:
            return None
        n_tail = min(C_inv.n_pre, 4 * y.size)
        slope = y[-1] - y[-2] if y.size > 1 else 0.0
        pad = max(-C_inv.delay, 0)
        return C_inv.apply(np.concatenate([y, y[-1] + slope * np.arange(1, n_tail + pad + 1)]))[: y.size]

    def _reliable(self, theta_j, y: np.ndarray, w: np.ndarray, sloped: np.ndarray | None = None) -> bool:
        """Whether w = C_j^-1 y_j does not depend on the unknown future of y beyond the window.

        C_j = C_fb + C_ff(theta_j) may have zeros outside the unit circle; their inverse runs backward
        from the end of the window, where y is taken at rest. On a slow loop y has not settled there
        (measured on the Bolder stage: a zero at |z| = 1.02, 1e-4 relative error in w, a 26x worse next
        trial). The check recomputes w with y continued along its final slope instead of held
        (``_sloped_w``; ``sloped`` if given): if the two differ by more than ``RELIABLE_TOL``
        (relative), w is unreliable."""
        sloped = self._sloped_w(theta_j, y) if sloped is None else sloped
        if sloped is None:
            return True
        scale = float(np.linalg.norm(w)) or 1.0
        return float(np.linalg.norm(sloped - w)) <= RELIABLE_TOL * scale

    def _remember(self, trial: TrialData) -> list[TrialData]:
        """Store the trial in the averaging window (the last ``average`` trials of the task) and return
        the window's data, with the w of unreliable trials replaced by the mean w of the reliable ones
        where that is the more accurate (without noise w = S P r for every theta, so any accurate w
        serves; e_tilde is re-formed with it so that it still carries the trial's own measured e).

        The replacement is not exact under noise: w_good carries the noise of the reliable trials (often
        only the feedback-only one, whose C_fb^-1 y is far noisier than C_j^-1 y). An unreliable trial's
        own w is off by its future error, of which w_sloped - w (``_sloped_w``) is the estimate; w_good is
        off from the truth by its noise, and so from w_sloped by that noise and the estimate's error.
        w_good replaces w only when it lies closer to w_sloped than w does, ||w_good - w_sloped|| <
        ||w - w_sloped||: without noise it then corrects the future error, and where its noise exceeds
        that error the trial keeps its own w. Replacing it anyway made every trial of the task share the
        noise of one w, amplified by C_ff(theta - theta_j) in the polish's squares and present in both
        factors of its cross cost: on random stage 57 at a floor of 1e-12 (future error 1.6e-6 of w, the
        feedback-only w's noise 2.6e-6) IV-optimal polynomial stayed at IV's fixed point, 8.56 oracle
        costs, where it reaches the oracle without noise."""
        self._data.append(trial)
        self._data = self._data[-self.average :]
        good = [d for d in self._data if d.reliable]
        good = [d for d in good if not d.feedback_only] or good
        if not good or all(d.reliable for d in self._data):
            return list(self._data)
        w_good = np.mean([d.w for d in good], axis=0)
        return [d if d.reliable or not self._corrects(w_good, d) else
                replace(d, w=w_good, e_tilde=d.e + self.basis.apply(d.theta, w_good)) for d in self._data]

    @staticmethod
    def _corrects(w_good: np.ndarray, trial: TrialData) -> bool:
        """Whether w_good is nearer than the trial's own w to its w_sloped (``_remember``); True
        without w_sloped."""
        if trial.w_sloped is None:
            return True
        return float(np.linalg.norm(w_good - trial.w_sloped)) < float(np.linalg.norm(trial.w - trial.w_sloped))

    def _polished_step(self, theta_iv, theta_j, data: list[TrialData], record: dict,
                       lead_in: int | None = None) -> np.ndarray:
        """``optimal``: the IV solution polished by ``_polish``, kept if C_fb + C_ff can be formed there;
        else the longest of the steps theta_j + 2^-i (polished - theta_j), i = 1 .. 4, at which it can (the
        next update needs C^-1 at the theta applied), else the IV solution. The minimiser can lie where the
        sum's roots cannot be formed accurately while the way to it can: on random stage 138 without noise
        every polish reached the oracle's cost at such a theta, and returning the IV solution kept the
        learner at IV's fixed point (6.8 oracle costs); the half steps reach 1.10 by trial 5."""
        polished, lm = self._polish(theta_iv, theta_j, data, lead_in)
        if self._formable(polished):
            record.update(lm)
            return polished
        for i in range(1, 5):
            theta = theta_j + 0.5**i * (polished - theta_j)
            if self._formable(theta):
                record.update(lm, lm_status=f"shortened to 2^-{i}: C_fb + C_ff cannot be formed at the LM result")
                return theta
        record["lm_status"] = "refused: C_fb + C_ff cannot be formed at the LM result"
        return theta_iv

    def _within_lead_in(self, theta, w, e_tilde, lead_in: int | None) -> tuple[np.ndarray, bool]:
        """Safeguard: theta with a pre-actuation that fits in the ``lead_in`` samples before the move;
        returns (theta, whether it was changed).

        Stable inversion of B(theta) needs pre-actuation; where it needs more samples than the window
        has before the move, the env cuts it, and the trial then breaks eq. (12): C^-1 y differs from
        S P r by the response to the cut tail, so every later prediction from its data is off (a pole
        of B^-1 at |z| = 1.0001 needs ~2e5 samples). Such a theta (more than ``PREACTUATION_TAIL`` of
        the tail before the lead-in) is replaced by the nearest one that fits: each anti-stable pole of
        B^-1 too close to the circle is moved radially out to the smallest modulus whose tail decays to
        ``PREACTUATION_TAIL`` within ``lead_in`` samples, and the
        numerator is then refitted to the data for that denominator (the cost is linear in theta_A;
        weighted least squares on e_tilde - B^-1 Psi_A w)."""
        if not self.basis.is_rational or lead_in is None or not _invertible(self.basis, theta):
            return theta, False
        projected = self._lead_in_projection(theta, w, e_tilde, lead_in)
        if projected is None or projected is theta:
            return theta, False
        return projected, True

    def _fits_lead_in(self, theta, lead_in: int) -> bool:
        """Whether B(theta) can be inverted and its inverse leaves at most ``PREACTUATION_TAIL`` of its
        tail before the ``lead_in`` samples (the set ``_lead_in_projection`` maps into)."""
        inv_b = _formed(lambda: self.basis.inverse_denominator(theta))
        return inv_b is not None and _cut_tail(inv_b.poles, lead_in) <= PREACTUATION_TAIL

    def _lead_in_projection(self, theta, w, e_tilde, lead_in: int, mirror: bool = False) -> np.ndarray | None:
        """The projection of ``_within_lead_in``: theta itself (the same array) where B(theta)^-1 leaves at
        most ``PREACTUATION_TAIL`` of its tail before the ``lead_in`` samples, else its slow anti-stable
        poles moved radially out to the modulus whose tail fits (``mirror``: reflected into the unit
        circle, p -> 1 / conj(p), which keeps |B^-1| on the circle up to a gain) and the numerator
        refitted to (w, e_tilde); None where B(theta) cannot be inverted or that denominator is outside
        the basis."""
        b = self.basis
        inv_b = _formed(lambda: b.inverse_denominator(theta))
        if inv_b is None:
            return None
        if self._fits_lead_in(theta, lead_in):
            return theta
        radius = (1.0 / PREACTUATION_TAIL) ** (1.0 / max(lead_in, 1)) * (1 + 1e-9)
        poles = inv_b.poles
        slow = (np.abs(poles) > 1) & (np.abs(poles) < radius)
        poles = np.where(slow, 1.0 / np.conj(poles) if mirror else poles / np.abs(poles) * radius, poles)
        theta_b = _denominator_of_poles(b, poles)
        if theta_b is None:
            return None
        candidate = np.concatenate([np.zeros(b.n_a), theta_b])
        inv_c = _formed(lambda: b.inverse_denominator(candidate))
        if inv_c is None or _cut_tail(inv_c.poles, lead_in) > PREACTUATION_TAIL:
            return None
        cols = inv_c.apply(b.numerator_regressors(w).T).T
        theta_a = scaled_lstsq(self._weighted(cols), self._weighted(e_tilde))
        return np.concatenate([theta_a, theta_b])

    def _causal_step(self, theta_j, theta_new, halvings: int = 8) -> tuple[np.ndarray, float]:
        """Safeguard for an env that applies B^-1 forward: the step theta_j -> theta_new, halved until
        B(theta)^-1 is stable (no root outside the unit circle), or no step."""
        alpha = 1.0
        for _ in range(halvings + 1):
            candidate = theta_j + alpha * (theta_new - theta_j)
            roots = _formed(lambda c=candidate: self.basis.denominator_info(c))
            if roots is not None and not roots.needs_stable_inversion:
                return candidate, alpha
            alpha *= 0.5
        return theta_j.copy(), 0.0

    def _checked_step(self, theta_j, proposals: dict[str, np.ndarray], data: list[TrialData],
                      halvings: int = 4) -> tuple[np.ndarray, float, str | None]:
        """Safeguard: among the proposals and their halved steps, the candidate whose estimated change of
        the cost from theta_j is lowest by its upper bound (the change plus ``STEP_MARGIN`` of its standard
        deviations, ``step_change``), if that bound is below zero; else no step. Returns (theta, step length
        in [0, 1], the key of the proposal it lies on, None for no step).

        The candidates are theta_j + 2^-i (p - theta_j), i = 0 .. ``halvings``, for every proposal p: the
        polished step of ``optimal`` (``_polished_step``) and Procedure 2's estimate (both after
        ``_within_lead_in``). The estimate is a candidate also when a polished step exists: near the noise
        floor the polish (fitted to averaged data whose own noise pulls its minimiser off) can land far
        above the estimate (measured: stage 13 of the random family at a floor of 1e-8, polished steps at
        14 to 31 oracle costs beside estimates at 3.2 to 4.4). Taking the lowest of the estimated
        costs, rather than the longest step that does not rise, lets the rule choose between proposals.

        The bound, not the estimate itself, ranks the candidates where the task has an earlier trial
        (measured on the 200 random stages at floors 1e-10 and 1e-8, docs/robustness.md): taking the
        lowest estimate chose candidates whose estimate lay below theta_j's only within its own scatter,
        and 4.5 % / 22.5 % of the runs rose more than 1.2x between trials (stage 146 at 1e-8: 1.01 then
        20.3 oracle costs, an estimate candidate estimated at -4.5 for a true 20.3, its |C(theta) / C_j|^2
        a peak of 3.8e3 at one frequency). Two things make the bound sharper than the margin on the
        latest trial's cost tried in session 6: the change is estimated from every trial with
        feedforward, weighted by its scatter (each trial's noise enters both costs it compares, so the
        scatter falls with the step, and the trials' noises are independent), and a proposal fitted to
        the trials' noise is judged with its optimism (``step_change``): Procedure 2's estimate fits the
        averaged data of all of them, the polish the latest trial's e_tilde, so the polished step is
        judged on the earlier trials (those whose estimate agrees with the latest trial's).

        Rounding does not choose (a change of the filters equal to 1e-15 must not change the path):

        - a proposal within Procedure 2's tolerance of theta_j (relative change below ``tol``, its
          convergence test) is theta_j: the iteration resolves its fixed point only to that, and such a
          "step" went one way or the other with a 1e-13 change of the measured error;
        - estimated costs within their resolution (``_cost_resolution``: rounding, and the tolerance of
          Procedure 2) of the lowest are equal, and the first of them in the order of preference is
          taken: the polished step before the estimate, and the longer step first;
        - a step is taken only if its estimated cost is below that of theta_j by more than the resolution
          (measured: random stages 1 and 3 without noise, a converged estimate 1e-6 of the cost below or
          above theta_j's depending on a 1e-13 change of the measured error).

        The IV fixed point is not a minimiser of the cost (module doc): near the noise floor the estimate
        scatters around it, and a new estimate can be worse than the theta just applied. The predicted
        error of the data of a trial at theta_j is the noise-free error plus -(C(theta)/C_j) S v_j, noise
        whose energy depends on theta: ranking candidates by ||e_hat||^2 would favour the theta that
        amplifies the measured noise least. The costs compared are therefore

        - with an earlier trial of the task (``_reference_trial``, feedback only if there is no other):
          the change of the trials' squared predicted errors less their expected noise energies
          (``step_change``; for the latest trial that of ``latest_trial_cost``), unbiased but for the
          proposals' fit to the noise, with a scatter that vanishes as theta approaches theta_j (the same
          noise realisation enters both costs compared); a candidate where ``latest_trial_cost`` has no
          estimate is left out;
        - with only this trial (a task started from a given theta0): ||(C_j / C(theta)) e_hat(theta)||_W^2,
          whose noise term is -S v_j for every theta (it weights the noise-free error by
          |C_j / C(theta)|^2, which is 1 at theta_j and close to 1 for small steps; far from theta_j it
          is no estimate of the cost: on the stage above it gave 7.7e8 oracle costs for a true 898,
          where ``latest_trial_cost`` with the feedback-only trial gave the true cost to 1 %).

        Parameters
        ----------
        theta_j : numpy.ndarray
            Parameters of the latest trial, shape (n_params,).
        proposals : dict of str to numpy.ndarray
            The proposed next parameters by name (``"polished"``, ``"estimate"``), shape (n_params,) each.
        data : list of TrialData
            The task's stored trials, the latest (taken at theta_j) last.
        halvings : int
            How many times each step may be halved.

        Returns
        -------
        tuple of (numpy.ndarray, float, str or None)
            The accepted theta, its step length (0: theta_j kept) and its proposal's key.
        """
        candidates = []
        for key, p in proposals.items():
            if _relative_change(theta_j, p) < self.tol:  # theta_j to the tolerance Procedure 2 resolves
                continue
            for i in range(halvings + 1):
                theta = theta_j + 0.5**i * (p - theta_j)
                if not any(np.array_equal(theta, c) for _, _, c in candidates):
                    candidates.append((key, 0.5**i, theta))
        earlier = _reference_trial(data)
        n = valid = data[-1].e.size
        change = None
        if earlier is not None:
            used = [d.theta for d in data if not d.feedback_only]
            valid = n - self._unpredicted_end([theta_j, earlier.theta, *used, *(c for _, _, c in candidates)], n)
            cost = self.latest_trial_cost(theta_j, data[-1], earlier, valid)
            change_of = self.step_change(theta_j, data, earlier, valid)
            held = any(not d.feedback_only for d in data[:-1])  # trials to judge a polished step on
            change = lambda c: change_of(c[2], held_out=held and c[0] == "polished")  # noqa: E731
        else:
            w_j, e_tilde_j = data[-1].w, data[-1].e_tilde
            C_j = self.controller_sum(theta_j)
            cost = lambda theta: self.whitened_cost(theta, C_j, w_j, e_tilde_j)  # noqa: E731
        weight = np.broadcast_to(np.asarray(self.weight, dtype=float), (n,))[:valid]
        resolution = _cost_resolution(data[-1].e_tilde[:valid], weight, self.tol)
        J_j = cost(theta_j)
        scored = [(c, J) for c in candidates if np.isfinite(J := cost(c[2]))]
        if not scored:
            return theta_j.copy(), 0.0, None
        if change is not None:  # rank by the change's upper bound; theta_j's is 0
            scored = [(c, delta + c[1] * o + STEP_MARGIN * s) for c, _ in scored
                      if np.isfinite((ds := change(c))[0]) for delta, s, o in [ds]]
            if not scored:
                return theta_j.copy(), 0.0, None
            level = resolution(J_j)  # the changes are resolved as the costs they separate
            resolution, J_j = (lambda _: level), 0.0
        (key, step, theta), J = _first_lowest(scored, resolution)
        if not J < J_j - resolution(J_j):  # not lower than theta_j's beyond the resolution (nan: no step)
            return theta_j.copy(), 0.0, None
        return theta, step, key

    def _unpredicted_end(self, thetas: list[np.ndarray], n: int) -> int:
        """Samples at the end of a window of n that the data cannot predict for these thetas: B(theta)^-1
        runs backward from beyond the window, where w = S P r is not measured, so the last samples of
        C_ff(theta) w carry the unknown future of w until its anti-stable part has decayed to
        ``PREACTUATION_TAIL`` (the slowest such pole over the thetas); at most half the window."""
        if not self.basis.is_rational:
            return 0
        poles = [inv.poles for theta in thetas
                 if (inv := _formed(lambda t=theta: self.basis.inverse_denominator(t))) is not None]
        return min(_tail_samples(np.concatenate(poles) if poles else np.zeros(0), PREACTUATION_TAIL), n // 2)

    def latest_trial_cost(self, theta_j, latest: TrialData, earlier: TrialData,
                          valid: int | None = None) -> Callable[[np.ndarray], float]:
        """The cost estimate of ``_checked_step`` from the latest trial (taken at theta_j) and an earlier
        one (at theta_k): theta -> ||e_hat_j(theta)||_W^2 - nu(theta), inf where C(theta) cannot be formed.

        The latest trial's predicted error is e_hat_j(theta) = e_0(theta) - H(theta) n_j, with e_0 the
        noise-free error, n_j = S v_j the noise of the measured error and H(theta) = C(theta) / C_j
        (module doc), so E ||e_hat_j||^2 = ||e_0||^2 + nu(theta) with nu = n int |H|^2 Phi_n dw / 2pi over
        n samples of stationary noise of spectrum Phi_n (times the mean of W for a per-sample weight).
        Phi_n is not known (S contains the plant), but the two trials' predictions at theta_j differ by
        noise alone (e_0(theta_j) cancels),

            d = e_j - e_hat_k(theta_j) = -n_j + G n_k,   G = C_j / C_k,   E |D(w)|^2 = n Phi_n (1 + |G|^2),

        so nu(theta) = sum_f |H(w_f)|^2 Phi_f / M with Phi_f = |D_f|^2 / (n (1 + |G(w_f)|^2)) from an M-point
        DFT D of the n compared samples of d (M >= 2N, zero padded; Parseval: nu = ||d||^2 when H = 1 and G =
        0). d, H and G are real, so the terms of f and M - f are equal: the sum runs over f = 0 .. M/2 with
        the inner terms counted twice (half the points of H, a real FFT). d is Hann-tapered (its periodogram
        rescaled by n / sum taper^2): |G| spans decades where C_k differs much from C_j, and the untapered
        periodogram's leakage from those bands then dominates the others (measured: stage 1 of the random
        family at a floor of 1e-10, nu at theta_j 6.8 for a true 4.6 oracle costs; tapered 4.9, and nu(theta)
        - nu(theta_j) to 0.1 %). nu estimates the expected noise energy, not its realisation: the difference
        of the estimates at theta and theta_j scatters with (|H|^2 - 1) only, which is small for the steps the
        check compares. Unlike the cross product of averaged earlier trials, no older trial's C_k enters the
        theta-dependent part (where C_k differs much from C(theta), that cross product's noise swamps the
        cost: -1339x for a true 48x on the stage above). Neglected: the window's edges in nu (the response of
        H's slow roots to noise before the window).

        Only the first ``valid`` samples are compared (``_unpredicted_end``): B(theta)^-1 runs backward
        from beyond the window, where w is not measured, and there the prediction is off without any
        noise (same stage: 27x predicted for a true 1.26x, all of it in the last 10 % of the window).

        Where nu(theta) exceeds twice ||e_hat_j(theta)||_W^2, the estimate is no estimate: nu is the
        expected energy of the noise part of e_hat_j, whose realisation over N samples scatters by about
        sqrt(2 / N) of itself, so the whole of e_hat_j cannot hold half of it. Such a theta gets inf (as
        one that cannot be formed): measured on random stage 14 at a floor of 1e-8, the check took an
        eighth of a step estimated at -1.2e4 oracle costs (true 5.5e3) over steps estimated within +-20
        oracle costs of their true 1.9-4.4; at theta_j itself inf refuses every step (``_checked_step``).

        Parameters
        ----------
        theta_j : numpy.ndarray
            Parameters of the latest trial, shape (n_params,).
        latest : TrialData
            The latest trial's data (taken at theta_j).
        earlier : TrialData
            An earlier trial of the task (independent noise; feedback only if there is no other).
        valid : int, optional
            Compare only the first ``valid`` samples (``_unpredicted_end``); the whole window by default.

        Returns
        -------
        callable
            theta -> estimated noise-free cost, m^2 (weighted); inf where C(theta) cannot be formed or
            B(theta) inverted.
        """
        n = latest.e.size
        valid = n if valid is None else int(valid)
        C_j = self.controller_sum(theta_j)
        spectrum, z, zinv = self._noise_spectrum(theta_j, latest, earlier, valid)
        weight = np.broadcast_to(np.asarray(self.weight, dtype=float), (n,))[:valid]
        mean_weight = float(np.mean(weight))

        def cost(theta: np.ndarray) -> float:
            C = _formed(lambda: self.controller_sum(theta))
            if C is None or not _invertible(self.basis, theta):
                return np.inf
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                power = _ratio_power(C, C_j, z, zinv)
                nu = float(np.sum(np.multiply(power, spectrum, out=power)))
                e_hat = (latest.e_tilde - self._feedforward(theta, latest.w))[:valid]
                square = _weighted_square_sum(weight, e_hat)
                J = square - mean_weight * nu
            if J < -square:  # nu above twice the energy it is part of: no estimate at this theta
                return np.inf
            return J if np.isfinite(J) else np.inf

        return cost

    def _noise_spectrum(self, theta_j, latest: TrialData, earlier: TrialData,
                        valid: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(Phi_f, z, 1 / z) of ``latest_trial_cost``: the noise spectrum of the measured error from the
        two trials' predictions at theta_j (Hann-tapered one-pair periodogram over 1 + |C_j / C_k|^2),
        as n Phi(w_f) / M on the points f = 0 .. M/2 of an M-point grid (M >= 2N; inner points counted
        twice, for their mirrors), so that nu(theta) = sum_f |C(theta) / C_j|^2 Phi_f; and those points."""
        n = latest.e.size
        m = 1 << int(np.ceil(np.log2(2 * n)))
        half = m // 2 + 1  # the DFT's frequencies 0 .. pi: the rest mirror them (module doc of the sum)
        z, zinv = (g[:half] for g in unit_circle_grid(m))  # formed once per grid size
        C_j = self.controller_sum(theta_j)
        C_k = _formed(lambda: self.controller_sum(earlier.theta))
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            d = (latest.e - (earlier.e_tilde - self._feedforward(theta_j, earlier.w)))[:valid]
            gain = _ratio_power(C_j, C_k, z, zinv) if C_k is not None else np.full(half, np.inf)
            taper, taper_energy = _hann(valid)  # Hann: |G| spans decades
            periodogram = np.abs(np.fft.rfft(taper * d, m))
            np.square(periodogram, out=periodogram)
            np.multiply(periodogram, valid / taper_energy, out=periodogram)
            np.add(gain, 1.0, out=gain)
            spectrum = np.divide(periodogram, gain, out=periodogram)
            np.divide(spectrum, m, out=spectrum)  # Phi_n / M at the DFT frequencies
            spectrum[1 : m // 2] *= 2.0  # each inner frequency f stands for itself and its mirror m - f
        spectrum[~np.isfinite(spectrum)] = 0.0
        return spectrum, z, zinv

    def step_change(self, theta_j, data: list[TrialData], earlier: TrialData,
                    valid: int | None = None) -> Callable[..., tuple[float, float, float]]:
        """(theta, held_out=False) -> (delta, s, o): an estimate of the change of the noise-free cost
        from theta_j to theta, its standard deviation, and the optimism of a full step of a proposal
        fitted to these trials' noise, from the trials with feedforward of ``data`` (the latest, at
        theta_j, last; ``earlier`` gives the noise spectrum, as in ``latest_trial_cost``).

        Trial i (at theta_i, C_i = C_fb + C_ff(theta_i)) predicts e_hat_i(theta) = e_0(theta) - H_i n_i,
        H_i = C(theta) / C_i, so delta_i = ||e_hat_i(theta)||^2 - ||e_hat_i(theta_j)||^2 - (nu_i(theta) -
        nu_i(theta_j)), nu_i = sum_f |H_i|^2 Phi_f, is unbiased for the change of a theta chosen without
        n_i (for the latest trial it is the change of ``latest_trial_cost``). With g_i = e_hat_i(theta) -
        e_hat_i(theta_j) (both noise terms below vanish with the step):

        - the linear noise term 2 <H_i(theta_j) n_i, g_i> has variance 4 sum_f |G_i|^2 |H_i(theta_j)|^2
          Phi_f / n (G_i the DFT of g_i);
        - the quadratic one, sum_f (|H_i(theta)|^2 - |H_i(theta_j)|^2) (|N_f|^2 - Phi_f) with Phi_f itself
          one periodogram, 2 (M / n) sum_f ((|H_i(theta)|^2 - |H_i(theta_j)|^2) Phi_f)^2 (one independent
          frequency per M / n points of the grid). Where |H_i|^2 is a narrow peak (a slow pole of
          C(theta)) nu is carried by a few points and this term is large; the stationary nu is then no
          estimate either (measured: random stage 146 at 1e-8, a quarter step with |H|^2 up to 3.8e3 at
          one point, 112.8 Hz: nu 23 oracle costs for a realised 3.4).

        The trials' noises are independent: delta is the mean of the delta_i weighted by 1 / s_i^2 (a
        trial whose C_i lies far from C(theta) weighs little), s^2 = 1 / sum 1 / s_i^2, over the latest
        trial and the earlier ones whose delta_i (with its optimism) agrees with the latest's within
        ``CONSISTENT`` standard deviations of the difference: an earlier trial's data can be off by more
        than noise (cut pre-actuation, a w that depends on y beyond the window), which its s_i does not
        hold (measured: random stage 40 without noise, +6.3e4 oracle costs for a true -319; stage 112 at
        1e-12, -84 for a true +16, the latest trial +10.8).

        *Optimism.* A proposal fitted to the mean of these K trials (Procedure 2's estimate) follows their
        noise: its step holds a part P n_bar (P a projection of rank p = n_params, n_bar the mean noise),
        and each trial's linear term then has the mean -2 <n_i, P n_bar> = -2 p sigma_i^2 / K, sigma_i^2
        the variance of n_i along g_i (var_lin,i / (4 ||g_i||^2)); for a step alpha of it, alpha times
        that (the least-squares optimism of Mallows' C_p). o is the weighted mean of 2 p sigma_i^2 / K,
        which the caller scales by alpha (with ``held_out`` the polish, which fits the latest trial's
        e_tilde, is judged on the other trials that agree, with no optimism; on the latest alone, with its
        whole optimism, where none agrees). Measured without it (stages 0-59 at 1e-8): the standardised
        error of delta had a median of -0.14 and 7.7 % below -2 for the estimate's candidates, whose
        estimate fits the very data judged; the polish's, judged on the earlier trials, +0.13 and 2.5 %.

        Parameters
        ----------
        theta_j : numpy.ndarray
            Parameters of the latest trial, shape (n_params,).
        data : list of TrialData
            The task's stored trials, the latest last; feedback-only trials are left out (but a latest one).
        earlier : TrialData
            The earlier trial of ``latest_trial_cost`` (the noise spectrum).
        valid : int, optional
            Compare only the first ``valid`` samples (``_unpredicted_end``).

        Returns
        -------
        callable
            (theta, held_out=False) -> (delta, s, o), m^2 (weighted), with ``held_out`` a step fitted to the
            latest trial judged on the other trials where any agrees, else on it (the trials' set-up at
            theta_j is shared by both); (inf, 0, 0) where C(theta) cannot be formed or B(theta)
            inverted, or no trial gives an estimate.
        """
        latest = data[-1]
        n = latest.e.size
        valid = n if valid is None else int(valid)
        spectrum, z, zinv = self._noise_spectrum(theta_j, latest, earlier, valid)
        m = 2 * (spectrum.size - 1)
        weight = np.broadcast_to(np.asarray(self.weight, dtype=float), (n,))[:valid]
        mean_weight = float(np.mean(weight))
        C_j = self.controller_sum(theta_j)
        n_params = float(self.basis.n_params)
        trials = []  # (trial, C_i, |C_j / C_i|^2, e_hat_i(theta_j), ||e_hat_i(theta_j)||^2)
        fitted = [d for d in data if not d.feedback_only] or [latest]  # the trials Procedure 2 averages
        for d in data:
            if d.feedback_only and d is not latest:
                continue
            C_i = C_j if d is latest else _formed(lambda d=d: self.controller_sum(d.theta))
            if C_i is None:
                continue
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                at_j = np.ones(spectrum.size) if d is latest else _ratio_power(C_j, C_i, z, zinv)
                e_hat_j = (d.e_tilde - self._feedforward(theta_j, d.w))[:valid]
            if np.all(np.isfinite(at_j)) and np.all(np.isfinite(e_hat_j)):
                trials.append((d, C_i, at_j, e_hat_j, float(np.sum(weight * e_hat_j**2))))


        def change(theta: np.ndarray, held_out: bool = False) -> tuple[float, float, float]:
            C = _formed(lambda: self.controller_sum(theta))
            if C is None or not _invertible(self.basis, theta):
                return np.inf, 0.0, 0.0
            terms = []  # per trial: (is the latest, delta_i, s_i^2, optimism of a full step)
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                for d, C_i, at_j, e_hat_j, square_j in trials:
                    a = (_ratio_power(C, C_i, z, zinv) - at_j) * spectrum
                    e_hat = (d.e_tilde - self._feedforward(theta, d.w))[:valid]
                    delta = float(np.sum(weight * e_hat**2)) - square_j - mean_weight * float(np.sum(a))
                    g = e_hat - e_hat_j
                    g_energy = float(np.sum(weight * g * g))
                    power = np.abs(np.fft.rfft(g, m))
                    linear = 4.0 * mean_weight**2 * float(np.sum(power * power * at_j * spectrum)) / valid
                    var = linear + 2.0 * mean_weight**2 * (m / valid) * float(np.sum(a * a))
                    if not (np.isfinite(delta) and np.isfinite(var)):
                        continue
                    if var <= 0.0:  # theta_j itself (or noise-free data): this trial's delta is exact
                        return delta, 0.0, 0.0
                    share = (1.0 if d is latest else 0.0) if held_out else 1.0 / len(fitted)
                    bias = 2.0 * n_params * linear / (4.0 * g_energy) * share if g_energy > 0.0 else 0.0
                    terms.append((d is latest, delta, var, bias))
            own = next((t for t in terms if t[0]), None)
            if own is not None:  # trials whose change disagrees with the latest's beyond the scatter: not noise
                terms = [t for t in terms if t is own or abs(t[1] + t[3] - own[1] - own[3])
                         <= CONSISTENT * np.sqrt(t[2] + own[2])]
                if held_out and len(terms) > 1:
                    terms = [t for t in terms if t is not own]
            if not terms:
                return np.inf, 0.0, 0.0
            precision = sum(1.0 / t[2] for t in terms)
            return (sum(t[1] / t[2] for t in terms) / precision, float(np.sqrt(1.0 / precision)),
                    sum(t[3] / t[2] for t in terms) / precision)

        return change

    def whitened_cost(self, theta, C_j: ZpkFilter, w_j, e_tilde_j) -> float:
        """||(C_j / C(theta)) (e_tilde_j - C_ff(theta) w_j)||_W^2 for the data of one trial taken with
        C_j = C_fb + C_ff(theta_j): the predicted error with the trial's noise made independent of theta
        (inf if C(theta) cannot be formed or inverted).

        Parameters
        ----------
        theta : numpy.ndarray
            Candidate parameters, shape (n_params,).
        C_j : ZpkFilter
            C_fb + C_ff(theta_j) of the trial the data come from.
        w_j : numpy.ndarray
            Data-based S P r of that trial, shape (N,), m^2/N.
        e_tilde_j : numpy.ndarray
            Its e_tilde, shape (N,), m.

        Returns
        -------
        float
            The whitened predicted cost, m^2 (weighted).
        """
        C = _formed(lambda: self.controller_sum(theta))
        if C is None or not _invertible(self.basis, theta):
            return np.inf
        zeros, poles = _cancel_common(np.concatenate([C_j.zeros, C.poles]), np.concatenate([C_j.poles, C.zeros]))
        ratio = _formed(lambda: NoncausalFilter(zeros, poles, C_j.gain / C.gain, C_j.delay - C.delay))
        if ratio is None:
            return np.inf
        with np.errstate(over="ignore", invalid="ignore"):
            e_hat = _two_sided(ratio, e_tilde_j - self._feedforward(theta, w_j))
            J = _weighted_square_sum(np.asarray(self.weight), e_hat)
        return J if np.isfinite(J) else np.inf

    def _formable(self, theta) -> bool:
        """True when C_fb + C_ff(theta) can be formed accurately and inverted (the next update needs it)."""
        return _formed(lambda: self.controller_inverse(theta)) is not None

    @staticmethod
    def _mean_data(data: list[TrialData]) -> tuple[np.ndarray, np.ndarray]:
        """(mean w, mean e_tilde) of the given trials."""
        return np.mean([d.w for d in data], axis=0), np.mean([d.e_tilde for d in data], axis=0)

    def _prediction(self, w: np.ndarray, e_tilde: np.ndarray, valid: int | None = None) -> Prediction:
        """The data-based prediction e_hat(theta) = e_tilde - C_ff(theta) w as an ``nls.Prediction``
        (``valid``: only the first samples weighted, see ``_unpredicted_end``)."""
        weight = self.weight
        if valid is not None and valid < w.size:
            weight = np.broadcast_to(np.asarray(self.weight, dtype=float), w.shape).copy()
            weight[valid:] = 0.0
        return Prediction(self.basis, IDENTITY, w, e_tilde, np.zeros_like(e_tilde), weight)

    def _iteration(self, theta, r, X):
        """One IV (or LS) step from iterate theta: (new theta, whether instruments were used).

        X holds the unfiltered regressors [Psi_A w, -Psi_B e_tilde] and e_tilde as its rows (n_params
        + 1, N); regressors and instruments are prefiltered together, in one pass over contiguous rows."""
        with single_threaded_blas():  # (N, n) products and solves: threads only contend for the cores
            return self._iteration_step(theta, r, X)

    def _iteration_step(self, theta, r, X):
        """The body of ``_iteration``."""
        n = self.basis.n_params
        rows = X
        if self.method != "ls":  # the instruments straight into the rows below X (no copy of them)
            stack = self._stacked(X, n)
            if self._instruments(theta, r, self.controller_inverse(theta), out=stack[X.shape[0] :]) is not None:
                rows = stack
        Z = None if rows is X else rows[X.shape[0] :]
        scratch = self._update_scratch()
        filtered = _two_sided(self.prefilter(theta), rows, out=_kept_buffer(scratch, "filtered", rows.shape))
        if Z is not None:
            try:
                Xf, yf, Zf = filtered[:n].T, filtered[n], filtered[n + 1 :].T
                work = scratch.setdefault("scaled_iv", {})
                return scaled_iv(self._weighted(Zf), self._weighted(Xf), self._weighted(yf), workspace=work), True
            except SingularSystemError:
                pass  # e.g. B = 1: the denominator instruments repeat numerator ones; take an LS step
        Xf, yf = filtered[:n].T, filtered[n]
        return scaled_lstsq(self._weighted(Xf), self._weighted(yf)), False

    def _stacked(self, X: np.ndarray, n_instruments: int) -> np.ndarray:
        """An array of the rows of X followed by ``n_instruments`` rows for Z (written by the caller: the
        rows of ``np.concatenate([X, Z])``), X copied in once per ``procedure_2`` (its rows stay the same
        over the iterations)."""
        kept = self._update_scratch()
        entry = kept.get("stack")
        if entry is None or entry[0] is not X or entry[1].shape != (X.shape[0] + n_instruments, X.shape[1]):
            buffer = np.empty((X.shape[0] + n_instruments, X.shape[1]))
            buffer[: X.shape[0]] = X
            entry = kept["stack"] = (X, buffer)
        return entry[1]

    def _polish(self, theta_iv, theta_j, data: list[TrialData], lead_in: int | None = None):
        """Minimise the cost of theta estimated from data, in two stages, and keep the better result.

        1. Levenberg-Marquardt on ||e_tilde_j - C_ff(theta) w_prev||_W^2 from the IV solution and from
           theta_j, with w_prev the mean of C^-1 y over the earlier trials of the task (independent of
           this trial's noise, so no errors-in-variables bias; but its own noise adds
           ||C_ff(theta) n_prev||^2, which depends on theta and can pull the minimiser off). Where its
           optimum needs more pre-actuation than the ``lead_in`` has, the search is redone within the
           set that fits (``_polish_projection``: a projected LM) from the projections of both starts
           and of that optimum, and from the optimum with its slow anti-stable poles mirrored into the
           unit circle; the lowest of these and of the first results that fit is kept. Projecting the
           unconstrained optimum afterwards (``_within_lead_in``) had landed at 78x, 3.7e3x, 27.5x,
           10.3x the oracle on random stages 22, 112, 123, 134 (trial 5, noise-free); the search in
           the set reaches 1.12x, 1.35x, 6.0x, 1.84x (docs/robustness.md).
        2. From that result, minimise the cross cost <e_hat_j, e_hat_prev>_W of this trial's data and the
           earlier trials' (``nls.cross_levenberg_marquardt``; projected as in 1. where its start fits and
           the unconstrained result would not), unbiased for the noise-free cost. Its
           result is kept if it lowers the cross cost and its stage-1 objective is at most twice that of
           stage 1 (the cross cost is no sum of squares: far from the data's support the noise cross
           terms can make it look low).

        Both stages fit only the samples the data predict at theta_j (``_unpredicted_end``, as in the
        step check): B(theta)^-1 runs backward from beyond the window, where w is taken at rest, and
        those last samples of the prediction are off without any noise. (Counted also at the IV
        solution, whose B^-1 can be far slower, the mask cut 120 samples on stage 76 and the polish
        landed at 10.3x instead of 1.00x.)
        Fitted, they held the polish at 2.18x, 1.20x, 1.22x, 1.19x the oracle on random stages 66, 151,
        177 and 185 (trial 5, noise-free; the true cost's LM from there reaches 1.00x); without them
        it reaches 1.00x on all four.
        """
        w_j, e_tilde_j = data[-1].w, data[-1].e_tilde
        earlier = [d for d in data[:-1] if not d.feedback_only]
        w_prev, e_prev = self._mean_data(earlier)
        n = w_j.size
        valid = n - self._unpredicted_end([theta_j], n)
        squares = self._prediction(w_prev, e_tilde_j, valid)
        project = self._polish_projection(w_prev, e_tilde_j, lead_in)

        def fits(theta) -> bool:  # in the set the polish searches (every theta where it is unconstrained)
            return project is None or self._fits_lead_in(theta, lead_in)

        def lowest(results):  # the first of the (theta, record) results of lowest predicted cost
            return min(results, key=lambda res: res[1]["predicted_cost"])

        results = [levenberg_marquardt(squares, start) for start in (theta_iv, theta_j)]
        theta_sq, rec_sq = lowest(results)
        if not fits(theta_sq):  # the optimum needs more pre-actuation than the lead-in has
            starts = [project(theta) for theta in (theta_iv, theta_j, theta_sq)] + \
                [self._lead_in_projection(theta_sq, w_prev, e_tilde_j, lead_in, mirror=True)]
            results = [res for res in results if fits(res[0])] + \
                [levenberg_marquardt(squares, start, project=project) for start in starts if start is not None]
            theta_sq, rec_sq = lowest(results) if results else (theta_sq, rec_sq)
        pred_j, pred_prev = self._prediction(w_j, e_tilde_j, valid), self._prediction(w_prev, e_prev, valid)
        theta_x, rec_x = cross_levenberg_marquardt(pred_j, pred_prev, theta_sq)
        if fits(theta_sq) and not fits(theta_x):
            theta_x, rec_x = cross_levenberg_marquardt(pred_j, pred_prev, theta_sq, project=project)
        if rec_x["predicted_cost"] < cross_cost(pred_j, pred_prev, theta_sq) and \
                squares.cost(theta_x) <= 2.0 * rec_sq["predicted_cost"]:
            return theta_x, {**rec_x, "instruments": "eq. 14 + LM + cross-fitted LM"}
        return theta_sq, {**rec_sq, "instruments": "eq. 14 + LM on averaged data"}

    def _polish_projection(self, w, e_tilde, lead_in: int | None) -> Callable[[np.ndarray], np.ndarray | None] | None:
        """The set the polish searches (None: unconstrained; a polynomial basis or no lead-in known): the
        thetas whose pre-actuation fits the lead-in, with ``_lead_in_projection`` (numerator refitted to
        w, e_tilde) mapping every Levenberg-Marquardt candidate into it. Polishing without it and
        projecting the optimum afterwards (``_within_lead_in``) lands far from the best theta of the set
        where the unconstrained optimum needs more pre-actuation than the lead-in has."""
        if not self.basis.is_rational or lead_in is None:
            return None
        return lambda theta: self._lead_in_projection(theta, w, e_tilde, lead_in)

    def _instruments(self, theta, r, C_inv, out: np.ndarray | None = None):
        """Unfiltered instruments of eq. (14) at iterate theta as rows (n_params, N), written to ``out``
        when given, or None when they would be singular (C_ff(theta) = 0): Z = [Psi_A w_k,
        -Psi_B C_ff(theta) w_k], w_k = C^-1 r. Each block is formed in one pass straight into its rows
        (``basis.derivatives_into``)."""
        b = self.basis
        ta, _ = b.split(theta)
        if not np.any(ta):
            return None
        w_k = _two_sided(C_inv, r)
        rows = np.empty((b.n_params, w_k.size)) if out is None else out
        if not b.is_rational:
            b.derivatives_into(w_k, b.numerator, rows=rows)
            return rows
        # Psi_A w_k: the instruments' first block (rows) and, as columns, A(theta) w_k
        columns = np.empty((w_k.size, b.n_a))
        b.derivatives_into(w_k, b.numerator, columns=columns, rows=rows[: b.n_a])
        f_k = _two_sided(b.inverse_denominator(theta), columns @ ta)  # C_ff(theta) w_k as basis.apply forms it
        b.derivatives_into(f_k, b.denominator, rows=rows[b.n_a :], negate_rows=True)
        return rows

    def predicted_cost(self, theta, w, e_tilde) -> float:
        """||e_tilde - C_ff(theta) w||_W^2 from data (inf if B(theta) is not invertible).

        Parameters
        ----------
        theta : numpy.ndarray
            Candidate parameters, shape (n_params,).
        w : numpy.ndarray
            Data-based S P r, shape (N,), m^2/N.
        e_tilde : numpy.ndarray
            Shape (N,), m.

        Returns
        -------
        float
            The predicted cost, m^2 (weighted).
        """
        if not _invertible(self.basis, theta):
            return np.inf
        with np.errstate(over="ignore", invalid="ignore"):
            e_hat = e_tilde - self._feedforward(theta, w)
            J = _weighted_square_sum(np.asarray(self.weight), e_hat)
        return J if np.isfinite(J) else np.inf


def _diverged(info: dict) -> bool:
    """True when the env reports the trial diverged or it cost over DIVERGED_RATIO x feedback-only."""
    ratio = info.get("normalized_cost", 0.0)
    return bool(info.get("diverged", False)) or not (np.isfinite(ratio) and ratio <= DIVERGED_RATIO)


def _lead_in(r: np.ndarray, info: dict) -> int | None:
    """Samples before the move (r at rest at its first value), for pre-actuation: the env's
    ``n_pre_available`` if it reports one, else counted from r (None when r never moves)."""
    if "n_pre_available" in info:
        return int(np.min(info["n_pre_available"]))
    moving = np.flatnonzero(np.asarray(r) != r[0])
    return int(moving[0]) if moving.size else None


def _cut_tail(poles: np.ndarray, lead_in: int) -> float:
    """Relative size of the pre-actuation of B^-1 (poles in z) that lies before a lead-in of ``lead_in``
    samples: rho^lead_in for the slowest anti-stable pole, rho = 1/|p| (0 without one)."""
    outside = np.abs(poles[np.abs(poles) > 1])
    return float((1.0 / np.min(outside)) ** lead_in) if outside.size else 0.0


def _tail_samples(poles: np.ndarray, tail: float) -> int:
    """Samples until the anti-stable part of a filter with these poles (in z) has decayed to ``tail``
    (relative): log(tail) / log(1 / |p|) for the slowest pole outside the unit circle (0 without one)."""
    outside = np.abs(poles[np.abs(poles) > 1])
    return int(np.ceil(np.log(tail) / -np.log(np.min(outside)))) if outside.size else 0


def _denominator_of_poles(basis: Rational, poles: np.ndarray) -> np.ndarray | None:
    """theta_B whose B(theta)^-1 has the given poles (z = 1/(1 - tau xi)), constant term 1; None when
    that B needs a power of xi the basis lacks."""
    xi = (1.0 - 1.0 / np.asarray(poles, dtype=complex)) / basis.time_scale
    coeffs = np.real(np.poly(xi))[::-1]  # ascending powers of xi
    coeffs = coeffs / coeffs[0]
    full = np.zeros(max(basis.denominator) + 1)
    full[: coeffs.size] = coeffs[: full.size]
    missing = [q for q in range(1, full.size) if q not in basis.denominator]
    if coeffs.size > full.size or np.any(np.abs(full[missing]) > 1e-12 * np.max(np.abs(full))):
        return None
    return full[list(basis.denominator)]


def _reference_trial(data: list[TrialData]) -> TrialData | None:
    """The earlier trial whose prediction at theta_j gives ``latest_trial_cost`` its noise spectrum: the
    latest earlier trial with feedforward, else the latest earlier one (feedback only: its w carries
    C_fb^-1-amplified noise, which the spectrum's 1 + |C_j / C_k|^2 accounts for); None without one."""
    earlier = data[:-1]
    with_feedforward = [d for d in earlier if not d.feedback_only]
    return (with_feedforward or earlier or [None])[-1]


def _relative_change(old: np.ndarray, new: np.ndarray) -> float:
    """max_i |new_i - old_i| / |new_i|: the change of theta that Procedure 2's convergence test compares
    with ``tol``."""
    return float(np.max(np.abs(new - old) / (np.abs(new) + 1e-300)))


def _cost_resolution(e_tilde: np.ndarray, weight, relative: float) -> Callable[[float], float]:
    """J -> the resolution of an estimated cost J = ||e_tilde - C_ff(theta) w||_W^2 (less a noise energy),
    m^2: differences below it are not the data's.

    - Rounding: e_hat is the difference of e_tilde and C_ff(theta) w, both of the size of e_tilde (the
      error without feedforward, often 1e4 times e_hat), so a relative error ``ROUNDING`` in
      C_ff(theta) w moves J by up to 2 ROUNDING ||e_hat||_W ||e_tilde||_W, and by ROUNDING |J| in J itself.
    - The iteration: Procedure 2 stops at a relative change of theta below ``tol``, so it resolves its
      fixed point, and the cost there, only to about ``relative`` = tol of |J| (measured: proposals that
      changed the estimated cost by 1e-6 of it, one way or the other with a 1e-13 change of the data).
    """
    energy = float(np.sum(np.broadcast_to(np.asarray(weight, dtype=float), e_tilde.shape) * e_tilde**2))

    def resolution(J: float) -> float:
        if not np.isfinite(J):
            return 0.0
        return ROUNDING * (2.0 * np.sqrt(abs(J) * energy) + abs(J)) + relative * abs(J)

    return resolution


def _first_lowest(items: list[tuple[T, float]], resolution: Callable[[float], float]) -> tuple[T, float]:
    """The first (item, J) whose J is within ``resolution`` of the lowest J of the list: costs that
    rounding cannot tell apart are equal, and the order of the list decides between them."""
    lowest = min(J for _, J in items)
    return next((item, J) for item, J in items if J <= lowest + resolution(lowest))


def _formed(build: Callable[[], T]) -> T | None:
    """``build()``, or None when the filter it builds cannot be formed at that theta: a root on the unit
    circle (``UnitCircleRootError``), an improper or zero-gain filter, roots that cannot be computed
    (``ValueError``). The one place where the learner turns such a theta into "outside the set it can
    use"; every safeguard asks through it."""
    try:
        return build()
    except ValueError:  # UnitCircleRootError is a ValueError
        return None


def _invertible(basis: Rational, theta: np.ndarray) -> bool:
    """True when B(theta) has no root on the unit circle."""
    return _formed(lambda: basis.inverse_denominator(theta)) is not None


def _two_sided(filt: NoncausalFilter, x: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """``filt.apply(x)`` (the same numbers) in one compiled pass where the CPU allows it
    (``filters.two_sided_apply``, into ``out`` when given): the update applies a few filters per theta to
    (rows of) N samples, and scipy's set-up and the timeline's copies in ``NoncausalFilter.apply``
    dominated it."""
    if type(filt) is not NoncausalFilter:  # e.g. the lifted operators of the benchmarks
        return filt.apply(x)
    done = two_sided_apply(filt.causal, filt.anticausal, filt.delay, filt.extension(np.shape(x)[-1])[0], x, out=out)
    return filt.apply(x) if done is None else done


def _kept_buffer(scratch: dict, key: str, shape: tuple[int, ...]) -> np.ndarray:
    """A float64 array of this shape kept in the update's scratch under ``key`` (made on first use): the
    iterations of ``procedure_2`` write their (n, N) results into the same memory instead of new arrays."""
    found = scratch.get(key)
    if found is None or found.shape != tuple(shape):
        found = scratch[key] = np.empty(shape)
    return found


def _weighted_square_sum(weight: np.ndarray, e_hat: np.ndarray) -> float:
    """``np.sum(weight * e_hat**2)`` (the same numbers: the same squares and products, summed by the same
    reduction), formed in the memory of ``e_hat``, which is overwritten (a fresh array of the caller's);
    a unit scalar weight multiplies nothing (x * 1.0 is x)."""
    if e_hat.ndim != 1 or not e_hat.flags.c_contiguous or not e_hat.flags.writeable:
        return float(np.sum(weight * e_hat**2))
    np.square(e_hat, out=e_hat)
    if not (np.ndim(weight) == 0 and weight == 1.0):
        np.multiply(weight, e_hat, out=e_hat)
    return float(np.sum(e_hat))


@functools.lru_cache(maxsize=4)
def _hann(n: int) -> tuple[np.ndarray, float]:
    """The n-sample Hann taper sin^2(pi (k + 1/2) / n) of ``latest_trial_cost`` (read-only) and the sum of
    its squares, kept per length (the same n at every update of a task)."""
    taper = np.sin(np.pi * (np.arange(n) + 0.5) / n) ** 2
    taper.flags.writeable = False
    return taper, float(np.sum(taper**2))


def _ratio_power(num: ZpkFilter, den: ZpkFilter, z: np.ndarray, zinv: np.ndarray | None = None) -> np.ndarray:
    """|num(z) / den(z)|^2 with the roots the two share cancelled first (e.g. the controller's integrator,
    whose pole at z = 1 would give inf / inf), in one pass over the points (``filters.zpk_power_response``;
    ``zinv`` = 1 / z when the caller has it)."""
    zeros, poles = _cancel_common(np.concatenate([num.zeros, den.poles]), np.concatenate([num.poles, den.zeros]))
    ratio = ZpkFilter(zeros, poles, num.gain / den.gain, num.delay - den.delay)
    return zpk_power_response(ratio.zeros, ratio.poles, ratio.gain, ratio.delay, z, zinv)


def _cancel_common(a: np.ndarray, b: np.ndarray, tol: float = 1e-12) -> tuple[np.ndarray, np.ndarray]:
    """a and b with the roots they share (to ``tol``) removed from both: each root of a, in order, takes
    the first root of b not yet taken within tol * max(1, |root|), and both are dropped."""
    a, b = np.asarray(a, complex).ravel(), np.asarray(b, complex).ravel()
    close = np.abs(a[:, None] - b[None, :]) <= tol * np.maximum(1.0, np.abs(a))[:, None]
    shared, taken = np.zeros(a.size, dtype=bool), np.zeros(b.size, dtype=bool)
    for i in np.flatnonzero(close.any(axis=1)):
        free = np.flatnonzero(close[i] & ~taken)
        if free.size:
            shared[i], taken[free[0]] = True, True
    return a[~shared], b[~taken]
