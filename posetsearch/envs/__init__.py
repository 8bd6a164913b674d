"""Environments: creation from a spec, module naming, discretisation, built-in toy envs."""

from __future__ import annotations

import importlib
from typing import Any

_NAMES = {
    "DiscretiseActions": "discretise",
    "ModuleInfo": "discretise",
    "bin_values": "discretise",
    "make_env": "make",
    "resolve_modules": "make",
}
__all__ = sorted(_NAMES)


def __getattr__(name: str) -> Any:
    # Lazy, so that the engine can import the discretiser without the spec models that
    # ``make`` reads.
    if name in _NAMES:
        return getattr(importlib.import_module(f"{__name__}.{_NAMES[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
