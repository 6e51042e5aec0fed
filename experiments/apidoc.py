"""Render the public API (signatures and docstrings) of the packages into docs/api.md.

    python -m experiments.apidoc [--out docs/api.md]
"""

from __future__ import annotations

import argparse
import importlib
import inspect

from .output import atomic_write_text

MODULES = ["ratff_gym.plants", "ratff_gym.references", "ratff_gym.tasks", "ratff_gym.basis", "ratff_gym.inversion",
           "ratff_gym.filters", "ratff_gym.lti", "ratff_gym.loop", "ratff_gym.disturbances", "ratff_gym.env",
           "ratff_gym.vector_env", "learners.agent", "learners.comparison", "learners.iv", "learners.ilc",
           "learners.nls", "learners.oracle", "learners.linalg", "learners.rl", "learners.blackbox"]


def _doc(obj) -> str:
    return inspect.cleandoc(obj.__doc__ or "").strip()


def _signature(obj) -> str:
    try:
        return str(inspect.signature(obj))
    except (TypeError, ValueError):
        return "(...)"


def render_module(name: str) -> str:
    """Markdown for one module: its docstring, public classes (with public methods) and functions."""
    mod = importlib.import_module(name)
    out = [f"## `{name}`", "", _doc(mod), ""]
    for attr, obj in vars(mod).items():
        if attr.startswith("_") or getattr(obj, "__module__", None) != name:
            continue
        if inspect.isclass(obj):
            out += [f"### class `{attr}{_signature(obj)}`", "", _doc(obj), ""]
            for mname, meth in vars(obj).items():
                if mname.startswith("_") or not (inspect.isfunction(meth) or isinstance(meth, property | classmethod)):
                    continue
                target = meth.fget if isinstance(meth, property) else getattr(meth, "__func__", meth)
                sig = "" if isinstance(meth, property) else _signature(target)
                out += [f"- `{attr}.{mname}{sig}`: {_doc(target).splitlines()[0] if _doc(target) else ''}"]
            out.append("")
        elif inspect.isfunction(obj):
            out += [f"### `{attr}{_signature(obj)}`", "", _doc(obj), ""]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default="docs/api.md")
    args = parser.parse_args(argv)
    parts = ["# API reference", "", "Generated from the docstrings by `python -m experiments.apidoc`.", ""]
    for name in MODULES:
        try:
            parts.append(render_module(name))
        except ImportError as exc:
            parts.append(f"## `{name}`\n\n(not importable here: {exc})\n")
    atomic_write_text(args.out, "\n".join(parts) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
