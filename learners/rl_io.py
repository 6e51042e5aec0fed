"""Files of a ``ratff train-rl`` run: the trial and evaluation logs (CSV), checkpoints, ``run.json``.

Checkpoints are written atomically (temporary name, fsync, rename; :mod:`ratff_gym.files`): the replay
buffer first, then the model zip, so a ``model_<trials>_steps.zip`` that exists is complete, and its
buffer (for off-policy algorithms) is already there. :func:`latest_checkpoint` returns the newest
checkpoint whose zip opens and passes its CRC check, so a damaged file left by an older version (or by a
disk error) makes ``--resume`` fall back to the previous checkpoint.

The CSV logs are appended during training and repaired on resume by :func:`prepare_log`: rows that are
torn or short, not numbers, or beyond the checkpoint are dropped, duplicates keep their last copy, a
missing header is restored, and a warning (:class:`DamagedLogWarning`) says what was dropped or is
missing.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import platform
import re
import sys
import warnings
import zipfile
from collections.abc import Sequence
from pathlib import Path

from ratff_gym.files import atomic_file, atomic_write_text

__all__ = ["EVAL_COLUMNS", "TRIAL_COLUMNS", "DamagedLogWarning", "append_eval_row", "latest_checkpoint",
           "load_replay_buffer", "prepare_log", "prune_buffers", "read_csv", "remove_temporaries",
           "save_checkpoint", "save_model", "saved_attribute", "write_run_json"]

TRIAL_COLUMNS = ("trial", "env", "cost", "normalized_cost", "reward", "wall_s")
EVAL_COLUMNS = ("trials", "cost", "normalized_cost", "reward", "wall_s")
_KNOWN = (TRIAL_COLUMNS, EVAL_COLUMNS)
_CKPT = re.compile(r"^model_(\d+)_steps\.zip$")


class DamagedLogWarning(UserWarning):
    """A log or checkpoint given to ``--resume`` was damaged; what was skipped or repaired is said."""


# ---------------------------------------------------------------------------------------------- CSV logs
def _parse(path: Path, columns: Sequence[str] | None) -> tuple[list[dict[str, float]], int, bool, tuple]:
    """(rows, number of damaged rows, header missing?, columns) of a log; tolerant of any damage."""
    if not path.exists():
        return [], 0, False, tuple(columns or ())
    with open(path, newline="", errors="replace") as fh:
        raw = [r for r in csv.reader(fh) if r]
    if not raw:
        return [], 0, False, tuple(columns or ())
    header = tuple(c.strip() for c in raw[0])
    known = header if columns is None and header in _KNOWN else tuple(columns or ())
    if header == known or (columns is None and header in _KNOWN):
        body, missing = raw[1:], False
    else:  # no header: the first line is data (columns from the caller, or a known log of that width)
        if not known:
            known = next((c for c in _KNOWN if len(c) == len(raw[0])), ())
        body, missing = raw, True
        if not known:
            return [], len(raw), True, ()
    rows, damaged = [], 0
    for r in body:
        values = _floats(r, len(known))
        if values is None:
            damaged += 1
        else:
            rows.append(dict(zip(known, values, strict=True)))
    return rows, damaged, missing, known


def _floats(row: list[str], width: int) -> list[float] | None:
    if len(row) != width:
        return None
    try:
        values = [float(v) for v in row]
    except ValueError:
        return None
    return values if math.isfinite(values[0]) and values[0] >= 0 else None


def read_csv(path: str | os.PathLike, columns: Sequence[str] | None = None) -> list[dict[str, float]]:
    """The complete rows of a trials/eval CSV as floats (empty list when the file does not exist).

    Damaged rows (torn, short, not numbers) are skipped; a file without its header is read with
    ``columns`` (by default the trials or eval columns, whichever has the width of its rows).

    Parameters
    ----------
    path : str or os.PathLike
        The CSV file.
    columns : sequence of str or None
        Column names for a file without a header; None picks ``TRIAL_COLUMNS`` or ``EVAL_COLUMNS``.

    Returns
    -------
    list of dict
        One dict column -> float per complete row (costs in m^2, ``wall_s`` in s).
    """
    return _parse(Path(path), columns)[0]


def _fmt(v: float) -> str:
    if v.is_integer() and abs(v) < 2**53:
        return str(int(v))
    return repr(float(v))


def prepare_log(path: str | os.PathLike, columns: Sequence[str], key: str, limit: int, quiet: bool = False) -> float:
    """Repair a log for a resume from a checkpoint at ``limit`` trials and return its last wall time (s).

    Keeps the complete rows with ``row[key] < limit`` (the last copy of a duplicated ``key``), sorted by
    ``key``, under the header, and rewrites the file atomically. Warns (:class:`DamagedLogWarning`) about
    damaged rows, a missing header, and, for the trials log (``key == "trial"``), trials before the
    checkpoint that the log no longer has (``quiet``: no warnings). A missing and an empty log are treated
    alike.

    Parameters
    ----------
    path : str or os.PathLike
        The log (trials or eval CSV).
    columns : sequence of str
        Its columns, in order (the header written back).
    key : str
        The counting column (``"trial"`` or ``"trials"``).
    limit : int
        Trials of the checkpoint; rows with ``row[key] >= limit`` are dropped.
    quiet : bool
        Suppress the warnings.

    Returns
    -------
    float
        ``wall_s`` of the last row kept, s (0.0 when none is kept).
    """
    path = Path(path)
    rows, damaged, missing_header, _ = _parse(path, columns)
    problems = []
    if damaged:
        problems.append(f"dropped {damaged} damaged row(s)")
    if missing_header:
        problems.append("restored the missing header")
    by_key = {int(r[key]): r for r in rows if r[key] < limit}
    kept = [by_key[k] for k in sorted(by_key)]
    if key == "trial" and limit > 0:
        lost = limit - len(kept)
        if lost and len(kept):
            problems.append(f"lacks {lost} of the {limit} trials before the checkpoint (lost from the log; "
                            "training continues from the checkpoint)")
        elif lost:
            state = "is missing" if not path.exists() else "has no rows"
            problems.append(f"{state}: the {limit} trials before the checkpoint are lost from the log (training "
                            "continues from the checkpoint)")
    if problems and not quiet:
        warnings.warn(f"{path}: " + "; ".join(problems), DamagedLogWarning, stacklevel=2)
    if path.exists() or kept:
        buf = io.StringIO()
        writer = csv.writer(buf)
        writer.writerow(columns)
        writer.writerows([_fmt(r[c]) for c in columns] for r in kept)
        atomic_write_text(path, buf.getvalue())
    return kept[-1]["wall_s"] if kept else 0.0


def append_eval_row(path: Path, trials: int, cost: float, nc: float, reward: float, wall: float) -> None:
    """Append one evaluation row, fsynced (header when the file is new or empty).

    Parameters
    ----------
    path : Path
        The eval CSV.
    trials : int
        Training trials done at this evaluation.
    cost : float
        Mean evaluation cost, m^2.
    nc : float
        Mean normalized cost (J / J_feedback, dimensionless).
    reward : float
        Mean raw reward.
    wall : float
        Wall time since the start of training, s.
    """
    new = not path.exists() or path.stat().st_size == 0
    with open(path, "a", newline="") as fh:
        writer = csv.writer(fh)
        if new:
            writer.writerow(EVAL_COLUMNS)
        writer.writerow([int(trials), repr(cost), repr(nc), repr(reward), f"{wall:.4f}"])
        fh.flush()
        os.fsync(fh.fileno())


# ---------------------------------------------------------------------------------------------- checkpoints
def _buffer_path(directory: Path, steps: int) -> Path:
    return directory / f"model_replay_buffer_{steps}_steps.pkl"


def _complete_zip(path: Path) -> bool:
    """The zip opens, has SB3's ``data`` entry and every member passes its CRC check."""
    try:
        with zipfile.ZipFile(path) as zf:
            return "data" in zf.namelist() and zf.testzip() is None
    except (zipfile.BadZipFile, OSError, EOFError, ValueError):
        return False


