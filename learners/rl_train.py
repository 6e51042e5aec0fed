"""``ratff train-rl``: train a stable-baselines3 agent (SAC, TD3 or PPO) on the feedforward env.

One env step is one trial, so SB3's timesteps are trials. Training writes into ``--out``:

- ``trials.csv``: every training trial (``trial`` 0-based and contiguous, ``env``, raw ``cost`` (m^2),
  ``normalized_cost``, the learning ``reward`` and cumulative ``wall_s``), appended and flushed after every
  vectorised step; these are the trials the algorithm used, exploration included.
- ``eval.csv``: the deterministic policy (no exploration) measured every ``--eval-every`` trials on a
  separate, separately seeded env by SB3's ``EvalCallback`` (``trials`` used so far, raw ``cost``,
  ``normalized_cost``). Evaluation trials are measurements, not learning data, and are not counted.
- ``checkpoints/model_<trials>_steps.zip`` every ``--checkpoint-every`` trials (with the replay buffer of
  off-policy algorithms; only the newest buffer is kept), and a final one. ``--resume`` loads the newest
  checkpoint (and buffer), cuts ``trials.csv``/``eval.csv`` back to it and continues the trial count
  (``reset_num_timesteps=False``) up to ``--trials`` in total: the CSV stays contiguous, no trial is
  counted twice. The checkpoint's hyperparameters and action map are used (YAML changes do not apply).
  Ctrl-C saves a checkpoint at the current trial first (the replay buffer may then miss the last
  vectorised step's transitions). A resumed run draws fresh, seeded random streams (seed + trials done):
  it is reproducible but not bit-identical to an uninterrupted run. Without any checkpoint, --resume
  starts over (the trials logged before the crash are discarded).
- ``model.zip`` (final), ``best_model.zip`` (best evaluation), ``tb/`` (TensorBoard), ``run.json``.

Reproducibility: the same seed, algorithm, hyperparameters, --n-envs and machine give the same trials
(SB3's ``set_random_seed``, seeded vec envs, ``torch.use_deterministic_algorithms`` while training, CPU).
"""

from __future__ import annotations

import argparse
import copy
import csv
import io
import json
import math
import os
import platform
import re
import sys
import time
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from .files import atomic_write_text
from .rl import WrapperOptions, _algo_class, wrap_for_sb3

ALGOS = ("sac", "td3", "ppo")
OFF_POLICY = frozenset({"sac", "td3"})
DEFAULT_ENV_ID = "ratff_gym/FlexibleStage-v0"
#: Keys of a YAML entry that are not keyword arguments of the algorithm.
SPECIAL_KEYS = ("n_timesteps", "n_envs", "noise_type", "noise_std", "wrapper_kwargs", "env_kwargs")
TRIAL_COLUMNS = ("trial", "env", "cost", "normalized_cost", "reward", "wall_s")
EVAL_COLUMNS = ("trials", "cost", "normalized_cost", "reward", "wall_s")
_CKPT = re.compile(r"^model_(\d+)_steps\.zip$")


# ---------------------------------------------------------------------------------------------- config
def default_config_path() -> Path:
    """The packaged YAML of hyperparameters (``learners/config/rl_hyperparams.yaml``)."""
    return Path(str(resources.files("learners").joinpath("config", "rl_hyperparams.yaml")))


def load_hyperparams(algo: str, env_id: str = DEFAULT_ENV_ID, path: str | os.PathLike | None = None) -> dict:
    """The hyperparameters of ``algo`` for ``env_id``: the algorithm's ``default`` entry updated with the
    env id's entry (mappings merged one level deep)."""
    import yaml

    path = Path(path) if path is not None else default_config_path()
    with open(path) as fh:
        data = yaml.safe_load(fh) or {}
    if algo not in data:
        raise ValueError(f"{path} has no entry for algorithm {algo!r} (has {sorted(data)})")
    section = data[algo] or {}
    if env_id not in section and "default" not in section:
        raise ValueError(f"{path} has neither {env_id!r} nor 'default' under {algo!r}")
    merged: dict[str, Any] = {}
    for key in ("default", env_id):
        for k, v in (section.get(key) or {}).items():
            merged[k] = {**merged[k], **v} if isinstance(v, dict) and isinstance(merged.get(k), dict) else v
    return merged


