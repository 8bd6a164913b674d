"""The Python API's checks of its own arguments (a count, the overrides), with the command
line's names in their messages, so a script gets the same error a user does."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from posetsearch.errors import PosetsearchError


def check_count(value: Any, where: str, minimum: int = 1, optional: bool = True) -> None:
    """Refuse an argument that is not a whole number (a bool, a string, a float) or is below
    ``minimum``: the Python API's arguments get the CLI's checks, as a PosetsearchError,
    before any folder is made."""
    if value is None and optional:
        return
    if isinstance(value, bool) or not isinstance(value, int):
        raise PosetsearchError(
            f"must be a whole number, not {type(value).__name__} {str(value)[:40]!r}", where
        )
    if value < minimum:
        raise PosetsearchError(f"must be at least {minimum}, got {value}", where)


def check_overrides(overrides: Any) -> None:
    if isinstance(overrides, (str, bytes)) or not isinstance(overrides, Sequence):
        raise PosetsearchError(
            "overrides must be a list of 'path=value' strings (as --set), not "
            f"{type(overrides).__name__}",
            where="overrides",
        )
    for item in overrides:
        if not isinstance(item, str):
            raise PosetsearchError(
                f"each override is a 'path=value' string, not {type(item).__name__}",
                where="overrides",
            )
