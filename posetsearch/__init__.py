"""posetsearch: uncertainty-driven structure search for branching Deep Q-Networks."""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"

__all__ = ["__version__", "load_spec", "load_structure", "make_plan"]


def __getattr__(name: str) -> Any:
    # Lazy, so that `import posetsearch` (and the CLI's --help) stays light.
    if name == "load_structure":
        from .structure import load_structure

        return load_structure
    if name == "load_spec":
        from .spec import load_spec

        return load_spec
    if name == "make_plan":
        from .plan import make_plan

        return make_plan
    raise AttributeError(name)