def _schedule(value):
    """The zoo's "lin_<x>" learning rate (linear decay to 0) or a number."""
    if isinstance(value, str) and value.startswith("lin_"):
        start = float(value[4:])
        return _Linear(start)
    return float(value) if isinstance(value, str) else value


@dataclass(frozen=True)
class _Linear:
    start: float

    def __call__(self, progress_remaining: float) -> float:
        return progress_remaining * self.start


def algorithm_kwargs(algo: str, hyperparams: dict, n_actions: int) -> dict:
    """Keyword arguments of the SB3 algorithm from a YAML entry (special keys removed, action noise and
    learning-rate schedules built)."""
    kwargs = copy.deepcopy({k: v for k, v in hyperparams.items() if k not in SPECIAL_KEYS})  # SB3 edits dicts
    kwargs.setdefault("policy", "MlpPolicy")
    for key in ("learning_rate", "clip_range"):
        if key in kwargs:
            kwargs[key] = _schedule(kwargs[key])
    noise_type = hyperparams.get("noise_type")
    if noise_type is not None:
        if algo not in ("td3", "ddpg"):
            raise ValueError(f"noise_type is for TD3/DDPG, not {algo}")
        from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

        std = float(hyperparams.get("noise_std", 0.1)) * np.ones(n_actions)
        if noise_type == "normal":
            kwargs["action_noise"] = NormalActionNoise(np.zeros(n_actions), std)
        elif noise_type == "ornstein-uhlenbeck":
            kwargs["action_noise"] = OrnsteinUhlenbeckActionNoise(np.zeros(n_actions), std)
        else:
            raise ValueError(f"unknown noise_type {noise_type!r}; use 'normal' or 'ornstein-uhlenbeck'")
    return kwargs


# ---------------------------------------------------------------------------------------------- envs
@dataclass(frozen=True)
class EnvFactory:
    """A picklable ``gym.make(env_id, **env_kwargs)`` (for SubprocVecEnv)."""

    env_id: str
    env_kwargs: dict = field(default_factory=dict)

    def __call__(self) -> gym.Env:
        import ratff_gym  # noqa: F401  (registers the envs in subprocesses)

        return gym.make(self.env_id, **self.env_kwargs)


class CostMemory(gym.Wrapper):
    """Remembers the raw cost of every finished trial (read by the evaluation log)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.costs: list[tuple[float, float, float]] = []

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.costs.append((float(info["cost"]), float(info["normalized_cost"]), float(reward)))
        return obs, reward, terminated, truncated, info

    def pop_costs(self) -> list[tuple[float, float, float]]:
        """The costs recorded since the last call."""
        out, self.costs = self.costs, []
        return out


@dataclass(frozen=True)
class _Wrap:
    options: dict
    memory: bool = False

    def __call__(self, env: gym.Env) -> gym.Env:
        wrapped = wrap_for_sb3(env, **self.options)
        return CostMemory(wrapped) if self.memory else wrapped


def make_vec(env_id: str, env_kwargs: dict, wrapper_kwargs: dict, n_envs: int, seed: int | None,
             vec_env: str = "dummy", memory: bool = False):
    """SB3's own vectorised env: ``make_vec_env`` of the raw env, each copy in a ``Monitor`` (which sees
    the raw reward) and then :func:`learners.rl.wrap_for_sb3`; copy i is seeded with seed + i."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    cls = {"dummy": DummyVecEnv, "subproc": SubprocVecEnv}[vec_env]
    return make_vec_env(EnvFactory(env_id, dict(env_kwargs)), n_envs=n_envs, seed=seed, vec_env_cls=cls,
                        wrapper_class=_Wrap(dict(wrapper_kwargs), memory))


# ---------------------------------------------------------------------------------------------- files
def _atomic_rows(path: Path, columns, rows) -> None:
    buf = io.StringIO()
    writer = csv.writer(buf)
    writer.writerow(columns)
    writer.writerows(rows)
    atomic_write_text(path, buf.getvalue())


def read_csv(path: str | os.PathLike) -> list[dict[str, float]]:
    """Rows of a trials/eval CSV as floats (empty list when the file does not exist)."""
    path = Path(path)
    if not path.exists():
        return []
    with open(path, newline="") as fh:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(fh)]


def _truncate(path: Path, columns, key: str, limit: int) -> float:
    """Keep the rows with row[key] < limit (atomic rewrite); returns the last kept wall_s (0 if none)."""
    rows = [r for r in read_csv(path) if r[key] < limit]
    if path.exists():
        _atomic_rows(path, columns, [[_fmt(r[c]) for c in columns] for r in rows])
    return rows[-1]["wall_s"] if rows else 0.0


