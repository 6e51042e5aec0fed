"""Shared fixtures and helpers of the ratff_gym test suite (references have their own tests)."""

from __future__ import annotations

import subprocess
import tempfile
from math import comb
from pathlib import Path

import matplotlib
import numpy as np
import pytest
from hypothesis.configuration import set_hypothesis_home_dir
from scipy import signal

import ratff_gym  # noqa: F401  (registers the environments)
from ratff_gym import plants
from ratff_gym.loop import close_loop


def pytest_configure(config):
    # Off-screen drawing: render checks (including check_env's "human" mode) must not need a display.
    matplotlib.use("Agg")
    config.stash[_BEFORE] = (_tree_entries(config.rootpath), _dedicated_tmp())
    if hasattr(config, "cache"):
        # Hypothesis keeps its example database (failing examples are replayed first) and a cache in the
        # working directory by default; pytest's cache directory is the place for state kept between runs.
        set_hypothesis_home_dir(config.cache.mkdir("hypothesis"))
    else:  # -p no:cacheprovider: a scratch directory, never the working tree
        set_hypothesis_home_dir(tempfile.mkdtemp(prefix="hypothesis-"))


# ---------------------------------------------------------------------- tests write only under tmp dirs
_BEFORE = pytest.StashKey[tuple[set[str] | None, Path | None]]()
#: Written by the tools themselves (pytest's --lf cache, Python's bytecode, ruff's cache), not by tests.
_TOOL_ARTEFACTS = (".pytest_cache", "__pycache__", ".ruff_cache")


def _tree_entries(root: Path) -> set[str] | None:
    """What is in the source tree besides its committed contents: ``git status --porcelain --ignored``
    lines (new, changed and ignored files) and the top-level entries (git does not list empty
    directories). None outside a git checkout."""
    try:
        status = subprocess.run(["git", "status", "--porcelain", "--ignored", "--untracked-files=all"], cwd=root,
                                capture_output=True, text=True, check=True, timeout=60).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    entries = {line for line in status.splitlines()
               if not any(part in _TOOL_ARTEFACTS for part in Path(line[3:].strip('"')).parts)}
    return entries | {f"top-level {p.name}" for p in root.iterdir() if p.name not in _TOOL_ARTEFACTS}


def _dedicated_tmp() -> Path | None:
    """The temp directory the suite started with if it is dedicated to this run (holds nothing but
    pytest's own ``pytest-of-*`` directories, e.g. ``TMPDIR=$(mktemp -d) pytest``); None for a shared one
    such as /tmp, where other programs come and go."""
    root = Path(tempfile.gettempdir())
    return None if any(not p.name.startswith("pytest-of-") for p in root.iterdir()) else root


def _written_outside(before: tuple[set[str] | None, Path | None], rootpath: Path) -> list[str]:
    """What appeared in the source tree and in a dedicated temp directory since ``before``."""
    tree_before, dedicated_tmp = before
    tree_after = _tree_entries(rootpath)
    new = sorted(tree_after - tree_before) if tree_before is not None and tree_after is not None else []
    if dedicated_tmp is not None:
        new += sorted(str(p) for p in dedicated_tmp.iterdir() if not p.name.startswith("pytest-of-"))
    return new


@pytest.fixture(scope="session", autouse=True)
def temporary_files_in_pytest_tmp(tmp_path_factory, pytestconfig):
    """Keep everything the suite writes under pytest's temporary directory, and fail if it did not.

    Libraries write scratch files to the system temp directory on their own: stable-baselines3 creates an
    ``SB3-<date>`` folder for every ``learn()`` without a log folder, torch its compile cache, Ray its
    session files. TMPDIR (read by ``tempfile`` and by these libraries, also in worker processes) points
    into this session's pytest temporary directory. At the end of the session the source tree is
    compared with its state at start-up, and so is the temp directory the suite started with if it was
    dedicated to the run: a file that appeared there (a test writing to a relative or package path, or a
    library that read TMPDIR before this fixture ran) is reported as an error of the session's last test.
    """
    scratch = tmp_path_factory.mktemp("tmpdir")
    patch = pytest.MonkeyPatch()
    patch.setenv("TMPDIR", str(scratch))
    patch.setattr(tempfile, "tempdir", str(scratch))
    yield scratch
    patch.undo()
    new = _written_outside(pytestconfig.stash[_BEFORE], pytestconfig.rootpath)
    if new:
        listing = "\n  ".join(new)
        pytest.fail(f"the test session wrote outside pytest's temporary directories:\n  {listing}\n"
                    "write to the tmp_path fixture instead (and pass explicit log folders to libraries)",
                    pytrace=False)


def xi_power(x: np.ndarray, p: int, tau: float) -> np.ndarray:
    """xi^p x with xi = (1 - z^-1)/tau, computed independently of ratff_gym: an FIR filter with the
    binomial coefficients of (1 - z^-1)^p, divided by tau^p (zero initial conditions)."""
    b = np.array([(-1.0) ** k * comb(p, k) for k in range(p + 1)]) / tau**p
    return signal.lfilter(b, [1.0], np.asarray(x, dtype=float), axis=-1)


def b_coefficients(poles, tau: float) -> np.ndarray:
    """theta_B = [b_1, ..., b_n] of B(xi) = 1 + sum_q b_q xi^q (powers 1..n) whose inverse has exactly the
    given poles in z: z_i = 1/(1 - tau xi_i), i.e. xi_i = (1 - 1/z_i)/tau, and B(xi) = prod(1 - xi/xi_i)."""
    xi = (1.0 - 1.0 / np.asarray(poles, dtype=complex)) / tau
    monic = np.poly(xi)  # descending powers of xi, leading 1
    ascending = np.real_if_close(monic[::-1], tol=1e6)
    assert np.isrealobj(ascending), "poles must be closed under conjugation"
    return (ascending / ascending[0])[1:].astype(float)


def rel_err(a, b) -> float:
    """max|a - b| / max|b| (max|a - b| when b is identically zero)."""
    a, b = np.asarray(a), np.asarray(b)
    scale = np.max(np.abs(b))
    return float(np.max(np.abs(a - b)) / (scale if scale > 0 else 1.0))


@pytest.fixture(scope="session")
def stage_systems():
    """{stage name: (plant, controller, Ts)} of every built-in stage."""
    return {name: fn() for name, fn in plants.STAGES.items()}


@pytest.fixture(scope="session")
def stage_loops(stage_systems):
    """{stage name: ClosedLoop} of every built-in stage."""
    return {name: close_loop(*sys) for name, sys in stage_systems.items()}


@pytest.fixture(scope="session")
def wafer_loop(stage_loops):
    return stage_loops["wafer"]
