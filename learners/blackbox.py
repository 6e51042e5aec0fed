"""Black-box baselines: CMA-ES (and, optionally, Bayesian optimisation with optuna) over theta.

What a practitioner would try before RL for a handful of parameters: treat one trial as one noisy function
evaluation of theta and run a derivative-free optimiser, one candidate per trial, through the same agent
interface as the other learners so that ``learners.run`` compares them trial by trial.

The search space (``coordinates``): by default ``"physical"``, the well-conditioned coordinates u of
:class:`learners.coordinates.SearchCoordinates` (log mass and scaled relative coefficients, each scaled so
that one unit changes the prior model's predicted error about equally; from the basis, Ts, the controller,
the reference and prior ranges only); or ``"action"``, the normalised action a in [-1, 1]^n of the RL
baseline (:class:`learners.rl.ThetaMap`, per-coefficient log/symlog maps of the same priors). Neither uses
the true plant or another learner's solution. The objective is log10 of the normalised cost J/J_fb of the
trial (a diverged trial counts as 1e6): the cost spans ten decades and CMA-ES ranks candidates anyway, while
the model of optuna's samplers is far better behaved on the log scale. Normalising by the task's
feedback-only cost keeps trials on different references comparable, but the optimiser still assumes a fixed
task.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .agent import Learner, check_observation, trial_cost
from .coordinates import SearchCoordinates
from .rl import DEFAULT_MASS_RANGE, DEFAULT_RESONANCE_RANGE_HZ, ThetaMap

#: The objective of a trial whose cost is not finite (diverged), in log10 of the normalised cost.
DIVERGED_OBJECTIVE = 6.0
METHODS = ("cmaes", "optuna")
#: The search spaces of :meth:`BlackBoxAgent.for_env`.
COORDINATES = ("physical", "action")
#: CMA-ES' initial step size in each search space (tuned on the default stage; experiments.blackbox_coordinates).
DEFAULT_SIGMA0 = {"physical": 0.15, "action": 0.3}


class BlackBoxAgent(Learner):
    """CMA-ES (``method="cmaes"``, the ``cma`` package) or optuna (``method="optuna"``) over search coordinates.

    ``theta_map``: the map from search coordinates x to theta, with ``to_theta(x)``, ``n_params`` and a box
    ``bounds = (lower, upper)`` (a :class:`learners.coordinates.SearchCoordinates`; a
    :class:`learners.rl.ThetaMap`, whose box is [-1, 1]^n). :meth:`for_env` builds either.

    CMA-ES: starts at ``x0`` (default x = 0: the prior's nominal stage, a rigid body of the geometric-mean
    prior mass) with step size ``sigma0`` (in units of x; default 0.15 in the physical coordinates, 0.3 in
    the action box), initial standard deviations min(sigma0, w_i / 4) for a box of width w_i (a coordinate
    whose prior range is narrow starts inside it instead of folded over its bounds), the default population size
    4 + 3 ln n (9 for the default seven-parameter rational basis), the box bounds handled by cma's boundary
    transformation, and cma's default termination criteria; when they fire the search restarts from x0 with
    twice the population (IPOP-CMA-ES) unless ``restarts=False`` (then it keeps proposing the best theta
    found). ``act`` returns the next candidate of the current population (the same one until ``observe``
    records its cost); the population is told to CMA-ES once all its candidates are measured.

    optuna: ``sampler="tpe"`` (default, ``TPESampler(seed=seed)``) or ``"gp"`` (``GPSampler``), one
    ``study.ask()`` per trial over the same box; needs ``pip install optuna`` (the ``bayes`` extra).

    Deterministic given ``seed``: CMA-ES draws its samples from the agent's own ``numpy.random.Generator``
    (cma's ``randn`` option; the global numpy state is neither used nor changed), and ``reset()`` restarts the
    search from scratch with the same seed. ``best_theta``/``best_cost`` are the best trial so far: what a
    practitioner would deploy after the search. ``observe`` refuses (ValueError) an ``info["theta"]`` of the
    wrong length or with NaN/inf entries, and a cost that is NaN. ``predict`` (a batched observation) gives
    every row the current candidate.
    """

    name = "cma-es"

    def __init__(self, theta_map: ThetaMap | SearchCoordinates, method: str = "cmaes", seed: int = 0,
                 sigma0: float | None = None, x0: np.ndarray | None = None, popsize: int | None = None,
                 restarts: bool = True, sampler: str = "tpe", cma_options: dict[str, Any] | None = None):
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        self.theta_map = theta_map
        self.n_params = theta_map.n_params
        lower, upper = _bounds_of(theta_map)
        self.lower, self.upper = lower, upper
        if sigma0 is None:
            sigma0 = DEFAULT_SIGMA0["action" if isinstance(theta_map, ThetaMap) else "physical"]
        if not (np.isfinite(sigma0) and sigma0 > 0):
            raise ValueError(f"sigma0 must be a positive step size in search coordinates, got {sigma0}")
        if isinstance(theta_map, ThetaMap) and not sigma0 <= 2:
            raise ValueError(f"sigma0 must be in (0, 2] (the box is [-1, 1]), got {sigma0}")
        self.method = method
        self.seed = int(seed)
        self.sigma0 = float(sigma0)
        self.x0 = np.zeros(self.n_params) if x0 is None else np.clip(np.asarray(x0, dtype=float), lower, upper)
        if self.x0.shape != (self.n_params,):
            raise ValueError(f"x0 must have {self.n_params} entries")
        self.popsize = None if popsize is None else int(popsize)
        self.restarts = bool(restarts)
        self.sampler = sampler
        self.cma_options = dict(cma_options or {})
        self.name = "cma-es" if method == "cmaes" else f"optuna-{sampler}"
        if method == "optuna":
            _import_optuna()
        self.reset()

    @classmethod
    def for_env(cls, env, method: str = "cmaes", seed: int = 0, coordinates: str = "physical",
                mass_range=DEFAULT_MASS_RANGE, resonance_range_hz=DEFAULT_RESONANCE_RANGE_HZ,
                positive_mass: bool = True, **options) -> BlackBoxAgent:
        """An agent for env's basis searching in ``coordinates``: ``"physical"`` (default,
        :meth:`learners.coordinates.SearchCoordinates.for_env`: built from env's public basis, Ts, controller
        and current reference) or ``"action"`` (the action map of ``learners.rl.wrap_for_sb3``). Both use
        the priors ``mass_range`` (kg) and ``resonance_range_hz`` (Hz); ``positive_mass`` only applies to
        ``"action"`` (the physical coordinates always take the log of a positive mass)."""
        if coordinates == "physical":
            theta_map = SearchCoordinates.for_env(env, mass_range, resonance_range_hz)
        elif coordinates == "action":
            theta_map = ThetaMap.for_basis(env.unwrapped.basis, mass_range, resonance_range_hz, positive_mass)
        else:
            raise ValueError(f"coordinates must be one of {COORDINATES}, got {coordinates!r}")
        return cls(theta_map, method=method, seed=seed, **options)

    # ------------------------------------------------------------------ interface
    def reset(self) -> None:
        """Forget everything and restart the search (same seed: the same candidates again)."""
        self._rng = np.random.default_rng(self.seed)
        self.best_cost = float("inf")
        self.best_theta: np.ndarray | None = None
        self.best_action: np.ndarray | None = None
        self.n_restarts = 0
        self.trials = 0
        self.last_update: dict[str, Any] = {}
        self._pending: list[np.ndarray] = []
        self._values: list[float] = []
        self._optuna_trial = None
        self._finished = False
        if self.method == "cmaes":
            self._lambda = self.popsize
            self._es = self._new_es()
        else:
            self._study = self._new_study()

    def act(self, obs: dict) -> np.ndarray:
        """theta of the next candidate (obs is only checked: a black-box optimiser ignores the task)."""
        check_observation(obs)
        return self.theta_map.to_theta(self._candidate())

    def observe(self, obs: dict, reward: float, terminated: bool, truncated: bool, info: dict) -> None:
        """Record the cost of the candidate just run; tell the optimiser when its batch is complete."""
        _, e, _ = check_observation(obs)
        a = self._candidate()
        applied = None
        if "theta" in info:
            applied = np.asarray(info["theta"], dtype=float).reshape(-1)
            if applied.shape != (self.n_params,):
                raise ValueError(f"info['theta'] has {applied.size} entries but this agent searches "
                                 f"{self.n_params} parameters; run it on an env with the basis it was built for")
            if not np.all(np.isfinite(applied)):
                raise ValueError(f"info['theta'] has NaN or inf entries ({applied}); pass the theta that was applied")
        cost = trial_cost(e, info)
        if np.isnan(cost):
            raise ValueError("the trial's cost is NaN; a diverged trial must report a finite or infinite cost")
        ratio = float(info["normalized_cost"]) if "normalized_cost" in info else cost
        value = float(np.log10(ratio)) if np.isfinite(ratio) and ratio > 0 else DIVERGED_OBJECTIVE
        value = min(value, DIVERGED_OBJECTIVE)
        self.trials += 1
        if np.isfinite(cost) and cost < self.best_cost:
            applied = self.theta_map.to_theta(a) if applied is None else applied
            self.best_cost, self.best_theta, self.best_action = cost, applied.copy(), a.copy()
        record: dict[str, Any] = {"objective": value, "best_cost": self.best_cost}
        if self.method == "cmaes":
            self._values.append(value)
            record.update(generation=self._es.countiter, candidate=len(self._values) - 1, sigma=float(self._es.sigma),
                          restarts=self.n_restarts)
            if len(self._values) == len(self._pending):
                self._tell_cma()
        else:
            self._study.tell(self._optuna_trial, value)
            self._optuna_trial = None
            self._pending = []
        self.last_update = record

    @property
    def mean_theta(self) -> np.ndarray:
        """theta of the current CMA-ES mean (the best trial for optuna)."""
        if self.method == "cmaes":
            return self.theta_map.to_theta(np.clip(self._es.mean, self.lower, self.upper))
        return self.best_theta if self.best_theta is not None else self.theta_map.to_theta(self.x0)

    # ------------------------------------------------------------------ CMA-ES
    def _new_es(self):
        import cma

        opts = {"bounds": [list(self.lower), list(self.upper)], "seed": np.nan, "randn": _Randn(self._rng),
                "verbose": -9, "verb_log": 0, "verb_disp": 0}
        stds = np.minimum(1.0, (self.upper - self.lower) / (4.0 * self.sigma0))
        if np.any(stds < 1.0):
            opts["CMA_stds"] = list(stds)
        if self._lambda is not None:
            opts["popsize"] = self._lambda
        opts.update(self.cma_options)
        es = cma.CMAEvolutionStrategy(self.x0.copy(), self.sigma0, opts)
        self._lambda = int(es.popsize)
        return es

    def _tell_cma(self) -> None:
        self._es.tell(self._pending, self._values)
        self._pending, self._values = [], []
        if self._es.stop():
            if self.restarts:
                self.n_restarts += 1
                self._lambda *= 2
                self._es = self._new_es()
            else:
                self._finished = True

    def _candidate(self) -> np.ndarray:
        if self.method == "optuna":
            if self._optuna_trial is None:
                self._optuna_trial = self._study.ask()
                self._pending = [np.array([self._optuna_trial.suggest_float(f"a{i}", float(lo), float(hi))
                                           for i, (lo, hi) in enumerate(zip(self.lower, self.upper, strict=True))])]
            return self._pending[0]
        if self._finished:
            return self.best_action if self.best_action is not None else self.x0.copy()
        if not self._pending:
            self._pending = [np.clip(np.asarray(x, dtype=float), self.lower, self.upper) for x in self._es.ask()]
        return self._pending[len(self._values)]

    # ------------------------------------------------------------------ optuna
    def _new_study(self):
        optuna = _import_optuna()
        if self.sampler == "tpe":
            sampler = optuna.samplers.TPESampler(seed=self.seed)
        elif self.sampler == "gp":
            sampler = optuna.samplers.GPSampler(seed=self.seed)
        else:
            raise ValueError(f"sampler must be 'tpe' or 'gp', got {self.sampler!r}")
        study = optuna.create_study(direction="minimize", sampler=sampler)
        study.enqueue_trial({f"a{i}": float(v) for i, v in enumerate(self.x0)})
        return study


def _bounds_of(theta_map) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) of a search map: its ``bounds``, or [-1, 1]^n for a ``ThetaMap``."""
    if isinstance(theta_map, ThetaMap):
        n = theta_map.n_params
        return -np.ones(n), np.ones(n)
    lower, upper = (np.asarray(b, dtype=float).copy() for b in theta_map.bounds)
    if lower.shape != (theta_map.n_params,) or upper.shape != lower.shape or not np.all(lower < upper):
        raise ValueError("the search map's bounds must be two vectors of n_params entries with lower < upper")
    return lower, upper


class _Randn:
    """cma's ``randn(lam, N)`` from a numpy Generator (picklable, unlike a lambda)."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng

    def __call__(self, *shape) -> np.ndarray:
        return self.rng.standard_normal(shape)


def _import_optuna():
    try:
        import optuna
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("method='optuna' needs optuna: pip install optuna (or the project's 'bayes' extra)") from exc
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    return optuna


__all__ = ["BlackBoxAgent", "COORDINATES", "DIVERGED_OBJECTIVE", "METHODS"]