def _fmt(v) -> str:
    if isinstance(v, float) and v.is_integer() and abs(v) < 2**53:
        return str(int(v))
    return repr(float(v)) if isinstance(v, float | np.floating) else str(v)


def latest_checkpoint(directory: str | os.PathLike) -> tuple[int, Path, Path | None] | None:
    """(trials, model zip, replay buffer or None) of the newest checkpoint in ``directory``."""
    directory = Path(directory)
    if not directory.is_dir():
        return None
    found = [(int(m.group(1)), p) for p in directory.iterdir() if (m := _CKPT.match(p.name))]
    if not found:
        return None
    steps, path = max(found)
    buffer = directory / f"model_replay_buffer_{steps}_steps.pkl"
    return steps, path, buffer if buffer.exists() else None


# ---------------------------------------------------------------------------------------------- callbacks
def _callbacks():
    from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback

    class TrialLog(BaseCallback):
        """Appends every training trial to ``trials.csv`` (flushed each step) and logs its cost."""

        def __init__(self, path: Path, wall_offset: float = 0.0):
            super().__init__()
            self.path = path
            self.wall_offset = wall_offset
            self._fh = None

        def _on_training_start(self) -> None:
            new = not self.path.exists() or self.path.stat().st_size == 0
            self._fh = open(self.path, "a", newline="")  # closed in _on_training_end
            self._writer = csv.writer(self._fh)
            if new:
                self._writer.writerow(TRIAL_COLUMNS)
            self._start = time.perf_counter()

        def _on_step(self) -> bool:
            infos = self.locals["infos"]
            rewards = np.asarray(self.locals["rewards"], dtype=float).reshape(-1)
            base = self.num_timesteps - len(infos)
            wall = self.wall_offset + time.perf_counter() - self._start
            for i, info in enumerate(infos):
                nc = float(info["normalized_cost"])
                self._writer.writerow([base + i, i, repr(float(info["cost"])), repr(nc), repr(float(rewards[i])),
                                       f"{wall:.4f}"])
                if np.isfinite(nc) and nc > 0:
                    self.logger.record_mean("trial/log10_normalized_cost", math.log10(nc))
            self._fh.flush()
            return True

        def _on_training_end(self) -> None:
            if self._fh is not None:
                self._fh.flush()
                os.fsync(self._fh.fileno())
                self._fh.close()
                self._fh = None

        @property
        def wall(self) -> float:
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
            write_eval_row(self.path, self.num_timesteps, cost, nc, reward, self.trial_log.wall)
            if nc > 0:
                self.logger.record("eval/log10_normalized_cost", math.log10(nc))
            self.logger.record("eval/cost", cost)
            return True

    class PrunedCheckpoint(CheckpointCallback):
        """SB3's CheckpointCallback that keeps only the newest replay buffer."""

        def _on_step(self) -> bool:
            result = super()._on_step()
            if self.save_replay_buffer and self.n_calls % self.save_freq == 0:
                _prune_buffers(Path(self.save_path))
            return result

    return TrialLog, EvalLog, PrunedCheckpoint


def write_eval_row(path: Path, trials: int, cost: float, nc: float, reward: float, wall: float) -> None:
    """Append one evaluation row (header when the file is new)."""
    new = not path.exists() or path.stat().st_size == 0
    with open(path, "a", newline="") as fh:
        writer = csv.writer(fh)
        if new:
            writer.writerow(EVAL_COLUMNS)
        writer.writerow([int(trials), repr(cost), repr(nc), repr(reward), f"{wall:.4f}"])
        fh.flush()
        os.fsync(fh.fileno())


def _prune_buffers(directory: Path) -> None:
    latest = latest_checkpoint(directory)
    keep = latest[2] if latest else None
    for p in directory.glob("model_replay_buffer_*_steps.pkl"):
        if p != keep:
            p.unlink(missing_ok=True)


# ---------------------------------------------------------------------------------------------- training
@dataclass
class TrainResult:
    """What a training run produced."""

    model: Any
    out: Path
    trials: int
    wall_s: float
    interrupted: bool = False

    @property
    def trials_csv(self) -> Path:
        return self.out / "trials.csv"

    @property
    def eval_csv(self) -> Path:
        return self.out / "eval.csv"


