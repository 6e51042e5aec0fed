"""House rules that read the source: privates stay inside their module, and only evaluation code opens the
door to the true plant (:mod:`ratff_gym.evaluation`)."""

from __future__ import annotations

import ast
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import learners
from ratff_gym import Polynomial, evaluation

ROOT = Path(__file__).resolve().parent.parent
#: The packages whose modules must keep each other's privates private.
PACKAGES = ("ratff_gym", "learners", "experiments", "benchmarks")
#: Underscore names that are public API of the standard library.
STDLIB_PUBLIC = {("os", "_exit")}
#: The learner modules allowed to read what the simulator knows (evaluation, never learning).
EVALUATION_MODULES = {"learners/oracle.py"}


def _defined_names(tree: ast.AST) -> set[str]:
    """Names a module defines: functions, classes, attributes it assigns and class-body fields."""
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            names.add(node.name)
        elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
            names.add(node.attr)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            names.add(node.id)
    return names


def foreign_private_reads(source: str) -> list[str]:
    """``x._name`` reads in ``source`` where x is not self, cls or super() and ``_name`` is not defined
    in the same source: a private attribute of another module."""
    tree = ast.parse(source)
    own = _defined_names(tree)
    found = []
    for node in ast.walk(tree):
        if not (isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__")):
            continue
        base = node.value
        if isinstance(base, ast.Name) and (base.id in ("self", "cls") or (base.id, node.attr) in STDLIB_PUBLIC):
            continue
        if isinstance(base, ast.Call) and isinstance(base.func, ast.Name) and base.func.id == "super":
            continue
        if node.attr not in own:
            found.append(f"line {node.lineno}: {ast.unparse(node)}")
    return found


def _package_modules() -> list[Path]:
    return sorted(p for package in PACKAGES for p in (ROOT / package).rglob("*.py"))


def test_the_private_read_check_flags_a_read_across_modules():
    source = "def f(env):\n    return env.unwrapped._runner.loop\n"
    assert foreign_private_reads(source) == ["line 2: env.unwrapped._runner"]
    assert foreign_private_reads("class A:\n    def f(self, o):\n        self._x = 1\n        return o._x\n") == []


@pytest.mark.parametrize("path", _package_modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_no_module_reads_another_modules_privates(path):
    assert foreign_private_reads(path.read_text()) == []


def _imports_the_simulator(tree: ast.AST) -> bool:
    """Whether a module imports ``ratff_gym.evaluation`` or ``ratff_gym.env.simulation_of``."""
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module is not None and node.module.startswith("ratff_gym"):
            names = {a.name for a in node.names}
            if node.module == "ratff_gym.evaluation" or names & {"evaluation", "simulation_of"}:
                return True
        elif isinstance(node, ast.Import) and any(a.name == "ratff_gym.evaluation" for a in node.names):
            return True
    return False


def test_only_evaluation_modules_of_learners_open_the_door():
    importers = {str(p.relative_to(ROOT)) for p in sorted((ROOT / "learners").rglob("*.py"))
                 if _imports_the_simulator(ast.parse(p.read_text()))}
    assert importers == EVALUATION_MODULES


def test_the_door_is_closed_while_a_learner_acts():
    """A learner that called the door would read the poisoned simulator of ``manual_run``."""
    from learners_common import Poison

    env = gym.make("ratff_gym/FlexibleStage-v0")
    u = env.unwrapped
    saved = u._runner
    u._runner = Poison("env._runner")
    try:
        with pytest.raises(AssertionError, match="env._runner.loop"):
            evaluation.true_loop(env)
    finally:
        u._runner = saved
    assert evaluation.true_loop(env) is saved.loop


def test_noise_free_cost_is_the_cost_of_a_noise_free_trial():
    noisy = gym.make("ratff_gym/FlexibleStage-v0", basis=Polynomial(), noise_std=1e-7)
    clean = gym.make("ratff_gym/FlexibleStage-v0", basis=Polynomial())
    theta = np.asarray(learners.oracle(clean)[0])
    clean.reset(seed=0)
    noisy.reset(seed=0)
    expected = clean.step(theta)[4]["cost"]
    assert evaluation.noise_free_cost(noisy, theta) == expected
    assert noisy.step(theta)[4]["cost"] != expected
    np.testing.assert_array_equal(evaluation.feedback_error(noisy), evaluation.feedback_error(clean))
