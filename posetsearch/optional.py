"""The optional packages (the extras in ``pyproject.toml``): imported where they are used,
never at the top of a module, so that posetsearch runs without them; a missing one is a
user's error that names the extra to install.

This is the one place a module is imported inside a function outside the CLI and the API
(a ruff rule, ``PLC0415``, holds every other import at the top of its file)."""

from __future__ import annotations

import importlib
from types import ModuleType

from posetsearch.errors import PosetsearchError


def is_installed(module: str) -> bool:
    """Whether ``module`` imports here (importing it: a package that is present but broken
    counts as missing, as it would fail where it is used)."""
    try:
        importlib.import_module(module)
    except ImportError:
        return False
    return True


def optional_import(
    module: str,
    *,
    message: str,
    where: str,
    error: type[PosetsearchError] = PosetsearchError,
) -> ModuleType:
    """``module`` imported, or ``error(message, where=where)`` when it is not installed."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise error(message, where=where) from None
