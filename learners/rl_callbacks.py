"""SB3 callbacks of ``ratff train-rl``: the trial log, the evaluation log, atomic checkpoints, the best model.

Imported by :func:`learners.rl_train.train` only when training (it imports stable-baselines3).
"""

from __future__ import annotations

import csv
import math
import os
import time
from pathlib import Path

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from .rl_io import TRIAL_COLUMNS, append_eval_row, save_checkpoint, save_model

__all__ = ["Checkpoints", "EvalLog", "SaveBest", "TrialLog"]


class TrialLog(BaseCallback):
    """Appends every training trial to ``trials.csv`` (flushed each vectorised step) and logs its cost.

    Parameters
    ----------
    path
        The trials log (header written when the file is new or empty).
    wall_offset
        Wall time (s) of the trials already logged by the run being resumed.
    """

    def __init__(self, path: Path, wall_offset: float = 0.0):
        super().__init__()
        self.path = path
        self.wall_offset = wall_offset
        self._fh = None
        self._start = time.perf_counter()

    def _on_training_start(self) -> None:
        new = not self.path.exists() or self.path.stat().st_size == 0
        self._fh = open(self.path, "a", newline="")  # closed by close() at the end of training
        self._writer = csv.writer(self._fh)
        if new:
            self._writer.writerow(TRIAL_COLUMNS)
        self._start = time.perf_counter()

    def _on_step(self) -> bool:
        infos = self.locals["infos"]
        rewards = np.asarray(self.locals["rewards"], dtype=float).reshape(-1)
        base = self.num_timesteps - len(infos)
        wall = self.wall
        for i, info in enumerate(infos):
            nc = float(info["normalized_cost"])
            self._writer.writerow([base + i, i, repr(float(info["cost"])), repr(nc), repr(float(rewards[i])),
                                   f"{wall:.4f}"])
            if np.isfinite(nc) and nc > 0:
                self.logger.record_mean("trial/log10_normalized_cost", math.log10(nc))
        self._fh.flush()
        return True

    def _on_training_end(self) -> None:
        self.close()

    def close(self) -> None:
        """Flush, fsync and close the log (safe to call twice, e.g. after an interrupt)."""
        if self._fh is not None:
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._fh.close()
            self._fh = None

    @property
    def wall(self) -> float:
        """Wall time (s) of the run so far, including the resumed part."""
        return self.wall_offset + time.perf_counter() - self._start


class EvalLog(BaseCallback):
    """After each evaluation: the deterministic policy's raw cost into ``eval.csv`` and TensorBoard."""

    def __init__(self, path: Path, eval_env, trial_log: TrialLog):
        super().__init__()
        self.path = path
        self.eval_env = eval_env
        self.trial_log = trial_log

    def _on_step(self) -> bool:
        costs = [c for part in self.eval_env.env_method("pop_costs") for c in part]
        if not costs:
            return True
        cost, nc, reward = (float(np.mean(x)) for x in zip(*costs, strict=True))
        append_eval_row(self.path, self.num_timesteps, cost, nc, reward, self.trial_log.wall)
        if nc > 0:
            self.logger.record("eval/log10_normalized_cost", math.log10(nc))
        self.logger.record("eval/cost", cost)
        return True


class Checkpoints(BaseCallback):
    """A checkpoint every ``every`` vectorised steps, written atomically (:func:`learners.rl_io.save_checkpoint`;
    with the replay buffer if ``buffer``, keeping only the newest buffer)."""

    def __init__(self, every: int, directory: Path, buffer: bool):
        super().__init__()
        self.every = int(every)
        self.directory = Path(directory)
        self.buffer = bool(buffer)

    def _on_step(self) -> bool:
        if self.n_calls % self.every == 0:
            save_checkpoint(self.model, self.directory, self.num_timesteps, self.buffer)
        return True


class SaveBest(BaseCallback):
    """``callback_on_new_best`` of SB3's EvalCallback: saves ``best_model.zip`` atomically."""

    def __init__(self, path: Path):
        super().__init__()
        self.path = Path(path)

    def _on_step(self) -> bool:
        save_model(self.model, self.path)
        return True