def latest_checkpoint(directory: str | os.PathLike) -> tuple[int, Path, Path | None] | None:
    """(trials, model zip, replay buffer or None) of the newest complete checkpoint in ``directory``.

    A damaged zip is skipped (with a :class:`DamagedLogWarning`) and the next older one is used.

    Parameters
    ----------
    directory : str or os.PathLike
        The run's checkpoint folder.

    Returns
    -------
    tuple of (int, Path, Path or None) or None
        (trials, model zip, replay buffer) of the newest complete checkpoint; None if there is none.
    """
    directory = Path(directory)
    if not directory.is_dir():
        return None
    found = sorted(((int(m.group(1)), p) for p in directory.iterdir() if (m := _CKPT.match(p.name))),
                   reverse=True)
    for steps, path in found:
        if _complete_zip(path):
            buffer = _buffer_path(directory, steps)
            return steps, path, buffer if buffer.exists() else None
        warnings.warn(f"{path} is damaged (not a complete model zip); skipping it", DamagedLogWarning,
                      stacklevel=2)
    return None


def save_model(model, path: Path) -> None:
    """``model.save`` to ``path`` atomically.

    Parameters
    ----------
    model : stable_baselines3.common.base_class.BaseAlgorithm
        The model to save.
    path : Path
        The zip written.
    """
    with atomic_file(path, "wb") as fh:
        model.save(fh)


