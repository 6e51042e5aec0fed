"""Black-box baselines: CMA-ES (and, optionally, Bayesian optimisation with optuna) over theta.

What a practitioner would try before RL for a handful of parameters: treat one trial as one noisy function
evaluation of theta and run a derivative-free optimiser, one candidate per trial, through the same agent
interface as the other learners so that ``learners.run`` compares them trial by trial.

The search space is the normalised action a in [-1, 1]^n of the RL baseline, mapped to theta by the same
:class:`learners.rl.ThetaMap` (scales from physical priors only: a mass range, a resonance range and the
basis' Ts). The objective is log10 of the normalised cost J/J_fb of the trial (a diverged trial counts as
1e6): the cost spans ten decades and CMA-ES ranks candidates anyway, while the model of optuna's samplers
is far better behaved on the log scale. Normalising by the task's feedback-only cost keeps trials on
different references comparable, but the optimiser still assumes a fixed task.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .agent import check_observation, predict_with
from .rl import DEFAULT_MASS_RANGE, DEFAULT_RESONANCE_RANGE_HZ, ThetaMap

#: The objective of a trial whose cost is not finite (diverged), in log10 of the normalised cost.
DIVERGED_OBJECTIVE = 6.0
METHODS = ("cmaes", "optuna")


class BlackBoxAgent:
    """CMA-ES (``method="cmaes"``, the ``cma`` package) or optuna (``method="optuna"``) over normalised theta.

    CMA-ES: starts at ``x0`` (default a = 0: the geometric-mean mass of the prior range, everything else
    zero) with step size ``sigma0`` (default 0.3 of the half-range), the default population size
    4 + 3 ln n (9 for the default seven-parameter rational basis), box bounds [-1, 1] handled by cma's
    boundary transformation, and cma's default termination criteria; when they fire the search restarts
    from x0 with twice the population (IPOP-CMA-ES) unless ``restarts=False`` (then it keeps proposing the
    best theta found). ``act`` returns the next candidate of the current population (the same one until
    ``observe`` records its cost); the population is told to CMA-ES once all its candidates are measured.

    optuna: ``sampler="tpe"`` (default, ``TPESampler(seed=seed)``) or ``"gp"`` (``GPSampler``), one
    ``study.ask()`` per trial over the same box; needs ``pip install optuna`` (the ``bayes`` extra).

    Deterministic given ``seed``: CMA-ES draws its samples from the agent's own ``numpy.random.Generator``
    (cma's ``randn`` option; the global numpy state is neither used nor changed), and ``reset()`` restarts the search
    from scratch with the same seed. ``best_theta``/``best_cost`` are the best trial so far: what a
    practitioner would deploy after the search.
    """

    name = "cma-es"

    def __init__(self, theta_map: ThetaMap, method: str = "cmaes", seed: int = 0, sigma0: float = 0.3,
                 x0: np.ndarray | None = None, popsize: int | None = None, restarts: bool = True,
                 sampler: str = "tpe", cma_options: dict[str, Any] | None = None):
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        if not 0 < sigma0 <= 2:
            raise ValueError(f"sigma0 must be in (0, 2] (the box is [-1, 1]), got {sigma0}")
        self.theta_map = theta_map
        self.n_params = theta_map.n_params
        self.method = method
        self.seed = int(seed)
        self.sigma0 = float(sigma0)
        self.x0 = np.zeros(self.n_params) if x0 is None else np.clip(np.asarray(x0, dtype=float), -1, 1)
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
    def for_env(cls, env, method: str = "cmaes", seed: int = 0, mass_range=DEFAULT_MASS_RANGE,
                resonance_range_hz=DEFAULT_RESONANCE_RANGE_HZ, positive_mass: bool = True,
                **options) -> BlackBoxAgent:
        """An agent for env's basis with the action map of ``learners.rl.wrap_for_sb3`` (same priors)."""
        theta_map = ThetaMap.for_basis(env.unwrapped.basis, mass_range, resonance_range_hz, positive_mass)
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
        cost = float(info["cost"]) if "cost" in info else float(np.sum(e * e))
        ratio = float(info["normalized_cost"]) if "normalized_cost" in info else cost
        value = float(np.log10(ratio)) if np.isfinite(ratio) and ratio > 0 else DIVERGED_OBJECTIVE
        value = min(value, DIVERGED_OBJECTIVE)
        self.trials += 1
        if np.isfinite(cost) and cost < self.best_cost:
            applied = np.asarray(info.get("theta", self.theta_map.to_theta(a)), dtype=float)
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

    def predict(self, observation: dict, state=None, episode_start=None, deterministic: bool = True):
        """stable-baselines3 policy interface: (theta, state), one row per environment for a batched
        observation (:func:`learners.agent.predict_with`). All rows get the current candidate."""
        return predict_with(self.act, observation, state)

    @property
    def mean_theta(self) -> np.ndarray:
        """theta of the current CMA-ES mean (the best trial for optuna)."""
        if self.method == "cmaes":
            return self.theta_map.to_theta(np.clip(self._es.mean, -1, 1))
        return self.best_theta if self.best_theta is not None else self.theta_map.to_theta(self.x0)

    # ------------------------------------------------------------------ CMA-ES
    def _new_es(self):
        import cma

        opts = {"bounds": [-1.0, 1.0], "seed": np.nan, "randn": _Randn(self._rng), "verbose": -9, "verb_log": 0,
                "verb_disp": 0}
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
                self._pending = [np.array([self._optuna_trial.suggest_float(f"a{i}", -1.0, 1.0)
                                           for i in range(self.n_params)])]
            return self._pending[0]
        if self._finished:
            return self.best_action if self.best_action is not None else self.x0.copy()
        if not self._pending:
            self._pending = [np.clip(np.asarray(x, dtype=float), -1, 1) for x in self._es.ask()]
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


__all__ = ["BlackBoxAgent", "DIVERGED_OBJECTIVE", "METHODS"]
