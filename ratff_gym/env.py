"""The Gymnasium environment: one episode is one trial of feedforward on a flexible motion stage."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import control as ct
import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import kernels, plants
from .basis import FreeSignal, Polynomial, Rational
from .disturbances import as_disturbance
from .inversion import UnitCircleRootError
from .loop import close_loop
from .lti import sample_time_of
from .references import validate_reference
from .tasks import TASKS, TaskSet
from .trial import DIVERGED_VALUE, Task, TrialRunner

#: Physical priors behind the default action bounds: the largest plausible mass (kg) and the lowest
#: frequency (Hz) at which plant dynamics may lie; the highest is the Nyquist frequency.
PRIOR_MASS = 1e3
PRIOR_LOW_HZ = 0.5
#: Bound of the observation Boxes (m); a trial whose error exceeds it counts as diverged and is clipped.
OBS_BOUND = 2 * DIVERGED_VALUE


class FlexibleStageEnv(gym.Env):
    """Iterative feedforward tuning on a simulated motion stage: one episode is one trial.

    A plant P (force, N, to position, m) in a loop with a discrete feedback controller C_fb at sample
    time Ts tracks a reference r. The agent chooses the parameters theta of a feedforward controller
    C_ff(theta) = B(theta)^-1 A(theta) from a basis of differentiators xi = (z - 1)/(z Ts); the trial
    applies f = C_ff(theta) r (stable inversion when B^-1 is unstable: f then starts before the move)
    and measures e = r - y.

    ## Action
    theta, a float64 vector of length ``basis.n_params``, ordered [theta_A, theta_B] in the basis'
    physical units (with tau = Ts: the xi^2 coefficient is a mass in kg). The Box bounds are
    +-``basis.parameter_scale`` from physical priors (mass <= 1000 kg, dynamics between 0.5 Hz and
    Nyquist), which contain the optimum of every built-in plant; they guide samplers and RL wrappers.
    A finite theta outside them is applied as given; a wrong shape or a NaN/inf raises ValueError.

    ## Observation
    Dict of float64 arrays of the trial length N: ``r`` (m) the task's reference, ``e`` (m) the measured
    error, ``y`` (m) the measured position (with measurement noise when ``noise_std`` > 0). After
    ``reset`` e and y are zeros; after ``step`` they are the trial's measurements.

    ## Reward
    -||e||_W^2 / ||S r||_W^2: the trial's cost divided by the noise-free feedback-only cost of the same
    task (so 0 is perfect, -1 is no better than feedback alone). A diverged trial (non-finite e, e.g.
    an unstable B^-1 filtered forward with ``stable_inversion=False``) gets reward -1e30 and
    ``info["diverged"] = True``; rewards are never NaN or inf.

    ## Evaluating with stable-baselines3's Monitor
    ``Monitor`` rounds each episode return to 6 decimals before ``evaluate_policy`` reads it, so the reward
    of any good learner (about -1e-8 for IV on the default stage) reads -0.0. Wrap the env in a reward scale
    first, e.g. -log10 of the normalised cost (0 for feedback only, +1 per decade; a diverged trial gives
    -30): ``Monitor(gymnasium.wrappers.TransformReward(env, lambda r: -math.log10(max(-r, 1e-300))))``
    (the iterative env ``ratff_gym/IterativeTuning-v0`` uses this scale already), or read the unrounded
    ``info["normalized_cost"]`` (``Monitor(env, info_keywords=("normalized_cost",))`` logs it too). Every
    learner's ``predict`` accepts the batched observations of a VecEnv (``learners.agent.predict_with``).

    ## Episode end
    ``terminated=True`` after the one step. ``step`` may be called again without ``reset``: it runs
    another trial of the same task (with new noise).

    ## Info
    After reset: ``feedback_cost``. After step: ``cost`` (||e||_W^2, m^2), ``normalized_cost``,
    ``feedback_cost``, ``f`` (N), ``theta``, ``needs_stable_inversion``, ``stable_inversion_used``,
    ``n_pre_needed``/``n_pre_available`` and ``n_post_needed``/``n_post_available`` (samples of pre- and
    post-actuation the feedforward needs and the reference's padding gives), ``preactuation_truncated``,
    ``inversion_tail`` (relative size of the stable inversion's pre-window tail left out: at most 1e-18
    unless a pole is extremely close to the unit circle), ``diverged``.

    ## Arguments
    ``stage``: a built-in stage ("wafer", "bolder", "noncollocated") used when plant and controller are
    not given, or "random": a stage of the random family (``ratff_gym.plants.random_stage``: rigid body
    plus 1-3 modes, collocated or not, its own Ts, controller and task), drawn from ``plant_seed`` (a
    non-negative integer, default 0). ``env.stage_info`` then describes the drawn stage, and
    ``reset(options={"plant_seed": k})`` switches to stage k in the same process: the env is rebuilt
    with the same arguments (N, Ts, the bound basis and the action and observation spaces become those
    of stage k; the np_random stream continues), so learners must be rebuilt for the new env too.
    ``plant``, ``controller``: SISO python-control systems (a continuous plant is ZOH-sampled
    at Ts; a discrete one must have the same Ts). ``Ts`` (s): taken from a discrete controller when not
    given. ``reference``: None (the stage's default task), "random" (a new random move each reset), or
    a 1-D array used as is. ``basis``: a ``Rational`` or ``Polynomial`` (default: rational, numerator
    {1,2,4,5}, denominator {1,2,3}), or ``FreeSignal()`` (theta is f itself, for lifted ILC).
    ``noise_std`` (m): white measurement noise on y. ``disturbance``:
    None, True or a ``CableSlab``. ``stable_inversion``: apply unstable B^-1 noncausally (default).
    ``weight``: W of ||e||_W^2, a scalar or a per-sample vector (diagonal W; a full matrix would not
    be O(N)). ``action_bounds``: override the Box bounds (array of half-widths).

    What an engineer knows and learners may read: ``controller``, ``Ts``, ``basis``, ``weight``,
    ``reference``. The true plant is private; oracles and evaluation code read it through
    :mod:`ratff_gym.evaluation`, never a learner.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 4}

    def __init__(self, stage: str = "wafer", plant: ct.LTI | None = None, controller: ct.LTI | None = None,
                 Ts: float | None = None, reference: np.ndarray | str | None = None,
                 basis: Rational | FreeSignal | None = None, noise_std: float = 0.0, disturbance=None,
                 stable_inversion: bool = True, weight: float | np.ndarray | None = None,
                 action_bounds: np.ndarray | None = None, render_mode: str | None = None,
                 plant_seed: int | None = None):
        if render_mode is not None and not (isinstance(render_mode, str)
                                            and render_mode in self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, "
                             f"got {render_mode!r}")
        _check_arguments(stage, noise_std, stable_inversion, Ts)
        # the arguments, to rebuild on another random stage (only then: python-control systems do not pickle)
        self._init_kwargs = ({k: v for k, v in locals().items() if k not in ("self", "__class__")}
                             if stage == "random" and plant is None else None)
        self.render_mode = render_mode
        self.stage_info: dict | None = None
        if plant_seed is not None and (stage != "random" or plant is not None):
            raise ValueError(f"plant_seed is only used with stage='random' (got stage={stage!r}"
                             f"{' and a plant' if plant is not None else ''}); drop plant_seed or use stage='random'")
        # Building the loop and the task makes BLAS calls that would wake OpenBLAS worker threads, which
        # then spin for ~0.1 s and take a core from the trials that follow: one thread is enough here.
        with kernels.single_threaded_blas():
            if stage == "random" and plant is None and controller is None:
                drawn = plants.random_stage(0 if plant_seed is None else plant_seed)
                plant, controller, Ts = _random_system(drawn, Ts)
                self.stage_info = drawn.describe()
                self._tasks: TaskSet = drawn.tasks
                self.stage = "random"
            else:
                plant, controller, Ts, self.stage = _resolve_system(stage, plant, controller, Ts)
                self._tasks = TASKS.get(self.stage, TASKS["wafer"])
            loop = close_loop(plant, controller, Ts)
            self.Ts = float(Ts)
            self._random_tasks = isinstance(reference, str) and reference == "random"
            self._reference = self._initial_reference(reference)
            self.N = int(self._reference.size)
            basis = Rational() if basis is None else basis
            if not isinstance(basis, Rational | FreeSignal):
                raise ValueError("basis must be a ratff_gym.basis.Rational, Polynomial or FreeSignal, "
                                 f"got {type(basis).__name__}")
            self.basis = basis.bind(self.Ts).for_length(self.N)
            self._n_params = int(self.basis.n_params)
            self.noise_std = float(noise_std)
            self._runner = TrialRunner(loop, self.basis, _check_weight(weight, self.N), self.noise_std,
                                       as_disturbance(disturbance), bool(stable_inversion))
            bounds = self._bounds(action_bounds)
            self.action_space = spaces.Box(-bounds, bounds, dtype=np.float64)
            self.observation_space = spaces.Dict({
                k: spaces.Box(-OBS_BOUND, OBS_BOUND, shape=(self.N,), dtype=np.float64) for k in ("r", "e", "y")
            })
            self._set_task(self._reference)
        del self._reference
        self._last: dict[str, np.ndarray] | None = None
        self._figure = None

    # ------------------------------------------------------------------ set-up helpers
    def _initial_reference(self, reference) -> np.ndarray:
        if reference is None:
            return self._tasks.reference(self._tasks.first, self.Ts)
        if isinstance(reference, str):
            if reference != "random":
                raise ValueError(f"reference must be None, 'random' or a 1-D array, got {reference!r}")
            return self._tasks.reference(self._tasks.first, self.Ts)
        return validate_reference(reference)

    def _bounds(self, action_bounds) -> np.ndarray:
        if action_bounds is not None:
            b = _real_array(action_bounds, "action_bounds")
            if b.shape != (self.basis.n_params,) or not np.all(np.isfinite(b)) or np.any(b <= 0):
                raise ValueError(f"action_bounds must be {self.basis.n_params} positive finite half-widths")
            return b
        nyquist = np.pi / self.Ts
        try:
            with np.errstate(over="ignore"):
                scale = np.asarray(self.basis.parameter_scale(PRIOR_MASS, 2 * np.pi * PRIOR_LOW_HZ, nyquist),
                                   dtype=float)
        except OverflowError:
            scale = np.array([np.inf])
        if not np.all(np.isfinite(scale) & (scale > 0)):
            tau = getattr(self.basis, "time_scale", None)
            raise ValueError(f"the basis' parameter ranges overflow for tau = {tau!r} s (theta_p scales as tau^p); "
                             "use a tau near the sample time (the default) or the move's duration, or give "
                             "action_bounds")
        return scale

    def _set_task(self, r: np.ndarray) -> None:
        with kernels.single_threaded_blas():  # the (N, n) regressor products: see __init__
            _check_basis_range(self.basis, r)
            try:
                task = self._runner.prepare(r)
            except ValueError as exc:
                raise ValueError(_explain_zero_feedback_cost(self._runner, r) or str(exc)) from exc
        if not np.isfinite(task.feedback_cost):
            raise ValueError(f"the feedback-only cost of this reference overflows ({float(task.feedback_cost)}); "
                             "lower the weight or the reference's size")
        r.flags.writeable = False
        self._task = task
        self.feedback_cost = float(self._task.feedback_cost)

    @property
    def controller(self) -> ct.StateSpace:
        """The feedback controller C_fb (discrete python-control system at Ts): known to the engineer."""
        return self._runner.loop.controller

    @property
    def weight(self) -> float | np.ndarray:
        """W of the cost ||e||_W^2 (a scalar or a per-sample vector): part of the objective, public."""
        return self._runner.weight

    @property
    def reference(self) -> np.ndarray:
        """The current task's reference r (m), read-only."""
        return self._task.r

    # ------------------------------------------------------------------ Gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode (one trial): seed the generator and set the task.

        Parameters
        ----------
        seed : int or None, optional
            Seed of the env's generator (noise, disturbances, random tasks); None keeps it.
        options : dict or None, optional
            ``"reference"``: a reference (m) of N samples to use from now on; ``"plant_seed"``: switch to that
            stage of the random family (stage="random" only). Other keys are refused.

        Returns
        -------
        dict
            Observation: "r" (m), and "e", "y" (m) as zeros, each of shape (N,).
        dict
            Info with "feedback_cost", the feedback-only cost of the task (m^2 times the weight's unit).

        Raises
        ------
        ValueError
            For an unknown option, an invalid reference or one of another length, or ``plant_seed`` on a
            stage other than "random".
        """
        super().reset(seed=seed)
        options = check_options(options)
        unknown = set(options) - {"reference", "plant_seed"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; supported: 'reference', 'plant_seed'")
        if "plant_seed" in options:
            self._switch_plant(options["plant_seed"])
        if "reference" in options:
            r = validate_reference(options["reference"])
            if r.size != self.N:
                raise ValueError(f"reference has {r.size} samples but this env's trials have N = {self.N}; "
                                 "make a new env for another trial length")
            self._set_task(r.copy())
        elif self._random_tasks:
            self._set_task(self._tasks.random(self.np_random, self.Ts))
        self._last = None
        zeros = np.zeros(self.N)
        return {"r": self.reference.copy(), "e": zeros, "y": zeros.copy()}, {"feedback_cost": self.feedback_cost}

    def _switch_plant(self, plant_seed) -> None:
        """Rebuild this env on stage ``plant_seed`` of the random family (same arguments otherwise)."""
        if self.stage != "random":
            raise ValueError(f"reset option 'plant_seed' needs stage='random', this env has stage {self.stage!r}")
        if isinstance(plant_seed, bool) or not isinstance(plant_seed, int | np.integer) or plant_seed < 0:
            raise ValueError(f"reset option 'plant_seed' must be a non-negative integer, got {plant_seed!r} (leave "
                             "the option out to keep the current stage)")
        kwargs = {**self._init_kwargs, "plant_seed": plant_seed}
        rng = self._np_random
        self.close()
        self.__init__(**kwargs)
        self._np_random = rng

    def step(self, action):
        """Run one trial with feedforward parameters ``action``; the episode ends with it.

        Parameters
        ----------
        action : numpy.ndarray
            Feedforward parameters theta, shape (n_params,), in the basis' units.

        Returns
        -------
        dict
            Observation: "r", "e" and "y" (m), each of shape (N,).
        float
            Reward -J/J_fb (-``DIVERGED_VALUE`` for a diverged trial).
        bool
            terminated, always True.
        bool
            truncated, always False.
        dict
            Info of the trial (keys ``ratff_gym.trial.INFO_KEYS``: cost, f (N), stable-inversion figures, ...).

        Raises
        ------
        ValueError
            For an action of the wrong shape or with non-finite entries.
        """
        theta = action if _is_valid_vector(action, self._n_params) else self.basis.check_theta(action)
        try:
            e, y, cost, reward, info = self._runner.run(theta, self._task, self.np_random)
        except UnitCircleRootError as exc:
            raise theta_error(exc) from None
        self._last = {"e": e, "y": y, "f": info["f"]}
        obs = {"r": self.reference.copy(), "e": e, "y": y}
        if self.render_mode == "human":
            self.render()
        return obs, reward, True, False, info

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        from .render import draw_trial

        self._figure = draw_trial(self._figure, self._last, self.reference, self.Ts, self.render_mode)
        if self.render_mode == "rgb_array":
            from .render import figure_to_array

            return figure_to_array(self._figure)
        return None

    def close(self):
        if self._figure is not None:
            import matplotlib.pyplot as plt

            plt.close(self._figure)
            self._figure = None

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_figure"] = None
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._task.r.flags.writeable = False


@dataclass(frozen=True)
class Simulation:
    """What a :class:`FlexibleStageEnv` simulates with, including the true plant.

    For the package's own simulators (:mod:`ratff_gym.vector_env`) and for evaluation
    (:mod:`ratff_gym.evaluation`, the documented door for oracles and experiments); never for a learner.
    Get it with :func:`simulation_of`.

    Attributes
    ----------
    runner : TrialRunner
        The trial simulator: the true closed loop, the bound basis, the weight, noise and disturbance.
    task : Task
        The current task: r (m), the feedback-only error S r (m) and its cost (m^2).
    tasks : TaskSet
        The stage's family of tasks (``reference="random"`` draws from it).
    random_tasks : bool
        True when the env draws a new task at every reset (``reference="random"``).
    """

    runner: TrialRunner
    task: Task
    tasks: TaskSet
    random_tasks: bool


def simulation_of(env: gym.Env) -> Simulation:
    """The simulator behind ``env`` (a ``FlexibleStageEnv`` or a wrapper of one), as it is now.

    Parameters
    ----------
    env : gymnasium.Env
        A ``FlexibleStageEnv`` or a wrapper of one.

    Returns
    -------
    Simulation
        Its trial runner, current task, task family and whether tasks are random.
    """
    u = env.unwrapped
    if not isinstance(u, FlexibleStageEnv):
        raise ValueError(f"env must be a FlexibleStageEnv (or wrap one), got {type(u).__name__}")
    return Simulation(u._runner, u._task, u._tasks, u._random_tasks)


#: Largest measurement-noise level (m): far above any sensor, far below where the noise alone would make
#: every trial count as diverged (1e30 m) or its squared cost overflow.
MAX_NOISE_STD = 1e9


def _check_arguments(stage, noise_std, stable_inversion, Ts) -> None:
    """Type and range checks of the scalar constructor arguments (ValueError naming the argument)."""
    if Ts is not None and (isinstance(Ts, bool) or not isinstance(Ts, int | float | np.integer | np.floating)
                           or not (np.isfinite(Ts) and Ts > 0)):
        raise ValueError(f"Ts must be None or a positive finite sample time in seconds, got {Ts!r}")
    if not isinstance(stage, str):
        raise ValueError(f"stage must be a string naming a built-in stage ({sorted(plants.STAGES)}) or 'random', "
                         f"got {stage!r}")
    if isinstance(noise_std, bool) or not isinstance(noise_std, int | float | np.integer | np.floating):
        raise ValueError(f"noise_std must be a non-negative number of metres (a scalar), got {noise_std!r}")
    if not (np.isfinite(noise_std) and 0 <= noise_std <= MAX_NOISE_STD):
        raise ValueError(f"noise_std must be a non-negative number of metres <= {MAX_NOISE_STD:g}, "
                         f"got {noise_std!r}")
    if not isinstance(stable_inversion, bool | np.bool_):
        raise ValueError(f"stable_inversion must be True or False, got {stable_inversion!r}")


def _is_valid_vector(action, n: int) -> bool:
    """True for a finite float64 numpy vector of n entries: what ``basis.check_theta`` accepts unchanged,
    checked in ~1 us instead of its ~8 us (anything else goes through ``check_theta``, which converts it
    or names what is wrong)."""
    return (type(action) is np.ndarray and action.dtype == np.float64 and action.shape == (n,)
            and bool(np.isfinite(action).all()))


def _check_basis_range(basis, r: np.ndarray) -> None:
    """Refuse a basis whose regressors xi^p r overflow for this reference (every trial would diverge)."""
    if not isinstance(basis, Rational):
        return
    with np.errstate(over="ignore", invalid="ignore"):
        columns = basis.regressors(r)
        peak = np.max(np.abs(columns), axis=tuple(range(columns.ndim - 1)))
    bad = [name for name, value in zip(basis.names, peak, strict=True) if not value < 1e100]
    if bad:
        raise ValueError(f"basis terms {bad} overflow on this reference (xi^p r reaches "
                         f"{float(np.max(peak)):.3g}; xi^p has gain (2/tau)^p = {(2 / basis.time_scale):.3g}^p): "
                         "use lower powers or a larger tau")


def _explain_zero_feedback_cost(runner: TrialRunner, r: np.ndarray) -> str | None:
    """Why a reference has zero feedback-only cost: a weight that is zero where the error is not."""
    w = runner.weight
    if np.ndim(w) == 0:
        return None
    Sr = runner.loop.S.apply(np.asarray(r, dtype=float))
    moving = np.flatnonzero(Sr != 0)
    if moving.size == 0:
        return None
    return (f"the weight is zero wherever the feedback-only error is nonzero (samples {moving[0]}..{moving[-1]}): "
            "the cost could never change; put weight on the samples where the move happens")


def _resolve_system(stage, plant, controller, Ts):
    """Pick the built-in stage or validate a user plant/controller pair and find Ts."""
    if (plant is None) != (controller is None):
        raise ValueError("give both plant and controller, or neither (to use a built-in stage)")
    if plant is None:
        if stage not in plants.STAGES:
            raise ValueError(f"unknown stage {stage!r}; built-in stages: {sorted(plants.STAGES)}, "
                             "or 'random' (with plant_seed=k)")
        plant, controller, stage_ts = plants.STAGES[stage]()
        if Ts is not None and abs(Ts - stage_ts) > 1e-9 * stage_ts:
            raise ValueError(f"stage {stage!r} has its controller designed at Ts = {stage_ts} s; got Ts = {Ts} s "
                             "(sample-time mismatch). Pass plant= and controller= to run at another Ts")
        return plant, controller, stage_ts, stage
    if Ts is None:
        Ts = sample_time_of(controller) or sample_time_of(plant)
        if Ts is None:
            raise ValueError("Ts is needed: pass Ts=... or a discrete controller with a numeric sample time")
    return plant, controller, float(Ts), "custom"


def check_options(options) -> dict:
    """The reset ``options`` as a dict (None gives {}); ValueError for anything but a dict or None.

    Parameters
    ----------
    options : dict or None
        The ``options`` argument of ``reset``.

    Returns
    -------
    dict
        A shallow copy of the options.

    Raises
    ------
    ValueError
        For options that are not a dict or None.
    """
    if options is None:
        return {}
    if not isinstance(options, dict):
        raise ValueError(f"reset options must be a dict or None, got {type(options).__name__} {options!r}")
    return dict(options)


def theta_error(exc: UnitCircleRootError, row: int | None = None) -> UnitCircleRootError:
    """The error of a theta whose C_ff cannot be applied (a pole of 1/B(theta) on the unit circle), naming
    the action (and its row in a batch).

    Parameters
    ----------
    exc : UnitCircleRootError
        The error of the inversion.
    row : int or None
        The row of the batch, or None for a single env.

    Returns
    -------
    UnitCircleRootError
        The same error with the action named.
    """
    where = "action (theta)" if row is None else f"actions row {row} (theta)"
    return UnitCircleRootError(f"{where} cannot be applied: {exc}")


def _real_array(value, name: str) -> np.ndarray:
    """``value`` as a float array; ValueError naming ``name`` for complex or non-numeric input (strings
    and booleans too: numpy would turn "1e-8" into 1e-8 and True into 1.0)."""
    if np.iscomplexobj(value):
        raise ValueError(f"{name} must be real, got complex values")
    kind = np.asarray(value).dtype.kind if not isinstance(value, dict) else "O"
    if kind in "bUSO" or isinstance(value, bool):
        raise ValueError(f"{name} must be a real number or array of numbers, got {value!r}")
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a real number or array, got {value!r}") from exc


def _random_system(drawn, Ts):
    """(plant, controller, Ts) of a drawn random stage; a Ts given by the user must be its own."""
    if Ts is not None and abs(Ts - drawn.Ts) > 1e-9 * drawn.Ts:
        raise ValueError(f"random stage {drawn.seed} has Ts = {drawn.Ts} s; got Ts = {Ts} s. Leave Ts out")
    return drawn.plant(), drawn.controller(), drawn.Ts


def _check_weight(weight, N: int) -> float | np.ndarray:
    if weight is None:
        return 1.0
    w = _real_array(weight, "weight")
    if w.ndim == 0:
        if not (np.isfinite(w) and w > 0):
            raise ValueError(f"weight must be positive and finite, got {weight}")
        return float(w)
    if w.shape != (N,):
        raise ValueError(f"weight must be a scalar or a vector of the trial length ({N},), got shape {w.shape}"
                         " (a full N x N matrix is not supported: it would not be O(N))")
    if not np.all(np.isfinite(w)) or np.any(w < 0) or not np.any(w > 0):
        raise ValueError("weight entries must be finite, non-negative and not all zero")
    return w


__all__ = ["FlexibleStageEnv", "FreeSignal", "Polynomial", "Rational", "Simulation", "simulation_of"]
