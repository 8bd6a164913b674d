"""Names that moved to a module of their own, still read from the module they left.

Why a function: the new module imports the old one, so the old one cannot import it back at
either end without a circle (and a Ray worker imports the new module first); the names are
imported on first use instead, through the old module's ``__getattr__`` (PEP 562).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any


def moved_names(module: str, moved: Mapping[str, str]) -> Callable[[str], Any]:
    """A module ``__getattr__`` for ``module`` that finds each name of ``moved`` in its new
    module (a name of ``module``'s package) when it is first asked for."""
    package = module.rsplit(".", 1)[0]

    def __getattr__(name: str) -> Any:
        if name in moved:
            return getattr(importlib.import_module(f"{package}.{moved[name]}"), name)
        raise AttributeError(f"module {module!r} has no attribute {name!r}")

    return __getattr__
