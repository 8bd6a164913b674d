"""What a name may hold, in one place: names that become folders, and module names.

A spec's ``name`` and its ``reference_structures`` keys become folder names (``runs/<name>``,
``compare``'s ``runs/<structure>``), so they must stay inside their parent. Module names
become CSV column headers, GraphML ids and plot labels, so they must be one printable line.
"""

from __future__ import annotations

import unicodedata


def _has_control(text: str) -> bool:
    return any(unicodedata.category(ch).startswith("C") for ch in text)


def plain_name_problem(text: str) -> str | None:
    """Why ``text`` cannot be a folder name inside another folder, or None if it can."""
    if not text or text in (".", ".."):
        return "must be a plain name, not empty, '.' or '..'"
    if "/" in text or "\\" in text:
        return "must be a plain name without '/' or '\\' (it becomes a folder name)"
    if _has_control(text):
        return "must not contain NUL or other control characters"
    if len(text) > 200:
        return "must be at most 200 characters"
    return None


def module_name_problem(text: str) -> str | None:
    """Why ``text`` cannot be a module name (one printable line, no CSV quoting), or None."""
    if not text:
        return "must not be empty"
    if _has_control(text):
        return "must not contain newlines or other control characters"
    if "," in text or '"' in text:
        return "must not contain ',' or '\"' (module names are the series' CSV columns)"
    if text != text.strip():
        return "must not start or end with spaces"
    return None
