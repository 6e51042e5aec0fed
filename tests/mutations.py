"""Mutation check of issue 16: plant each of six plausible one-line bugs and see whether its tests catch it
(the SM step's sign bug in two forms).

Each bug is an exact text substitution in one source file. The tree is copied once to a temporary
directory (the files git knows of, as they are in the working tree; never the tree itself). For each bug
the copy's file is changed, the bug's tests run there (``python3 -m pytest`` with cwd = the copy, so the
copy's code is imported), and the file is restored. A baseline run of all the named tests on the
unchanged copy comes first: a bug counts as caught only if its tests fail with it and pass without it.
A substitution whose text no longer occurs exactly once is reported as ``not planted`` (the code moved:
update the table below).

Run: ``PYTHONPATH=. python3 tests/mutations.py`` (options: ``--full`` runs the whole default suite for
each bug instead of its named tests; ``--all-failures`` runs past the first failure to list every test
that fails; bug names select bugs, e.g. ``filters-pairing``).
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Mutation:
    """One planted bug: replace ``old`` (must occur exactly once in ``path``) by ``new``."""

    name: str
    path: str
    old: str
    new: str
    tests: tuple[str, ...]


MUTATIONS = (
    Mutation("filters-pairing", "ratff_gym/filters.py",  # conjugates paired by list order, not by distance
             "i = int(np.argmin(np.abs(np.asarray(lower) - u)))", "i = 0",
             ("tests/test_filters_lti.py",)),
    Mutation("iv-window-ignored", "learners/iv.py",  # every trial of the task averaged
             "self._data = self._data[-self.average :]", "self._data = self._data",
             ("tests/test_learners_iv_safeguards.py::test_averaging_window_has_the_length_average_says",
              "tests/test_learners_iv_safeguards.py::test_averaging_lowers_the_variance_of_the_estimate",
              "tests/test_learners_iv_safeguards.py::"
              "test_averaging_lowers_the_variance_on_random_stages_where_steps_are_accepted")),
    Mutation("iv-no-averaging", "learners/iv.py",  # only the current trial's w, e_tilde
             "w, e_tilde = self._mean_data(used)", "w, e_tilde = self._mean_data([trial])",
             ("tests/test_learners_iv_safeguards.py::test_averaging_window_has_the_length_average_says",
              "tests/test_learners_iv_safeguards.py::test_averaging_lowers_the_variance_of_the_estimate",
              "tests/test_learners_iv_safeguards.py::"
              "test_averaging_lowers_the_variance_on_random_stages_where_steps_are_accepted")),
    Mutation("sm-wdf-sign", "learners/nls.py",  # penalises ||f + f_j|| instead of ||f - f_j||
             "np.hstack([self.psi_a_r, -psi_b_f, self.f_prev[:, None]])",
             "np.hstack([self.psi_a_r, psi_b_f, -self.f_prev[:, None]])",
             ("tests/test_ilc_trust_region.py::test_sm_step_with_only_the_change_weight_returns_theta_j",
              "tests/test_ilc_trust_region.py::test_ten_percent_model_error_improves_trial_over_trial")),
    Mutation("sm-wdf-target-sign", "learners/nls.py",  # the same bug as a typo in the target column alone
             "np.hstack([self.psi_a_r, -psi_b_f, self.f_prev[:, None]])",
             "np.hstack([self.psi_a_r, -psi_b_f, -self.f_prev[:, None]])",
             ("tests/test_ilc_trust_region.py::test_sm_step_with_only_the_change_weight_returns_theta_j",
              "tests/test_ilc_trust_region.py::test_ten_percent_model_error_improves_trial_over_trial")),
    Mutation("oracle-no-restarts", "learners/oracle.py",  # perturbed and denominator restarts skipped
             "    rng = np.random.default_rng(seed)\n",
             "    rng = np.random.default_rng(seed)\n    starts = denominator_starts = 0\n",
             ("tests/test_learners_oracle.py::test_oracle_restarts_leave_a_worse_local_minimum",
              "tests/test_learners_oracle.py::test_oracle_random_restarts_alone_leave_a_worse_local_minimum")),
    Mutation("safeguard-last-not-best", "learners/agent.py",  # every accepted trial becomes the "best"
             "if self.best is None or cost < self.best[0]:", "if True:",
             ("tests/test_agent_safeguard.py",)),
)


def copy_tree(dest: Path) -> None:
    """Copy the files git knows of (tracked and untracked, not ignored) from ROOT to dest."""
    listing = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                             capture_output=True, text=True, check=True).stdout
    for rel in filter(None, listing.split("\0")):
        source = ROOT / rel
        if source.is_file():  # a file deleted in the working tree is still listed as cached
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, dest / rel)


def _without_pythonpath() -> dict[str, str]:
    """The environment without PYTHONPATH: the copy's packages are imported from the cwd, not ROOT's."""
    return {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}


def run_tests(tree: Path, tests: tuple[str, ...], stop_first: bool) -> tuple[int, list[str], float]:
    """(pytest's exit code, the failed test ids, seconds) of the tests, run in ``tree``."""
    command = [sys.executable, "-m", "pytest", "-q", "-rf", "-p", "no:cacheprovider", *(["-x"] * stop_first),
               *tests]
    env = _without_pythonpath()
    start = time.perf_counter()
    done = subprocess.run(command, cwd=tree, capture_output=True, text=True, env=env)
    failed = re.findall(r"^(?:FAILED|ERROR) (\S+)", done.stdout, flags=re.MULTILINE)
    return done.returncode, failed, time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("bugs", nargs="*", help="names of the bugs to plant (default: all)")
    parser.add_argument("--full", action="store_true", help="run the whole default suite for each bug")
    parser.add_argument("--all-failures", action="store_true", help="do not stop at the first failure")
    args = parser.parse_args()
    unknown = set(args.bugs) - {m.name for m in MUTATIONS}
    if unknown:
        parser.error(f"unknown bug(s) {sorted(unknown)}; known: {[m.name for m in MUTATIONS]}")
    chosen = [m for m in MUTATIONS if not args.bugs or m.name in args.bugs]
    with tempfile.TemporaryDirectory(prefix="ratff-mutations-") as tmp:
        tree = Path(tmp)
        copy_tree(tree)
        imported = subprocess.run([sys.executable, "-c", "import learners, ratff_gym; print(ratff_gym.__file__, "
                                   "learners.__file__)"], cwd=tree, capture_output=True, text=True, check=True,
                                  env=_without_pythonpath()).stdout.split()
        if not all(Path(f).resolve().is_relative_to(tree.resolve()) for f in imported):
            sys.exit(f"the copy does not import its own code: {imported}")
        baseline = () if args.full else tuple(dict.fromkeys(t for m in chosen for t in m.tests))
        code, failed, seconds = run_tests(tree, baseline, stop_first=False)
        print(f"baseline (no bug): pytest exit {code}, {len(failed)} failed, {seconds:.0f} s")
        if code != 0:
            sys.exit(f"the tests fail without any bug: {failed}")
        print(f"{'bug':<25} {'file':<22} {'caught':<12} {'s':>5}  tests run -> failed")
        for m in chosen:
            source = tree / m.path
            original = source.read_text()
            if original.count(m.old) != 1:
                print(f"{m.name:<25} {m.path:<22} {'not planted':<12} {'':>5}  the text occurs "
                      f"{original.count(m.old)} times")
                continue
            source.write_text(original.replace(m.old, m.new))
            try:
                code, failed, seconds = run_tests(tree, () if args.full else m.tests, not args.all_failures)
            finally:
                source.write_text(original)
            caught = {0: "no", 1: "yes"}.get(code, f"error ({code})")
            ran = "default suite" if args.full else ", ".join(t.removeprefix("tests/") for t in m.tests)
            print(f"{m.name:<25} {m.path:<22} {caught:<12} {seconds:5.0f}  {ran} -> {', '.join(failed) or '-'}")


if __name__ == "__main__":
    main()
