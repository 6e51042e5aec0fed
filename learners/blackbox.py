"""Black-box baselines: CMA-ES (and, optionally, Bayesian optimisation with optuna) over theta.

What a practitioner would try before RL for a handful of parameters: treat one trial as one noisy function
evaluation of theta and run a derivative-free optimiser, one candidate per trial, through the same agent
interface as the other learners so that ``learners.run`` compares them trial by trial.

The search space (``coordinates``): by default ``"physical"``, the well-conditioned coordinates u of
:class:`learners.coordinates.SearchCoordinates` (log mass and scaled relative coefficients, each scaled so
that one unit changes the prior model's predicted error about equally; from the basis, Ts, the controller,
the reference and prior ranges only); or ``"action"``, the normalised action a in [-1, 1]^n of the RL
baseline (:class:`learners.rl.ThetaMap`, per-coefficient log/symlog maps of the same priors). Neither uses
the true plant or another learner's solution. The objective is the normalised cost J/J_fb of the trial for
lq-CMA-ES (the default: its surrogate is a quadratic model of the objective, and J is nearly quadratic in
theta near the optimum, exactly so in the numerator coefficients for a fixed denominator), log10 of it for
plain CMA-ES and optuna (the cost spans ten decades; CMA-ES ranks candidates anyway, while the model of
optuna's samplers is far better behaved on the log scale); a diverged trial counts as 1e6 (log10: 6).
Normalising by the task's feedback-only cost keeps trials on different references comparable, but the
optimiser still assumes a fixed task.
"""

from __future__ import annotations

import queue
import threading
import weakref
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
#: lq-CMA-ES ends a run (and restarts) when its best objective has not fallen below STALL_RATIO times its value
#: STALL_TRIALS_PER_PARAMETER * n trials earlier (cma's own stopping rules assume a noise-free objective).
STALL_TRIALS_PER_PARAMETER = 20
STALL_RATIO = 0.99


