"""A batched vector env: many trials of the same stage in one numpy call per filter.

Sub-env i behaves like ``FlexibleStageEnv`` reset with seed ``seed + i``: with the same seeds and
actions the batch reproduces the single env trial for trial. Each step is a complete episode (one
trial); the vector env does not autoreset (``AutoresetMode.DISABLED``): ``step`` may be called again
on the same tasks, and ``reset`` draws new ones (for ``reference="random"``) and reseeds.
"""

from __future__ import annotations

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .env import FlexibleStageEnv
from .trial import DIVERGED_VALUE, Task, weighted_cost


class FlexibleStageVectorEnv(VectorEnv):
    """``num_envs`` independent trials per step. Arguments are those of :class:`FlexibleStageEnv`.

    Polynomial bases are fully batched (f = Psi(r) theta for all rows at once); for rational bases
    B(theta)^-1 is applied row by row (each row has its own poles), then the loop filter runs once on
    the whole batch.
    """

    metadata = {"autoreset_mode": AutoresetMode.DISABLED, "render_modes": []}

    def __init__(self, num_envs: int = 1, **kwargs):
        if int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs}")
        kwargs.pop("render_mode", None)
        self.env = FlexibleStageEnv(**kwargs)
        self.num_envs = int(num_envs)
        self.single_action_space = self.env.action_space
        self.single_observation_space = self.env.observation_space
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.Ts, self.basis, self.N = self.env.Ts, self.env.basis, self.env.N
        self._rngs = [seeding.np_random(None)[0] for _ in range(self.num_envs)]
        self._set_tasks(np.repeat(self.env.reference[None, :], self.num_envs, axis=0))

    @property
    def controller(self):
        """The feedback controller C_fb (python-control, discrete at Ts)."""
        return self.env.controller

    def _set_tasks(self, R: np.ndarray) -> None:
        self._task = self.env._runner.prepare(R)

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        if seed is None:
            seeds = [None] * self.num_envs
        elif isinstance(seed, int):
            seeds = [seed + i for i in range(self.num_envs)]
        else:
            if len(seed) != self.num_envs:
                raise ValueError(f"need {self.num_envs} seeds, got {len(seed)}")
            seeds = list(seed)
        self._rngs = [seeding.np_random(s)[0] for s in seeds]
        options = options or {}
        if "reference" in options:
            R = np.asarray(options["reference"], dtype=float)
            if R.ndim == 1:
                R = np.repeat(R[None, :], self.num_envs, axis=0)
            if R.shape != (self.num_envs, self.N) or not np.all(np.isfinite(R)):
                raise ValueError(f"reference must be finite with shape ({self.N},) or ({self.num_envs}, {self.N}), "
                                 f"got {R.shape}")
            self._set_tasks(R.copy())
        elif self.env._random_tasks:
            self._set_tasks(np.stack([self.env._tasks.random(g, self.Ts) for g in self._rngs]))
        zeros = np.zeros((self.num_envs, self.N))
        obs = {"r": self._task.r.copy(), "e": zeros, "y": zeros.copy()}
        return obs, {"feedback_cost": self._task.feedback_cost.copy()}

    def step(self, actions):
        runner = self.env._runner
        thetas = np.asarray(actions, dtype=float)
        if thetas.shape != (self.num_envs, self.basis.n_params):
            raise ValueError(f"actions must have shape ({self.num_envs}, {self.basis.n_params}), got {thetas.shape}")
        for row in thetas:
            self.basis.check_theta(row)
        task = self._task
        with np.errstate(over="ignore", invalid="ignore"):
            if task.SP_Psi_r is not None:
                E = task.Sr - np.einsum("bnk,bk->bn", task.SP_Psi_r, thetas)
            else:
                F = np.stack([runner.feedforward(th, _row(task, i))[0] for i, th in enumerate(thetas)])
                E = task.Sr - runner.loop.SP.apply(F)
            extra = runner.disturbance_error(task.r, self._rngs)
            if extra is not None:
                E = E + extra
            cost = weighted_cost(E, runner.weight)
        finite = np.isfinite(cost) & np.all(np.abs(np.nan_to_num(E, nan=np.inf)) <= DIVERGED_VALUE, axis=-1)
        reward = np.where(finite, np.maximum(-cost / task.feedback_cost, -DIVERGED_VALUE), -DIVERGED_VALUE)
        E = np.clip(np.nan_to_num(E, nan=DIVERGED_VALUE), -DIVERGED_VALUE, DIVERGED_VALUE)
        obs = {"r": task.r.copy(), "e": E, "y": task.r - E}
        info = {"cost": np.where(finite, cost, np.inf), "feedback_cost": task.feedback_cost.copy(),
                "diverged": ~finite}
        ones = np.ones(self.num_envs, dtype=bool)
        return obs, reward, ones, ~ones, info


__all__ = ["FlexibleStageVectorEnv"]


def _row(task: Task, i: int) -> Task:
    """Row i of a batched task as a single task."""
    return Task(task.r[i], task.Sr[i], task.feedback_cost[i], None if task.Psi_r is None else task.Psi_r[i])