def save_checkpoint(model, directory: Path, steps: int, buffer: bool) -> None:
    """Checkpoint ``model`` at ``steps`` trials: replay buffer (if ``buffer``), then the zip, each atomically;
    older replay buffers are then removed (only the newest is kept).

    Parameters
    ----------
    model : stable_baselines3.common.base_class.BaseAlgorithm
        The model to checkpoint.
    directory : Path
        The checkpoint folder.
    steps : int
        Training trials done (the number in the file names).
    buffer : bool
        Also save the replay buffer (off-policy algorithms).
    """
    if buffer:
        with atomic_file(_buffer_path(directory, steps), "wb") as fh:
            model.save_replay_buffer(fh)
    save_model(model, directory / f"model_{steps}_steps.zip")
    if buffer:
        prune_buffers(directory)


def load_replay_buffer(model, path: Path) -> None:
    """Load a replay buffer; a damaged one is reported and training goes on with an empty buffer.

    Parameters
    ----------
    model : stable_baselines3.common.off_policy_algorithm.OffPolicyAlgorithm
        The model that receives the buffer.
    path : Path
        The replay buffer pickle.
    """
    try:
        model.load_replay_buffer(str(path))
    except Exception as exc:  # noqa: BLE001 - any unpickling failure means the file is damaged
        warnings.warn(f"{path} is damaged ({type(exc).__name__}); continuing with an empty replay buffer",
                      DamagedLogWarning, stacklevel=2)


def prune_buffers(directory: Path) -> None:
    """Remove the replay buffers older than the newest complete checkpoint (only its buffer is kept).

    Parameters
    ----------
    directory : Path
        The checkpoint folder.
    """
    latest = latest_checkpoint(directory)
    if latest is None:
        return
    for p in directory.glob("model_replay_buffer_*_steps.pkl"):
        m = re.fullmatch(r"model_replay_buffer_(\d+)_steps\.pkl", p.name)
        if m and int(m.group(1)) < latest[0]:
            p.unlink(missing_ok=True)


def remove_temporaries(directory: Path) -> None:
    """Remove the temporary files of atomic writes that a killed run left behind (under the run's lock).

    Parameters
    ----------
    directory : Path
        The run folder (nothing happens if it does not exist).
    """
    if directory.is_dir():
        for p in directory.glob(".*.tmp"):
            p.unlink(missing_ok=True)


def saved_attribute(path: Path, name: str):
    """A JSON attribute saved with an SB3 model zip (None if absent).

    Parameters
    ----------
    path : Path
        The model zip.
    name : str
        The attribute's key in the zip's ``data`` JSON.

    Returns
    -------
    object
        The decoded JSON value, or None.
    """
    with zipfile.ZipFile(path) as zf:
        return json.loads(zf.read("data").decode()).get(name)


def write_run_json(out: Path, algo: str, trials: int, seed: int, n_envs: int, env_id: str, env_kwargs: dict,
                   hyperparams: dict, done: int) -> None:
    """``run.json``: what was run, resumed from which trial, with which versions.

    Parameters
    ----------
    out : Path
        The run folder.
    algo : str
        SB3 algorithm name.
    trials : int
        Training trials asked for.
    seed : int
        Training seed.
    n_envs : int
        Number of parallel envs.
    env_id : str
        Gymnasium env id.
    env_kwargs : dict
        Keyword arguments of the env.
    hyperparams : dict
        Algorithm hyperparameters (values not plain JSON are stored as strings).
    done : int
        Trials already done (the checkpoint resumed from; 0 for a fresh run).
    """
    import stable_baselines3
    import torch

    plain = (int, float, str, bool, list, dict, type(None))
    info = {"algo": algo, "trials": trials, "seed": seed, "n_envs": n_envs, "env_id": env_id,
            "env_kwargs": env_kwargs,
            "hyperparams": {k: (v if isinstance(v, plain) else str(v)) for k, v in hyperparams.items()},
            "resumed_from": done, "python": sys.version.split()[0], "platform": platform.platform(),
            "stable_baselines3": stable_baselines3.__version__, "torch": torch.__version__,
            "torch_threads": torch.get_num_threads()}
    atomic_write_text(out / "run.json", json.dumps(info, indent=2, default=str))
