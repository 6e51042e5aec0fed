"""The API reference is built by pdoc from the docstrings (README: ``python3 -m pdoc ...``). Building it
here, into a temporary directory, keeps it from rotting: a module that no longer imports, a name in an
``__all__`` or an annotation pdoc cannot resolve, or a module without a docstring fails this test."""

from __future__ import annotations

import importlib
import pkgutil
import re
import warnings
from pathlib import Path

import pdoc  # the docs extra (part of the test extra)
from pdoc import render

ROOT = Path(__file__).resolve().parents[1]
#: The documented packages, in the order of the README's command.
PACKAGES = ("ratff_gym", "learners", "experiments", "benchmarks")


def public_modules() -> list[str]:
    """Every public module of the packages (as the README's ``{...}/[!_]*.py`` glob lists them)."""
    names = []
    for package in PACKAGES:
        path = importlib.import_module(package).__path__
        names += [f"{package}.{m.name}" for m in pkgutil.iter_modules(path) if not m.name.startswith("_")]
    return sorted(names)


def api_specs() -> list[str]:
    """pdoc's module arguments. pdoc walks only the submodules a package's ``__all__`` names; the
    ``!\\w+\\.`` pattern drops those it walked, and every public module is then listed explicitly (so
    each is added once, without pdoc's duplicate-module warning)."""
    return [*PACKAGES, r"!\w+\.", *public_modules()]


def test_readme_shows_the_command_that_is_checked_here():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    command = (r"python3 -m pdoc -d numpy -o docs/api " + " ".join(PACKAGES) + r" '!\w+\.' {"
               + ",".join(PACKAGES) + "}/[!_]*.py")
    assert command in readme


def test_api_reference_builds_without_warnings(tmp_path):
    modules = public_modules()
    undocumented = [m for m in modules if not (importlib.import_module(m).__doc__ or "").strip()]
    assert not undocumented, f"modules without a docstring: {undocumented}"
    render.configure(docformat="numpy", show_source=False)  # the sources only make the build slower
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            pdoc.pdoc(*api_specs(), output_directory=tmp_path)
    finally:
        render.configure()
    problems = [f"{w.category.__name__}: {w.message}" for w in caught
                if not issubclass(w.category, DeprecationWarning | PendingDeprecationWarning)]
    assert not problems, "pdoc warned:\n" + "\n".join(problems)
    pages = {p.relative_to(tmp_path).with_suffix("").as_posix().replace("/", ".") for p in tmp_path.rglob("*.html")}
    assert pages >= set(PACKAGES) | set(modules)
    # the docstrings are rendered: a module's text, a class and its numpydoc-converted members
    filters = (tmp_path / "ratff_gym" / "filters.html").read_text(encoding="utf-8")
    assert "second-order sections" in filters and 'id="ZpkFilter"' in filters
    index = (tmp_path / "index.html").read_text(encoding="utf-8")
    assert all(re.search(rf'href="{p}\.html"', index) for p in PACKAGES)