def train(algo: str, trials: int | None, out: str | os.PathLike, seed: int = 0, n_envs: int | None = None,
          resume: bool = False, env_id: str = DEFAULT_ENV_ID, env_kwargs: dict | None = None,
          config: str | os.PathLike | None = None, overrides: dict | None = None, checkpoint_every: int = 2000,
          eval_every: int = 500, eval_episodes: int = 1, progress: bool = True, vec_env: str = "dummy",
          tensorboard: bool = True, verbose: int = 0, torch_threads: int | None = 1) -> TrainResult:
    """Train ``algo`` for ``trials`` trials in total (see the module docstring for what is written).

    ``torch_threads``: torch's CPU threads while training (restored afterwards; None leaves it). One is the
    default: the networks are small, and with two threads on a busy two-core machine a SAC update took
    168 ms instead of 25 ms (measured), because the threads wait for each other."""
    import torch as th
    from stable_baselines3.common.callbacks import CallbackList, EvalCallback
    from stable_baselines3.common.utils import set_random_seed

    algo = algo.lower()
    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    hp = load_hyperparams(algo, env_id, config)
    hp.update(overrides or {})
    trials = int(trials if trials is not None else hp.get("n_timesteps", 20000))
    n_envs = int(n_envs if n_envs is not None else hp.get("n_envs", 1))
    if trials < 1 or n_envs < 1:
        raise ValueError(f"need trials >= 1 and n_envs >= 1, got {trials}, {n_envs}")
    env_kwargs = {**(hp.get("env_kwargs") or {}), **(env_kwargs or {})}
    wrapper_kwargs = WrapperOptions.from_dict(hp.get("wrapper_kwargs")).to_dict()
    out = Path(out)
    ckpt_dir = out / "checkpoints"
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    trials_csv, eval_csv = out / "trials.csv", out / "eval.csv"
    cls = _algo_class(algo)

    previous = th.are_deterministic_algorithms_enabled(), th.get_num_threads()
    th.use_deterministic_algorithms(True)
    if torch_threads is not None:
        th.set_num_threads(int(torch_threads))
    try:
        latest = latest_checkpoint(ckpt_dir) if resume else None
        if not resume and (trials_csv.exists() or latest_checkpoint(ckpt_dir)):
            raise FileExistsError(f"{out} already holds a training run; pass --resume to continue it or "
                                  "choose another --out")
        if resume and latest is None:  # nothing to resume from: trials logged before the crash are lost
            trials_csv.unlink(missing_ok=True)
            eval_csv.unlink(missing_ok=True)
        done = latest[0] if latest else 0
        if latest:  # a resumed run keeps the action map and features it was trained with
            wrapper_kwargs = _saved_attribute(latest[1], "ratff_wrapper") or wrapper_kwargs
        wall_offset = 0.0
        run_seed = seed + done  # a resumed run continues with fresh (but seeded) random streams
        set_random_seed(run_seed)
        env = make_vec(env_id, env_kwargs, wrapper_kwargs, n_envs, run_seed, vec_env)
        eval_env = make_vec(env_id, env_kwargs, wrapper_kwargs, 1, seed + 10_000 + done, "dummy", memory=True)
        tb = str(out / "tb") if tensorboard else None
        if latest:
            model = cls.load(str(latest[1]), env=env, device="cpu", tensorboard_log=tb, print_system_info=False)
            if latest[2] is not None and algo in OFF_POLICY:
                model.load_replay_buffer(str(latest[2]))
            model.set_random_seed(run_seed)
            wall_offset = _truncate(trials_csv, TRIAL_COLUMNS, "trial", done)
            _truncate(eval_csv, EVAL_COLUMNS, "trials", done + 1)
        else:
            kwargs = algorithm_kwargs(algo, hp, env.action_space.shape[0])
            model = cls(env=env, seed=seed, device="cpu", tensorboard_log=tb, verbose=verbose, **kwargs)
        model.ratff_wrapper = wrapper_kwargs  # saved with every checkpoint: RLAgent.load rebuilds the map
        model.ratff_env = {"env_id": env_id, "env_kwargs": env_kwargs}
        model.ratff_algo = algo
        _write_run_json(out, algo, trials, seed, n_envs, env_id, env_kwargs, hp, done)
        remaining = trials - done
        if remaining <= 0:
            return TrainResult(model, out, done, wall_offset)

        TrialLog, EvalLog, PrunedCheckpoint = _callbacks()
        trial_log = TrialLog(trials_csv, wall_offset)
        eval_log = EvalLog(eval_csv, eval_env, trial_log)
        evaluation = EvalCallback(eval_env, callback_after_eval=eval_log, n_eval_episodes=eval_episodes,
                                  eval_freq=max(eval_every // n_envs, 1), best_model_save_path=str(out),
                                  log_path=str(out / "eval"), deterministic=True, verbose=0)
        checkpoint = PrunedCheckpoint(max(checkpoint_every // n_envs, 1), str(ckpt_dir), name_prefix="model",
                                      save_replay_buffer=algo in OFF_POLICY)
        interrupted = False
        try:
            model.learn(total_timesteps=remaining, callback=CallbackList([trial_log, evaluation, checkpoint]),
                        reset_num_timesteps=not latest, tb_log_name=algo.upper(), progress_bar=progress,
                        log_interval=max(250 // n_envs, 1) if algo in OFF_POLICY else 1)
        except KeyboardInterrupt:
            interrupted = True
            trial_log._on_training_end()
        final = int(model.num_timesteps)
        logged = len(read_csv(trials_csv))
        if not interrupted or logged == final:
            # an interrupt between a step and its log would leave a gap: then resume from the last checkpoint
            _save_checkpoint(model, ckpt_dir, final, algo in OFF_POLICY)
        _truncate(trials_csv, TRIAL_COLUMNS, "trial", final)
        wall = trial_log.wall
        if not interrupted:
            last = read_csv(eval_csv)
            if not last or int(last[-1]["trials"]) != final:
                _final_evaluation(model, eval_env, eval_csv, final, wall)
            model.save(str(out / "model.zip"))
        env.close()
        eval_env.close()
        return TrainResult(model, out, final, wall, interrupted)
    finally:
        th.use_deterministic_algorithms(previous[0])
        th.set_num_threads(previous[1])


def _saved_attribute(path: Path, name: str):
    """A JSON attribute saved with an SB3 model zip (None if absent)."""
    import zipfile

    with zipfile.ZipFile(path) as zf:
        return json.loads(zf.read("data").decode()).get(name)


def _save_checkpoint(model, directory: Path, steps: int, buffer: bool) -> None:
    model.save(str(directory / f"model_{steps}_steps.zip"))
    if buffer:
        model.save_replay_buffer(str(directory / f"model_replay_buffer_{steps}_steps.pkl"))
        _prune_buffers(directory)


def _final_evaluation(model, eval_env, path: Path, trials: int, wall: float) -> None:
    from stable_baselines3.common.evaluation import evaluate_policy

    eval_env.env_method("pop_costs")
    evaluate_policy(model, eval_env, n_eval_episodes=1, deterministic=True)
    costs = [c for part in eval_env.env_method("pop_costs") for c in part]
    if costs:
        cost, nc, reward = (float(np.mean(x)) for x in zip(*costs, strict=True))
        write_eval_row(path, trials, cost, nc, reward, wall)


def _write_run_json(out: Path, algo, trials, seed, n_envs, env_id, env_kwargs, hp, done) -> None:
    import stable_baselines3
    import torch

    info = {"algo": algo, "trials": trials, "seed": seed, "n_envs": n_envs, "env_id": env_id,
            "env_kwargs": env_kwargs, "hyperparams": {k: (str(v) if not isinstance(v, int | float | str | bool |
                                                                                       list | dict | None) else v)
                                                      for k, v in hp.items()},
            "resumed_from": done, "python": sys.version.split()[0], "platform": platform.platform(),
            "stable_baselines3": stable_baselines3.__version__, "torch": torch.__version__,
            "torch_threads": torch.get_num_threads()}
    atomic_write_text(out / "run.json", json.dumps(info, indent=2, default=str))


# ---------------------------------------------------------------------------------------------- command
def _override(text: str) -> tuple[str, Any]:
    import yaml

    if "=" not in text:
        raise argparse.ArgumentTypeError(f"hyperparameter override must be KEY=VALUE, got {text!r}")
    key, value = text.split("=", 1)
    return key.strip(), yaml.safe_load(value)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``ratff train-rl``."""
    parser.add_argument("--algo", choices=ALGOS, default="sac", help="SB3 algorithm (default: sac)")
    parser.add_argument("--trials", type=int, default=None,
                        help="total training trials (env steps), counting those before a --resume "
                             "(default: n_timesteps of the YAML entry)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    parser.add_argument("--n-envs", type=int, default=None, help="parallel envs (SB3 vec env; default 1)")
    parser.add_argument("--out", required=True, help="output folder (CSV, checkpoints, TensorBoard logs)")
    parser.add_argument("--resume", action="store_true", help="continue from the newest checkpoint in --out")
    parser.add_argument("--env", default=DEFAULT_ENV_ID, help=f"Gymnasium env id (default: {DEFAULT_ENV_ID})")
    parser.add_argument("--noise-std", type=float, default=None, help="measurement noise of the env (m)")
    parser.add_argument("--random-tasks", action="store_true", help="a new random reference every trial")
    parser.add_argument("--config", default=None, help="hyperparameter YAML (default: the packaged one)")
    parser.add_argument("--hyperparam", "-p", action="append", type=_override, default=[], metavar="KEY=VALUE",
                        help="override a hyperparameter (YAML value), e.g. -p learning_rate=1e-3")
    parser.add_argument("--checkpoint-every", type=int, default=2000, help="trials between checkpoints")
    parser.add_argument("--eval-every", type=int, default=500, help="trials between evaluations")
    parser.add_argument("--eval-episodes", type=int, default=1, help="trials per evaluation")
    parser.add_argument("--vec-env", choices=("dummy", "subproc"), default="dummy", help="SB3 vec env class")
    parser.add_argument("--torch-threads", type=int, default=1, help="torch CPU threads (default: 1)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--no-tensorboard", action="store_true", help="no TensorBoard logs")
    parser.add_argument("--verbose", type=int, default=0, help="SB3 verbosity")


def default_args(**overrides) -> argparse.Namespace:
    """The ``train-rl`` options with their defaults, updated with ``overrides`` (option names with
    underscores, e.g. ``default_args(algo="sac", trials=3000, seed=1, out="runs/sac", resume=True)``), for
    calling :func:`run` from code. ``out`` is required."""
    parser = argparse.ArgumentParser(add_help=False)
    add_arguments(parser)
    for action in parser._actions:
        action.required = False
    args = parser.parse_args([])
    unknown = set(overrides) - set(vars(args))
    if unknown:
        raise TypeError(f"unknown train-rl options {sorted(unknown)}")
    vars(args).update(overrides)
    if not args.out:
        raise ValueError("default_args needs out=... (the output folder)")
    return args


def run(args: argparse.Namespace) -> int:
    """Run ``ratff train-rl``; returns the exit status (0 done, 1 error, 130 interrupted)."""
    env_kwargs: dict[str, Any] = {}
    if args.noise_std is not None:
        env_kwargs["noise_std"] = args.noise_std
    if args.random_tasks:
        env_kwargs["reference"] = "random"
    try:
        result = train(args.algo, args.trials, args.out, seed=args.seed, n_envs=args.n_envs, resume=args.resume,
                       env_id=args.env, env_kwargs=env_kwargs, config=args.config, overrides=dict(args.hyperparam),
                       checkpoint_every=args.checkpoint_every, eval_every=args.eval_every,
                       eval_episodes=args.eval_episodes, progress=not args.no_progress, vec_env=args.vec_env,
                       tensorboard=not args.no_tensorboard, verbose=args.verbose,
                       torch_threads=args.torch_threads)
    except (ValueError, FileExistsError, OSError) as exc:
        print(f"ratff train-rl: error: {exc}", file=sys.stderr)
        return 1
    rows = read_csv(result.eval_csv)
    if result.interrupted:
        print(f"interrupted after {result.trials} trials; checkpoint saved in {result.out / 'checkpoints'} "
              "(continue with --resume)", file=sys.stderr)
        return 130
    summary = f"{args.algo}: {result.trials} trials in {result.wall_s:.0f} s"
    if rows:
        summary += f"; deterministic policy: cost {rows[-1]['cost']:.3g} m^2 " \
                   f"(normalised {rows[-1]['normalized_cost']:.3g})"
    print(summary)
    print(f"model: {result.out / 'model.zip'}; trials: {result.trials_csv}; eval: {result.eval_csv}")
    return 0


__all__ = ["ALGOS", "DEFAULT_ENV_ID", "TrainResult", "add_arguments", "algorithm_kwargs", "default_args",
           "default_config_path",
           "latest_checkpoint", "load_hyperparams", "make_vec", "read_csv", "run", "train"]