class BlackBoxAgent(Learner):
    """CMA-ES (``method="cmaes"``, the ``cma`` package) or optuna (``method="optuna"``) over search coordinates.

    ``theta_map``: the map from search coordinates x to theta, with ``to_theta(x)``, ``n_params`` and a box
    ``bounds = (lower, upper)`` (a :class:`learners.coordinates.SearchCoordinates`; a
    :class:`learners.rl.ThetaMap`, whose box is [-1, 1]^n). :meth:`for_env` builds either.

    CMA-ES: starts at ``x0`` (default x = 0: the prior's nominal stage, a rigid body of the nominal prior
    mass) with step size ``sigma0`` (in units of x; default 0.15 in the physical coordinates, 0.3 in the
    action box), initial standard deviations min(sigma0, w_i / 4) for a box of width w_i (a coordinate whose
    prior range is narrow starts inside it instead of folded over its bounds), the default population size
    4 + 3 ln n (9 for the default seven-parameter rational basis) and the box bounds handled by cma's boundary
    transformation. ``surrogate=True`` (default) runs lq-CMA-ES (cma's ``fitness_models.SurrogatePopulation``,
    Hansen 2019, as in ``cma.fmin_lq_surr2``): a linear-quadratic model of the objective, fitted to the
    measured trials, ranks each population; only as many candidates are run as the model needs to rank
    them right (Kendall tau >= 0.85), and the model's minimiser joins the next population. A run ends on
    cma's termination criteria other than its absolute f-tolerances, or when its best objective has not
    fallen 1 % in ``STALL_TRIALS_PER_PARAMETER`` * n trials (measurement noise stalls a search that cma's
    criteria would let wander); the next run has twice the population (IPOP) and starts, in the physical
    coordinates, at ``theta_map.restart_point`` (the best mass so far, a resonance frequency drawn from the
    prior range: other basins of the pole-zero cancellation), otherwise at x0. ``surrogate=False`` is plain
    IPOP-CMA-ES: every candidate is run, cma's default termination criteria, restarts from x0. Without
    ``restarts`` the agent keeps proposing the best theta found once the first run ends. ``act`` returns the
    candidate waiting for its trial (the same one until ``observe`` records its cost); cma's ask-and-tell
    loop runs in a thread of its own that waits for each trial (the surrogate decides inside a population
    which candidates to run, so it cannot be driven from outside one candidate at a time).

    optuna: ``sampler="tpe"`` (default, ``TPESampler(seed=seed)``) or ``"gp"`` (``GPSampler``), one
    ``study.ask()`` per trial over the same box; needs ``pip install optuna`` (the ``bayes`` extra).

    Deterministic given ``seed``: CMA-ES draws its samples from the agent's own ``numpy.random.Generator``
    (cma's ``randn`` option; the global numpy state is neither used nor changed), and ``reset()`` restarts the
    search from scratch with the same seed. ``best_theta``/``best_cost`` are the best trial so far: what a
    practitioner would deploy after the search. ``observe`` refuses (ValueError) an ``info["theta"]`` of the
    wrong length or with NaN/inf entries, and a cost that is NaN. ``predict`` (a batched observation) gives
    every row the current candidate. An agent pickles mid-search (e.g. into a checkpoint): its CMA-ES search
    is stored as the objective values told so far and rebuilt by replaying them, so the copy proposes the
    same candidates as the original from there on.

    Parameters
    ----------
    theta_map : SearchCoordinates or ThetaMap
        Search coordinates x -> theta (see above).
    method : str
        ``"cmaes"`` or ``"optuna"``.
    seed : int
        Seed of the agent's random stream.
    sigma0 : float, optional
        CMA-ES' initial step size in units of x.
    x0 : numpy.ndarray, optional
        Start in x (clipped to the box).
    popsize : int, optional
        Population size of the first CMA-ES run.
    restarts : bool
        Restart CMA-ES when a run ends.
    sampler : str
        optuna's sampler, ``"tpe"`` or ``"gp"``.
    cma_options : dict, optional
        Further ``cma.CMAOptions`` (they override the agent's).
    surrogate : bool
        lq-CMA-ES (True) or plain CMA-ES.
    """

    name = "cma-es"

    def __init__(self, theta_map: ThetaMap | SearchCoordinates, method: str = "cmaes", seed: int = 0,
                 sigma0: float | None = None, x0: np.ndarray | None = None, popsize: int | None = None,
                 restarts: bool = True, sampler: str = "tpe", cma_options: dict[str, Any] | None = None,
                 surrogate: bool = True):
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
        self.surrogate = bool(surrogate)
        self._search: _CMASearch | None = None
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
        ``"action"`` (the physical coordinates always take the log of a positive mass).

        Parameters
        ----------
        env : gymnasium.Env
            The env (possibly wrapped); only public attributes are read.
        method : str
            The optimiser (``"cmaes"`` or ``"optuna"``).
        seed : int
            Seed of the optimiser.
        coordinates : str
            ``"physical"`` or ``"action"``.
        mass_range : sequence of float
            Prior range of the moving mass, kg.
        resonance_range_hz : sequence of float
            Prior range of the flexible dynamics, Hz.
        positive_mass : bool
            Log-map the mass onto its positive range (``"action"`` only).
        **options
            Further keyword arguments of :class:`BlackBoxAgent`.

        Returns
        -------
        BlackBoxAgent
            The agent.

        Raises
        ------
        ValueError
            If ``coordinates`` is not one of ``COORDINATES``.
        """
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
        self.trials = 0
        self.last_update: dict[str, Any] = {}
        self._pending: list[np.ndarray] = []
        self._optuna_trial = None
        if self.method == "cmaes":
            if self._search is not None:
                self._search.stop()
            self._search = self._new_search()
        else:
            self._study = self._new_study()

    def act(self, obs: dict) -> np.ndarray:
        """theta of the next candidate (obs is only checked: a black-box optimiser ignores the task).

        Parameters
        ----------
        obs : dict
            The reset observation (checked only).

        Returns
        -------
        numpy.ndarray
            theta, shape (n_params,), in the basis' physical units.
        """
        check_observation(obs)
        return self.theta_map.to_theta(self._candidate())

    def observe(self, obs: dict, reward: float, terminated: bool, truncated: bool, info: dict) -> None:
        """Record the cost of the candidate just run; tell the optimiser when its batch is complete.

        Parameters
        ----------
        obs : dict
            The trial's observation (``e`` in m).
        reward : float
            The env's reward (unused).
        terminated, truncated : bool
            Episode flags (unused).
        info : dict
            The trial's info (``theta`` applied, ``cost`` in m^2, ``normalized_cost``).

        Raises
        ------
        ValueError
            If ``info["theta"]`` has the wrong size or non-finite entries, or the trial's cost is NaN.
        """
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
        if self.method == "cmaes" and self.surrogate:  # lq-CMA-ES models the cost itself, a quadratic near theta*
            value = 10.0**value
        self.trials += 1
        if np.isfinite(cost) and cost < self.best_cost:
            applied = self.theta_map.to_theta(a) if applied is None else applied
            self.best_cost, self.best_theta, self.best_action = cost, applied.copy(), a.copy()
        record: dict[str, Any] = {"objective": value, "best_cost": self.best_cost}
        if self.method == "cmaes":
            es = self._search.es
            record.update(generation=es.countiter, sigma=float(es.sigma), restarts=self.n_restarts)
            self._search.tell(value)
        else:
            self._study.tell(self._optuna_trial, value)
            self._optuna_trial = None
            self._pending = []
        self.last_update = record

    # ------------------------------------------------------------------ pickling
    def __getstate__(self) -> dict:
        """The agent without its search thread: the CMA-ES search is kept as the objective values told so
        far, and rebuilt on unpickling by replaying them (the search is deterministic given the seed)."""
        state = self.__dict__.copy()
        if self.method == "cmaes":
            state["_search"] = None
            state["_told"] = list(self._search.told)
            state.pop("_rng")
        return state

    def __setstate__(self, state: dict) -> None:
        told = state.pop("_told", None)
        self.__dict__.update(state)
        if self.method == "cmaes":
            self._rng = np.random.default_rng(self.seed)
            self._search = self._new_search()
            for value in told:
                self._search.tell(value)

    @property
    def n_restarts(self) -> int:
        """Restarts of the CMA-ES search so far (0 for optuna)."""
        return self._search.n_restarts if self.method == "cmaes" else 0

    @property
    def mean_theta(self) -> np.ndarray:
        """theta of the current CMA-ES mean (the best trial for optuna)."""
        if self.method == "cmaes":
            self._search.candidate()  # waits until the search thread has built its CMA-ES and is idle
            return self.theta_map.to_theta(np.clip(self._search.es.mean, self.lower, self.upper))
        return self.best_theta if self.best_theta is not None else self.theta_map.to_theta(self.x0)

    # ------------------------------------------------------------------ CMA-ES
    def _new_search(self) -> _CMASearch:
        """A CMA-ES search from the start, drawing from ``self._rng``; its thread ends with the agent."""
        restart_point = getattr(self.theta_map, "restart_point", None)
        search = _CMASearch(self.lower, self.upper, self.x0, self.sigma0, self.popsize, self.restarts,
                            self.surrogate, self._rng, self.cma_options, restart_point)
        weakref.finalize(self, search.stop)
        return search

    def _candidate(self) -> np.ndarray:
        if self.method == "optuna":
            if self._optuna_trial is None:
                self._optuna_trial = self._study.ask()
                self._pending = [np.array([self._optuna_trial.suggest_float(f"a{i}", float(lo), float(hi))
                                           for i, (lo, hi) in enumerate(zip(self.lower, self.upper, strict=True))])]
            return self._pending[0]
        x = self._search.candidate()
        if x is None:  # the search ended (restarts=False): keep proposing the best trial
            return self.best_action if self.best_action is not None else self.x0.copy()
        return x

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


class _Stop(Exception):
    """Raised inside the search thread to end it (the agent was reset or garbage-collected)."""


class _CMASearch:
    """One CMA-ES (or lq-CMA-ES) search with restarts, run in a daemon thread whose objective blocks until the
    agent reports the trial's cost.

    The thread inverts control: cma's loop (and its lq surrogate, which decides inside a population how many
    candidates to evaluate truly) keeps its own flow while the agent is driven one trial at a time. Only one
    side runs at any moment (``candidate`` waits for the thread's next request, ``tell`` hands over a value and
    waits for the next request), so the search is deterministic given the Generator. The thread holds no
    reference to the agent; ``stop`` (called on reset and when the agent is collected) ends it.
    """

    def __init__(self, lower, upper, x0, sigma0, popsize, restarts, surrogate, rng, cma_options, restart_point):
        self.lower, self.upper, self.x0, self.sigma0 = lower, upper, x0, sigma0
        self.popsize, self.restarts, self.surrogate = popsize, restarts, surrogate
        self.rng, self.cma_options, self.restart_point = rng, cma_options, restart_point
        self.n_params = x0.size
        self.es = None
        self.n_restarts = 0
        self.best_x: np.ndarray | None = None
        self._best_value = np.inf
        self._run_values: list[float] = []
        self.told: list[float] = []
        self._requests: queue.Queue = queue.Queue(maxsize=1)
        self._replies: queue.Queue = queue.Queue(maxsize=1)
        self._request = None
        self._thread = threading.Thread(target=self._main, daemon=True, name="cma-es search")
        self._thread.start()

    # ---------------------------------------------------------------- agent side
    def candidate(self) -> np.ndarray | None:
        """The candidate waiting for its trial (None once the search has ended)."""
        if self._request is None:
            self._request = self._requests.get()
        kind, payload = self._request
        if kind == "error":
            raise RuntimeError("the CMA-ES search failed") from payload
        return payload if kind == "x" else None

    def tell(self, value: float) -> None:
        """The objective of the current candidate's trial; returns once the next candidate is known."""
        if self.candidate() is None:
            return
        x = self._request[1]
        if value < self._best_value:
            self._best_value, self.best_x = value, x.copy()
        self._request = None
        self.told.append(float(value))
        self._replies.put(value)
        self.candidate()

    def stop(self) -> None:
        """End the thread (it waits for a reply, or has ended)."""
        try:
            self._replies.put_nowait(_Stop)
        except queue.Full:
            pass

    # ---------------------------------------------------------------- search thread
    def _main(self) -> None:
        try:
            self._loop()
            self._requests.put(("done", None))
        except _Stop:
            pass
        except Exception as exc:  # handed to the agent, which raises it
            self._requests.put(("error", exc))

    def _evaluate(self, x: np.ndarray) -> float:
        self._requests.put(("x", np.array(x, dtype=float)))
        value = self._replies.get()
        if value is _Stop:
            raise _Stop
        self._run_values.append(value)
        return value

    def _new_es(self, x0: np.ndarray, popsize: int | None):
        import cma

        opts = {"bounds": [list(self.lower), list(self.upper)], "seed": np.nan, "randn": _Randn(self.rng),
                "verbose": -9, "verb_log": 0, "verb_disp": 0}
        if self.surrogate:  # the objective is the normalised cost itself: cma's absolute f-tolerances do not apply
            opts.update(tolfun=0.0, tolfunhist=0.0)
        stds = np.minimum(1.0, (self.upper - self.lower) / (4.0 * self.sigma0))
        if np.any(stds < 1.0):
            opts["CMA_stds"] = list(stds)
        if popsize is not None:
            opts["popsize"] = popsize
        opts.update(self.cma_options)
        return cma.CMAEvolutionStrategy(x0.copy(), self.sigma0, opts)

    def _loop(self) -> None:
        from cma.fitness_models import SurrogatePopulation

        x0, popsize = self.x0, self.popsize
        while True:
            self.es = es = self._new_es(x0, popsize)
            popsize = int(es.popsize)
            self._run_values = []
            model = SurrogatePopulation(self._evaluate) if self.surrogate else None
            while not es.stop() and not self._stalled():
                X = [np.clip(np.asarray(x, dtype=float), self.lower, self.upper) for x in es.ask()]
                F = model(X) if model is not None else [self._evaluate(x) for x in X]
                es.tell(X, list(F))
                if model is not None:  # lq-CMA-ES: the model's minimiser joins the next population
                    es.inject([np.clip(model.model.xopt, self.lower, self.upper)])
            if not self.restarts:
                return
            self.n_restarts += 1
            popsize *= 2
            if self.surrogate and self.restart_point is not None and self.best_x is not None:
                x0 = np.clip(self.restart_point(self.rng, self.best_x), self.lower, self.upper)

    def _stalled(self) -> bool:
        """lq-CMA-ES only: the run's best objective has not fallen below ``STALL_RATIO`` times its value
        ``STALL_TRIALS_PER_PARAMETER`` * n trials ago."""
        window = STALL_TRIALS_PER_PARAMETER * self.n_params
        v = self._run_values
        if not self.surrogate or len(v) <= window:
            return False
        return min(v) > STALL_RATIO * min(v[:-window])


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
