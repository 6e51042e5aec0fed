"""``ratff train-rl``'s training run: train a stable-baselines3 agent (SAC, TD3 or PPO) on the feedforward env.

One env step is one trial, so SB3's timesteps are trials. ``env_id="iterative"`` (``--env iterative``) trains on
``ratff_gym/IterativeTuning-v0`` with the YAML's env_kwargs (a new stage of the random family per task) through
:class:`learners.rl_iterative.IterativeFeatures`: there an episode is one task, its first trial (feedback
only) runs inside the wrapper's reset and is not counted, and ``eval.csv`` averages the trials of an episode.
Training writes into ``out`` (and holds a lock on
it: a second run into the same folder is refused):

- ``trials.csv``: every training trial (``trial`` 0-based and contiguous, ``env``, raw ``cost`` (m^2),
  ``normalized_cost``, the learning ``reward`` and cumulative ``wall_s``), appended and flushed after every
  vectorised step; these are the trials the algorithm used, exploration included.
- ``eval.csv``: the deterministic policy (no exploration) measured every ``eval_every`` trials on a
  separate, separately seeded env by SB3's ``EvalCallback`` (``trials`` used so far, raw ``cost``,
  ``normalized_cost``). Evaluation trials are measurements, not learning data, and are not counted.
- ``checkpoints/model_<trials>_steps.zip`` every ``checkpoint_every`` trials (with the replay buffer of
  off-policy algorithms; only the newest buffer is kept), and a final one, each written atomically
  (temporary name, fsync, rename; a kill -9 while a checkpoint is written leaves the previous ones whole).
  ``resume`` loads the newest complete checkpoint (and buffer), repairs ``trials.csv``/``eval.csv`` and cuts
  them back to it (:func:`learners.rl_io.prepare_log`, which says what was damaged) and continues the trial
  count (``reset_num_timesteps=False``) up to ``trials`` in total: the CSV stays contiguous, no trial is
  counted twice. The checkpoint's hyperparameters and action map are used (YAML changes do not apply).
  Ctrl-C saves a checkpoint at the current trial first (the replay buffer may then miss the last
  vectorised step's transitions). A resumed run draws fresh, seeded random streams (seed + trials done):
  it is reproducible but not bit-identical to an uninterrupted run. Without any checkpoint, ``resume``
  starts over (the trials logged before the crash are discarded).
- ``model.zip`` (final), ``best_model.zip`` (best evaluation), ``tb/`` (TensorBoard), ``run.json``.

Security: resuming loads the checkpoint zip and replay buffer with (cloud)pickle, which runs code of
whoever wrote them; resume only runs you trust.

Reproducibility: the same seed, algorithm, hyperparameters, n_envs and machine give the same trials
(SB3's ``set_random_seed``, seeded vec envs, ``torch.use_deterministic_algorithms`` while training, CPU).

The job is split over modules: :mod:`learners.rl_algos` (which algorithms), :mod:`learners.rl_config`
(hyperparameters), :mod:`learners.rl_envs` (envs), :mod:`learners.rl_io` (logs, checkpoints),
:mod:`learners.rl_callbacks` (SB3 callbacks) and :mod:`learners.rl_cli` (the command); this module runs
the training. The names of the command (``add_arguments``, ``default_args``, ``run``) are re-exported here.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ratff_gym.files import OutputLock

from .rl_algos import OFF_POLICY, TRAINABLE, algorithm_class
from .rl_config import DEFAULT_ENV_ID, algorithm_kwargs, load_hyperparams, resolve_env_id
from .rl_envs import check_env_id, make_vec, wrapper_options
from .rl_io import (
    EVAL_COLUMNS,
    TRIAL_COLUMNS,
    append_eval_row,
    latest_checkpoint,
    load_replay_buffer,
    prepare_log,
    read_csv,
    remove_temporaries,
    save_checkpoint,
    save_model,
    saved_attribute,
    write_run_json,
)

#: The algorithms ``train`` accepts (kept under its old name).
ALGOS = TRAINABLE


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


def _positive(name: str, value, allow_none: bool = False) -> None:
    if value is None and allow_none:
        return
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")


def train(algo: str, trials: int | None, out: str | os.PathLike, seed: int = 0, n_envs: int | None = None,
          resume: bool = False, env_id: str = DEFAULT_ENV_ID, env_kwargs: dict | None = None,
          config: str | os.PathLike | None = None, overrides: dict | None = None, checkpoint_every: int = 2000,
          eval_every: int = 500, eval_episodes: int = 1, progress: bool = True, vec_env: str = "dummy",
          tensorboard: bool = True, verbose: int = 0, torch_threads: int | None = 1) -> TrainResult:
    """Train ``algo`` for ``trials`` trials in total (see the module docstring for what is written).

    ``torch_threads``: torch's CPU threads while training (restored afterwards; None leaves it). One is the
    default: the networks are small, and on a busy machine two threads make a SAC update several times
    slower, because they wait for each other.

    Parameters
    ----------
    algo : str
        Trainable SB3 algorithm name (case-insensitive).
    trials : int or None
        Total training trials, counting those before a resume; None: ``n_timesteps`` of the YAML (else 20000).
    out : str or os.PathLike
        The run folder.
    seed : int
        Random seed, >= 0.
    n_envs : int or None
        Parallel envs; None: ``n_envs`` of the YAML (else 1).
    resume : bool
        Continue from the newest complete checkpoint in ``out``.
    env_id : str
        Gymnasium env id or an alias of ``ENV_ALIASES``.
    env_kwargs : dict or None
        Env keyword arguments, over those of the YAML.
    config : str or os.PathLike or None
        Hyperparameter YAML; None: the packaged one.
    overrides : dict or None
        Hyperparameters over those of the YAML.
    checkpoint_every : int
        Trials between checkpoints.
    eval_every : int
        Trials between evaluations.
    eval_episodes : int
        Trials per evaluation.
    progress : bool
        Show a progress bar.
    vec_env : str
        ``"dummy"`` or ``"subproc"``.
    tensorboard : bool
        Write TensorBoard logs.
    verbose : int
        SB3 verbosity.
    torch_threads : int or None
        See above.

    Returns
    -------
    TrainResult
        The model, the run folder, the trials done, the wall time (s) and whether it was interrupted.

    Raises
    ------
    ValueError
        A bad argument (named), an unknown env id, an invalid config or hyperparameter.
    FileExistsError
        ``out`` holds a run and ``resume`` is False.
    ratff_gym.files.OutputInUseError
        Another run is writing into ``out``.
    """
    algo = str(algo).lower()
    if algo not in TRAINABLE:
        raise ValueError(f"algo must be one of {TRAINABLE}, got {algo!r}")
    if not str(out).strip():
        raise ValueError("out must name a folder, got an empty string")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    for name, value in (("checkpoint_every", checkpoint_every), ("eval_every", eval_every),
                        ("eval_episodes", eval_episodes)):
        _positive(name, value)
    _positive("torch_threads", torch_threads, allow_none=True)
    env_id = resolve_env_id(env_id)
    check_env_id(env_id)
    hp = load_hyperparams(algo, env_id, config)
    hp.update(overrides or {})
    trials = trials if trials is not None else hp.get("n_timesteps", 20000)
    n_envs = n_envs if n_envs is not None else hp.get("n_envs", 1)
    _positive("trials", trials)
    _positive("n_envs", n_envs)
    trials, n_envs = int(trials), int(n_envs)
    algorithm_kwargs(algo, hp, 1)  # a bad hyperparameter is refused before anything is written
    env_kwargs = {**(hp.get("env_kwargs") or {}), **(env_kwargs or {})}
    wrapper_kwargs = wrapper_options(env_id, hp.get("wrapper_kwargs"))
    out = Path(out)
    plan = _Plan(algo, trials, out, int(seed), n_envs, bool(resume), env_id, env_kwargs, hp, wrapper_kwargs,
                 int(checkpoint_every), int(eval_every), int(eval_episodes), bool(progress), vec_env,
                 bool(tensorboard), int(verbose), torch_threads)
    with OutputLock(out, "train-rl"):
        return _train_locked(plan)


@dataclass(frozen=True)
class _Plan:
    """The checked arguments of one :func:`train` call."""

    algo: str
    trials: int
    out: Path
    seed: int
    n_envs: int
    resume: bool
    env_id: str
    env_kwargs: dict
    hyperparams: dict
    wrapper_kwargs: dict
    checkpoint_every: int
    eval_every: int
    eval_episodes: int
    progress: bool
    vec_env: str
    tensorboard: bool
    verbose: int
    torch_threads: int | None


def _train_locked(p: _Plan) -> TrainResult:
    import torch as th
    from stable_baselines3.common.callbacks import CallbackList, EvalCallback
    from stable_baselines3.common.utils import set_random_seed

    from .rl_callbacks import Checkpoints, EvalLog, SaveBest, TrialLog

    ckpt_dir = p.out / "checkpoints"
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    remove_temporaries(ckpt_dir)  # left by a run killed while writing (we hold the lock: nobody else writes)
    remove_temporaries(p.out)
    trials_csv, eval_csv = p.out / "trials.csv", p.out / "eval.csv"
    if not p.resume and (trials_csv.exists() or any(ckpt_dir.glob("model_*_steps.zip"))):
        raise FileExistsError(f"{p.out} already holds a training run; pass --resume to continue it or "
                              "choose another --out")
    off_policy = p.algo in OFF_POLICY
    cls = algorithm_class(p.algo)

    previous = th.are_deterministic_algorithms_enabled(), th.get_num_threads()
    th.use_deterministic_algorithms(True)
    if p.torch_threads is not None:
        th.set_num_threads(int(p.torch_threads))
    env = eval_env = None
    try:
        latest = latest_checkpoint(ckpt_dir) if p.resume else None
        if p.resume and latest is None:  # nothing to resume from: trials logged before the crash are lost
            trials_csv.unlink(missing_ok=True)
            eval_csv.unlink(missing_ok=True)
        done = latest[0] if latest else 0
        wrapper_kwargs = p.wrapper_kwargs
        if latest:  # a resumed run keeps the action map and features it was trained with
            wrapper_kwargs = saved_attribute(latest[1], "ratff_wrapper") or p.wrapper_kwargs
        wall_offset = 0.0
        run_seed = p.seed + done  # a resumed run continues with fresh (but seeded) random streams
        set_random_seed(run_seed)
        env = make_vec(p.env_id, p.env_kwargs, wrapper_kwargs, p.n_envs, run_seed, p.vec_env)
        eval_env = make_vec(p.env_id, p.env_kwargs, wrapper_kwargs, 1, p.seed + 10_000 + done, "dummy",
                            memory=True)
        tb = str(p.out / "tb") if p.tensorboard else None
        if latest:
            model = cls.load(str(latest[1]), env=env, device="cpu", tensorboard_log=tb, print_system_info=False)
            if latest[2] is not None and off_policy:
                load_replay_buffer(model, latest[2])
            model.set_random_seed(run_seed)
            wall_offset = prepare_log(trials_csv, TRIAL_COLUMNS, "trial", done)
            prepare_log(eval_csv, EVAL_COLUMNS, "trials", done + 1)
        else:
            kwargs = algorithm_kwargs(p.algo, p.hyperparams, env.action_space.shape[0])
            model = cls(env=env, seed=p.seed, device="cpu", tensorboard_log=tb, verbose=p.verbose, **kwargs)
        if tb is None:
            model.set_logger(stdout_logger(p.verbose))
        model.ratff_wrapper = wrapper_kwargs  # saved with every checkpoint: RLAgent.load rebuilds the map
        model.ratff_env = {"env_id": p.env_id, "env_kwargs": p.env_kwargs}
        model.ratff_algo = p.algo
        write_run_json(p.out, p.algo, p.trials, p.seed, p.n_envs, p.env_id, p.env_kwargs, p.hyperparams, done)
        remaining = p.trials - done
        if remaining <= 0:
            return TrainResult(model, p.out, done, wall_offset)

        trial_log = TrialLog(trials_csv, wall_offset)
        eval_log = EvalLog(eval_csv, eval_env, trial_log)
        evaluation = EvalCallback(eval_env, callback_after_eval=eval_log, n_eval_episodes=p.eval_episodes,
                                  eval_freq=max(p.eval_every // p.n_envs, 1), best_model_save_path=None,
                                  callback_on_new_best=SaveBest(p.out / "best_model.zip"),
                                  log_path=str(p.out / "eval"), deterministic=True, verbose=0)
        checkpoint = Checkpoints(max(p.checkpoint_every // p.n_envs, 1), ckpt_dir, buffer=off_policy)
        interrupted = False
        try:
            model.learn(total_timesteps=remaining, callback=CallbackList([trial_log, evaluation, checkpoint]),
                        reset_num_timesteps=not latest, tb_log_name=p.algo.upper(), progress_bar=p.progress,
                        log_interval=max(250 // p.n_envs, 1) if off_policy else 1)
        except KeyboardInterrupt:
            interrupted = True
            trial_log.close()
        final = int(model.num_timesteps)
        logged = len(read_csv(trials_csv))
        if not interrupted or logged == final:
            # an interrupt between a step and its log would leave a gap: then resume from the last checkpoint
            save_checkpoint(model, ckpt_dir, final, off_policy)
        prepare_log(trials_csv, TRIAL_COLUMNS, "trial", final, quiet=True)
        wall = trial_log.wall
        if not interrupted:
            last = read_csv(eval_csv)
            if not last or int(last[-1]["trials"]) != final:
                _final_evaluation(model, eval_env, eval_csv, final, wall)
            save_model(model, p.out / "model.zip")
        return TrainResult(model, p.out, final, wall, interrupted)
    finally:
        for vec in (env, eval_env):
            if vec is not None:
                vec.close()
        th.use_deterministic_algorithms(previous[0])
        th.set_num_threads(previous[1])


def stdout_logger(verbose: int) -> Any:
    """An SB3 logger that writes to stdout (``verbose`` >= 1) or nowhere, and creates no folder.

    Without TensorBoard, SB3's default logger (``configure_logger``) makes a folder ``SB3-<date>`` in the
    system temp directory for every ``learn()``, and leaves it there, though it writes nothing into it.

    Parameters
    ----------
    verbose : int
        SB3's verbosity: 0 writes nothing, 1 or more prints the training statistics.

    Returns
    -------
    stable_baselines3.common.logger.Logger
        A logger without a folder.
    """
    import sys

    from stable_baselines3.common.logger import HumanOutputFormat, Logger

    return Logger(folder=None, output_formats=[HumanOutputFormat(sys.stdout)] if verbose >= 1 else [])


def _final_evaluation(model, eval_env, path: Path, trials: int, wall: float) -> None:
    from stable_baselines3.common.evaluation import evaluate_policy

    eval_env.env_method("pop_costs")
    evaluate_policy(model, eval_env, n_eval_episodes=1, deterministic=True)
    costs = [c for part in eval_env.env_method("pop_costs") for c in part]
    if costs:
        cost, nc, reward = (float(np.mean(x)) for x in zip(*costs, strict=True))
        append_eval_row(path, trials, cost, nc, reward, wall)


def __getattr__(name: str):
    # The command's names lived here before the split; importing them lazily avoids an import cycle.
    if name in ("add_arguments", "default_args", "run"):
        from . import rl_cli

        return getattr(rl_cli, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["ALGOS", "DEFAULT_ENV_ID", "TrainResult", "algorithm_kwargs", "latest_checkpoint", "load_hyperparams",
           "make_vec", "read_csv", "train"]
