"""A batched vector env: many trials of the same stage per step, filtered together in compiled code.

Sub-env i behaves like ``FlexibleStageEnv`` reset with seed ``seed + i``: with the same seeds and
actions the batch reproduces the single env trial for trial (both run ``TrialRunner.run_batch``), and
equals ``gymnasium.vector.SyncVectorEnv`` over the single env, also with noise, disturbances and
``reference="random"``. Each step is a complete episode (one trial); the vector env does not autoreset
(``AutoresetMode.DISABLED``): ``step`` may be called again on the same tasks, ``reset`` draws new ones
(for ``reference="random"``), and ``reset(options={"reset_mask": mask})`` resets only the rows in mask.

Gymnasium 1.x conventions: ``reset(seed=None)`` keeps each row's generator (rows are seeded once, by
an int seed ``s`` as ``s + i`` or by a list of one seed per row); ``np_random`` and ``np_random_seed``
are tuples of one entry per row, as in ``SyncVectorEnv`` (after ``reset(seed=42)`` the seeds are
``(42, 43, ...)``, and ``reset(seed=None)`` keeps them); info dicts carry every key of the single env's
info with its ``_key`` mask; unknown reset options raise ``ValueError`` as in the single env
(``plant_seed`` too: the rows share one plant). Rendering is not supported: a ``render_mode`` is refused
at construction (render single envs, e.g. through ``SyncVectorEnv``).

Observations: ``e`` and ``y`` (and ``info["f"]``) are arrays of this step, never overwritten while
anyone still holds them: a step writes into the previous step's arrays only when nothing but the env
refers to them any more (CPython reference counts), which spares the page faults of fresh (batch, N)
allocations (at batch 256 and N = 1e5 they cost more than the trials). ``r`` is a read-only array of
the tasks' references (a broadcast view when all rows share one reference), so that a step allocates
at most e, y and f (three (batch, N) float64 arrays) plus cache-sized buffers.
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .env import FlexibleStageEnv, check_options, simulation_of, theta_error
from .inversion import UnitCircleRootError
from .references import validate_reference
from .trial import Task

#: Reset options the vector env understands.
RESET_OPTIONS = ("reference", "reset_mask")


class FlexibleStageVectorEnv(VectorEnv):
    """``num_envs`` independent trials per step. Arguments are those of :class:`FlexibleStageEnv`
    (``render_mode`` must be None).

    Every row has its own theta (its own B(theta)^-1 poles, built for all rows at once) and its own
    generator; the loop filters and the task's regressors are shared, and rows are filtered in
    cache-sized blocks by the compiled kernel of :mod:`ratff_gym.kernels`.
    """

    metadata = {"autoreset_mode": AutoresetMode.DISABLED, "render_modes": []}

    def __init__(self, num_envs: int = 1, **kwargs):
        if (isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer | float)
                or int(num_envs) != num_envs or num_envs < 1):
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        render_mode = kwargs.pop("render_mode", None)
        if render_mode is not None:
            raise ValueError(f"FlexibleStageVectorEnv does not render (render_mode={render_mode!r}); pass "
                             "render_mode=None, or render single envs: gym.make_vec(..., "
                             "vectorization_mode='sync', render_mode=...)")
        self.render_mode = None
        self.env = FlexibleStageEnv(**kwargs)
        self.num_envs = int(num_envs)
        self.single_action_space = self.env.action_space
        self.single_observation_space = self.env.observation_space
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.Ts, self.basis, self.N = self.env.Ts, self.env.basis, self.env.N
        self._rngs: list[np.random.Generator] = []
        self._seeds: list[int] = []  # the seed of each row's generator
        for _ in range(self.num_envs):
            rng, row_seed = seeding.np_random(None)
            self._rngs.append(rng)
            self._seeds.append(int(row_seed))
        self._references: np.ndarray | None = None  # (num_envs, N) when rows have their own tasks
        self._task: Task = simulation_of(self.env).task
        # e, y, f of the last step (or reset): the last observation, and buffers for the next step
        self._buffers = [np.zeros((self.num_envs, self.N)), np.zeros((self.num_envs, self.N)), None]

    @property
    def controller(self):
        """The feedback controller C_fb (python-control, discrete at Ts)."""
        return self.env.controller

    @property
    def weight(self) -> float | np.ndarray:
        """W of the cost ||e||_W^2 (a scalar or a per-sample vector)."""
        return self.env.weight

    @property
    def np_random(self) -> tuple[np.random.Generator, ...]:
        """The rows' generators (row i draws its task, disturbance and noise from ``np_random[i]``)."""
        return tuple(self._rngs)

    @np_random.setter
    def np_random(self, value) -> None:
        raise AttributeError("set the rows' generators by reset(seed=...)")

    @property
    def np_random_seed(self) -> tuple[int, ...]:
        """The seeds of the rows' generators (row i's is ``s + i`` after ``reset(seed=s)``), as in
        ``SyncVectorEnv``; unseeded rows have the random seed they were drawn with."""
        return tuple(self._seeds)

    # ------------------------------------------------------------------ tasks
    def _observed_r(self) -> np.ndarray:
        if self._references is None:
            return np.broadcast_to(self._task.r, (self.num_envs, self.N))
        return self._references

    def _set_references(self, R: np.ndarray | None) -> None:
        """All rows share the env's task (R None) or each row has its own reference (R (num_envs, N))."""
        if R is None:
            self._references, self._task = None, simulation_of(self.env).task
            return
        R = np.array(R, dtype=float)
        self._task = simulation_of(self.env).runner.prepare(R)
        R.flags.writeable = False
        self._references = R

    def _row_seeds(self, seed) -> list:
        if seed is None:
            return [None] * self.num_envs
        if isinstance(seed, int | np.integer) and not isinstance(seed, bool):
            return [int(seed) + i for i in range(self.num_envs)]
        seeds = list(seed)
        if len(seeds) != self.num_envs:
            raise ValueError(f"seed must be None, an int or a list of {self.num_envs} seeds (one per row), "
                             f"got {len(seeds)} seeds")
        return seeds

    def _reset_mask(self, options: dict) -> np.ndarray:
        if "reset_mask" not in options:
            return np.ones(self.num_envs, dtype=bool)
        mask = options["reset_mask"]
        if not isinstance(mask, np.ndarray):
            raise TypeError(f"options['reset_mask'] must be a numpy array, got {type(mask).__name__}")
        if mask.shape != (self.num_envs,):
            raise ValueError(f"options['reset_mask'] must have shape ({self.num_envs},), got {mask.shape}")
        if mask.dtype != np.bool_:
            raise TypeError(f"options['reset_mask'] must have dtype bool, got {mask.dtype}")
        if not np.any(mask):
            raise ValueError("options['reset_mask'] must contain at least one True value (the rows to reset)")
        return mask

    def _reference_option(self, value) -> np.ndarray:
        R = np.asarray(value)
        if R.ndim == 2:
            if R.shape != (self.num_envs, self.N):
                raise ValueError(f"reference must have shape ({self.N},) or ({self.num_envs}, {self.N}), "
                                 f"got {R.shape}")
            return np.stack([validate_reference(row) for row in R])
        r = validate_reference(R)
        if r.size != self.N:
            raise ValueError(f"reference has {r.size} samples but this env's trials have N = {self.N}; "
                             "make a new env for another trial length")
        return np.broadcast_to(r, (self.num_envs, self.N))

    # ------------------------------------------------------------------ Gymnasium API
    def reset(self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None):
        """Reset the rows (all, or those of ``options["reset_mask"]``): seed them (see the module doc) and,
        for ``reference="random"`` or the ``reference`` option, give them new tasks.

        Parameters
        ----------
        seed : int, list of int or None, optional
            None keeps each row's generator; an int s seeds row i with s + i; a list gives one seed (or None)
            per row.
        options : dict or None, optional
            ``"reference"``: one reference (m) of N samples for all rows or one per row, shape (num_envs, N);
            ``"reset_mask"``: bool array of shape (num_envs,) selecting the rows to reset. Other keys are refused.

        Returns
        -------
        dict
            Observation: "r" (m, read-only), "e" and "y" (m; zero in the reset rows), each of shape (num_envs, N).
        dict
            Info with "feedback_cost" per row (0 in rows not reset) and its mask "_feedback_cost".

        Raises
        ------
        ValueError
            For an unknown option, a bad seed list, a reset mask of the wrong shape or invalid references.
        TypeError
            For a reset mask that is not a bool numpy array.
        """
        options = check_options(options)
        if "plant_seed" in options:
            raise ValueError("reset option 'plant_seed' is not supported by FlexibleStageVectorEnv: its rows share "
                             "one plant; make a new vector env with plant_seed=k, or rows on different stages with "
                             "gym.make_vec(..., vectorization_mode='sync')")
        unknown = set(options) - set(RESET_OPTIONS)
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; supported: {list(RESET_OPTIONS)}")
        mask = self._reset_mask(options)
        seeds = self._row_seeds(seed)
        R_new = self._reference_option(options["reference"]) if "reference" in options else None
        for i in np.flatnonzero(mask):
            if seeds[i] is not None:
                self._rngs[i], row_seed = seeding.np_random(seeds[i])
                self._seeds[i] = int(row_seed)
        if R_new is not None or simulation_of(self.env).random_tasks:
            R = np.array(self._observed_r())
            for i in np.flatnonzero(mask):
                R[i] = R_new[i] if R_new is not None else simulation_of(self.env).tasks.random(self._rngs[i], self.Ts)
            self._set_references(R)
        elif self._references is not None and np.all(mask):
            self._set_references(None)
        last_e, last_y = self._buffers[0].copy(), self._buffers[1].copy()
        last_e[mask] = 0.0
        last_y[mask] = 0.0
        self._buffers = [last_e, last_y, None]
        obs = {"r": self._observed_r(), "e": last_e.copy(), "y": last_y.copy()}
        feedback = np.zeros(self.num_envs)
        feedback[mask] = np.broadcast_to(np.asarray(self._task.feedback_cost, dtype=float), (self.num_envs,))[mask]
        return obs, {"feedback_cost": feedback, "_feedback_cost": mask.copy()}

    def step(self, actions):
        """One trial per row; returns batched (obs, reward, terminated, truncated, info).

        Parameters
        ----------
        actions : numpy.ndarray
            Feedforward parameters, shape (num_envs, n_params), in the basis' units.

        Returns
        -------
        dict
            Observation: "r", "e" and "y" (m), each of shape (num_envs, N).
        numpy.ndarray
            Rewards -J/J_fb, shape (num_envs,).
        numpy.ndarray
            terminated, all True.
        numpy.ndarray
            truncated, all False.
        dict
            The single env's info keys as arrays of one entry per row, each with its "_key" mask.

        Raises
        ------
        ValueError
            For complex actions, a wrong shape or non-finite entries (naming the row).
        """
        thetas = np.asarray(actions)
        if np.iscomplexobj(thetas):
            raise ValueError("actions must be real, got a complex array")
        try:
            thetas = thetas.astype(float)
        except (TypeError, ValueError):
            raise ValueError(f"actions must be numeric, got an array of dtype {thetas.dtype}") from None
        if thetas.shape != (self.num_envs, self.basis.n_params):
            raise ValueError(f"actions must have shape ({self.num_envs}, {self.basis.n_params}), got {thetas.shape}")
        if not np.all(np.isfinite(thetas)):
            row = int(np.flatnonzero(~np.all(np.isfinite(thetas), axis=1))[0])
            try:
                self.basis.check_theta(thetas[row])
            except ValueError as err:
                raise ValueError(f"actions row {row}: {err}") from None
        try:
            result = simulation_of(self.env).runner.run_batch(thetas, self._task, self._rngs, self._free_buffers())
        except UnitCircleRootError as exc:
            raise theta_error(exc, self._unit_circle_row(thetas)) from None
        self._buffers = [result.e, result.y, result.info["f"]]
        obs = {"r": self._observed_r(), "e": result.e, "y": result.y}
        info = {}
        ones = np.ones(self.num_envs, dtype=bool)
        for key, value in result.info.items():
            info[key], info[f"_{key}"] = value, ones.copy()
        return obs, result.reward, ones, ~ones, info

    def _unit_circle_row(self, thetas: np.ndarray) -> int | None:
        """The first row whose 1/B(theta) has a pole on the unit circle (None if no row's alone has)."""
        if not hasattr(self.basis, "inverse_denominator"):
            return None
        for row, theta in enumerate(thetas):
            try:
                self.basis.inverse_denominator(theta)
            except UnitCircleRootError:
                return row
        return None

    def _free_buffers(self) -> tuple | None:
        """The last step's e, y, f when only this env refers to them (2 = the list's reference and
        getrefcount's argument), else None (new arrays are allocated)."""
        bufs = self._buffers
        if bufs[2] is None or any(sys.getrefcount(bufs[i]) != 2 for i in range(3)):
            return None
        return bufs[0], bufs[1], bufs[2]

    def render(self):
        """Not supported (see the class doc): returns None."""
        return None


__all__ = ["FlexibleStageVectorEnv"]
