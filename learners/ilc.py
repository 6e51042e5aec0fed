"""Model-based norm-optimal ILC: without a basis (lifted), with a polynomial or rational basis, and
the extended-FIR variant (Bolder et al. 2015; Blanken et al. 2016 section IV).

These learners get an explicit plant model (a python-control system, e.g. the true stage with 10 %
errors) and form SP_hat with the known controller through ``ratff_gym.loop.close_loop``. With it,

    e_hat(theta) = e_tilde - SP_hat C_ff(theta) r,     e_tilde = e_j + SP_hat f_j,

and theta_{j+1} minimises J = we ||e_hat||^2 + wf ||f||^2 + wdf ||f - f_j||^2 (``learners.nls``).
Robustness to model error comes from wf, wdf, the learning gain and the trial-level safeguard.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse.linalg import LinearOperator, lsqr

from ratff_gym.basis import FreeSignal, Rational
from ratff_gym.loop import close_loop

from .agent import Agent
from .nls import Prediction, levenberg_marquardt, sm_iterations


def _model_loop(model, controller, Ts):
    try:
        return close_loop(model, controller, Ts)
    except ValueError as exc:
        raise ValueError(f"model: {exc}") from exc


class BasisILC(Agent):
    """Norm-optimal ILC with basis functions and a model (Bolder Thm 2 for B = 1, Thm 4 / Procedure 5
    = Blanken Procedure 1 for a rational basis).

    we, wf, wdf: weights of error (per sample, scalar or vector), feedforward and its change (N^-2
    m^2 units: J is in m^2). wdf=None (default) is 0 for a polynomial basis and, for a rational one,
    1e-3 we max|SP_hat|^2: a trust region on the change of f, whose predicted effect is exactly where
    the model is wrong (with 10 % model errors an undamped rational update can blow up a trial).
    gain: learning gain in (0, 1]; optimal: polish every update with
    Levenberg-Marquardt on J itself (the SM fixed point is not a minimiser); prefilter: keep the
    frozen B^-1 weight (False gives the extended FIR of Bolder IV-B); max_iter, tol: inner iterations.
    """

    name = "ILC"

    def __init__(self, basis: Rational, controller, Ts: float, model, we: float | np.ndarray = 1.0,
                 wf: float = 0.0, wdf: float | None = None, gain: float = 1.0, optimal: bool = False,
                 prefilter: bool = True, max_iter: int = 30, tol: float = 1e-10,
                 theta0: np.ndarray | None = None, reject_factor: float = 2.0):
        if not isinstance(basis, Rational):
            raise ValueError("BasisILC needs a Polynomial or Rational basis (use LiftedILC for Psi = I)")
        self.basis = basis.bind(Ts)
        self.model_loop = _model_loop(model, controller, Ts)
        self.we, self.wf = we, float(wf)
        self.wdf = float(self.default_wdf() if wdf is None else wdf)
        self.optimal, self.prefilter = bool(optimal), bool(prefilter)
        self.max_iter, self.tol = int(max_iter), float(tol)
        kind = "rational" if self.basis.is_rational else "polynomial"
        self.name = ("ILC-optimal " if optimal else "ILC ") + kind if prefilter else "extended FIR"
        super().__init__(self.basis.n_params, theta0, gain, reject_factor)

    def default_wdf(self) -> float:
        """The default weight on the change of f (see the class doc)."""
        if not self.basis.is_rational:
            return 0.0
        w = np.exp(1j * np.linspace(1e-4, np.pi, 2048))
        return 1e-3 * float(np.max(self.we)) * float(np.max(np.abs(self.model_loop.SP.freqresp(w)))) ** 2

    @classmethod
    def for_env(cls, env, model, **options) -> BasisILC:
        """An ILC learner for env with an explicit plant ``model`` (never the env's own plant)."""
        u = env.unwrapped
        options.setdefault("we", u.weight)
        return cls(u.basis, u.controller, u.Ts, model, **options)

    def _on_reset(self) -> None:
        self._cache: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def _on_new_task(self, r: np.ndarray) -> None:
        psi = self.basis.numerator_regressors(r)
        self._cache = (r, psi, self.model_loop.SP.apply(psi.T).T)

    def _update(self, r, e, y, theta_j, info):
        _, psi, g_psi = self._cache
        f_j = self.basis.apply(theta_j, r)
        e_tilde = e + self.model_loop.SP.apply(f_j)
        pred = Prediction(self.basis, self.model_loop.SP, r, e_tilde, f_j, self.we, self.wf, self.wdf, psi, g_psi)
        theta, record = sm_iterations(pred, theta_j, self.max_iter, self.tol, self.prefilter)
        stalled = record["predicted_cost"] >= (1 - 1e-9) * pred.cost(theta_j)
        if self.basis.is_rational and self.prefilter and (self.optimal or stalled):
            # Steiglitz-McBride is no descent method: polish (optimal) or, when it could not lower the
            # predicted cost at all, take a Levenberg-Marquardt step on J instead
            theta, lm = levenberg_marquardt(pred, theta)
            record.update(lm, fallback="levenberg-marquardt" if stalled else "")
        return theta, record


class ExtendedFIR(BasisILC):
    """Extended FIR (Bolder et al. IV-B): a rational basis learned with the B^-1 weight ignored, i.e.
    one linear least-squares problem in B(theta) e_hat per trial."""

    name = "extended FIR"

    def __init__(self, basis: Rational, controller, Ts: float, model, **options):
        if not basis.is_rational:
            raise ValueError("ExtendedFIR needs a rational basis (numerator and denominator powers)")
        options["prefilter"] = False
        options.pop("optimal", None)
        super().__init__(basis, controller, Ts, model, **options)


class LiftedILC(Agent):
    """Classical norm-optimal ILC without basis functions (Psi = I): theta is f itself.

    Each update solves min we ||e_tilde - SP_hat f||^2 + wf ||f||^2 + wdf ||f - f_j||^2 over the whole
    signal with LSQR, where SP_hat and its adjoint are applied by filtering (forward and time-reversed),
    so no N x N matrix is formed. ``iter_lim`` caps LSQR. wdf=None (default) is 0.01 we max|SP_hat|^2,
    the same trust region as ``BasisILC`` uses for rational bases: without it the inverse update is
    ill-conditioned and, with a 10 % wrong model, alternates between good and bad trials. Needs an env
    with ``basis=FreeSignal()``; learns one reference only.
    """

    name = "lifted ILC"

    def __init__(self, N: int, controller, Ts: float, model, we: float | np.ndarray = 1.0, wf: float = 0.0,
                 wdf: float | None = None, gain: float = 1.0, iter_lim: int = 300, reject_factor: float = 2.0):
        self.model_loop = _model_loop(model, controller, Ts)
        w = np.exp(1j * np.linspace(1e-4, np.pi, 2048))
        self._scale = float(np.max(np.abs(self.model_loop.SP.freqresp(w))))
        self.we, self.wf = np.asarray(we, dtype=float), float(wf)
        self.wdf = 0.01 * float(np.max(self.we)) * self._scale**2 if wdf is None else float(wdf)
        self.iter_lim = int(iter_lim)
        super().__init__(N, None, gain, reject_factor)

    @classmethod
    def for_env(cls, env, model, **options) -> LiftedILC:
        """A lifted ILC for an env built with ``basis=FreeSignal()``."""
        u = env.unwrapped
        if not isinstance(u.basis, FreeSignal):
            raise ValueError("LiftedILC needs an env with basis=ratff_gym.FreeSignal() (theta is f itself)")
        options.setdefault("we", u.weight)
        return cls(u.N, u.controller, u.Ts, model, **options)

    def _update(self, r, e, y, f_j, info):
        SP = self.model_loop.SP
        n = f_j.size
        g = self._scale
        reg = self.wf + self.wdf
        sw = np.sqrt(self.we)

        def matvec(x):  # x = g f: the operator has unit gain in its first block
            out = sw * SP.apply(x) / g
            return np.concatenate([out, np.sqrt(reg) * x / g]) if reg > 0 else out

        def rmatvec(v):
            out = sw * SP.apply(v[:n][::-1])[::-1] / g
            return out + np.sqrt(reg) * v[n:] / g if reg > 0 else out

        m = 2 * n if reg > 0 else n
        op = LinearOperator((m, n), matvec=matvec, rmatvec=rmatvec, dtype=float)
        e_tilde = e + SP.apply(f_j)
        rhs = sw * e_tilde
        if reg > 0:
            rhs = np.concatenate([rhs, np.sqrt(reg) * (self.wdf / reg) * f_j])
        sol = lsqr(op, rhs, iter_lim=self.iter_lim, atol=1e-14, btol=1e-14)
        return sol[0] / g, {"iterations": int(sol[2]), "status": f"lsqr stop {sol[1]}"}
