"""posetsearch: uncertainty-driven structure search for branching Deep Q-Networks.

The library behind the CLI, one call per command::

    import posetsearch

    plan = posetsearch.validate("hopper")                    # a shipped spec, a file or a Spec
    result = posetsearch.infer("quickstart", overrides=["probe.runs=2"])
    result.structure.levels                                  # top (most confident) first
    posetsearch.train("hopper", structure=str(result.out_dir / "structure.json"))
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

_LAZY = {
    "load_spec": "spec",
    "load_structure": "api",
    "make_plan": "planning.planner",
    "validate": "api",
    "plan": "api",
    "infer": "api",
    "train": "api",
    "compare": "api",
    "tune": "api",
    "evaluate": "api",
    "export": "api",
    "Spec": "spec",
    "Structure": "structure",
    "Plan": "planning.planner",
}
# No submodule may share a name with a call above: importing ``posetsearch.<name>`` would
# replace the call with the module (hence training/comparison.py, tuning/, planning/planner.py).
__all__ = ["__version__", *_LAZY]


def __getattr__(name: str) -> Any:
    # Lazy, so that `import posetsearch` (and the CLI's --help) stays light.
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'posetsearch' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
