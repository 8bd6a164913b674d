"""What decides a piece of work, compared before a finished piece is reused.

A command that finds a finished run or inference in its folder reuses it only when the
values that decided it equal the ones this command would have used; a folder's existence
proves nothing. A fingerprint is a flat mapping of dotted names to those values (the spec's
deciding sections, the seed, the step budget, the structure); a difference is refused with
the names that differ, so a study never mixes budgets, seeds or settings unseen.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from posetsearch.errors import PosetsearchError

# the spec sections that decide an inference (its seed too; not its training budget)
INFERENCE_SECTIONS = ("env", "actions", "network", "agent", "probe", "cluster")
# the spec sections that decide a training run's curve (with its seed, structure and steps)
TRAINING_SECTIONS = ("env", "actions", "network", "agent", "train")
# fields of those sections that say how a run was made, not what it measured (the budget
# is the run's own step count, which a command's --steps may set apart from the spec)
_HOW_A_RUN_RAN = frozenset({"train.threads", "train.checkpoint_minutes", "train.steps"})


def flatten(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}}`` -> ``{"a.b": 1}`` (lists stay values)."""
    out: dict[str, Any] = {}
    for key, value in data.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


def spec_fingerprint(spec_json: Mapping[str, Any], sections: Iterable[str]) -> dict[str, Any]:
    """The dotted values of ``sections`` of a spec (as ``model_dump(mode="json")``)."""
    return flatten({k: spec_json.get(k) for k in sections})


def training_fingerprint(spec_json: Mapping[str, Any], steps: int) -> dict[str, Any]:
    """What a training run's curve depends on besides its seed and structure: the deciding
    spec fields (``spec_json`` read through today's model, so a field added since has its
    default) and the steps it trained."""
    found = spec_fingerprint(spec_json, TRAINING_SECTIONS)
    return {**{k: v for k, v in found.items() if k not in _HOW_A_RUN_RAN}, "steps": steps}


def differing(mine: Mapping[str, Any], theirs: Mapping[str, Any]) -> list[str]:
    """The names whose values differ (or that only one side has), sorted."""
    return sorted(k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k))


def check_reusable(
    mine: Mapping[str, Any], theirs: Mapping[str, Any], what: str, where: str, hint: str
) -> None:
    """Refuse to reuse ``what`` when its fingerprint differs from this command's, naming
    the fields (with both values for the first few)."""
    names = differing(mine, theirs)
    if not names:
        return
    shown = "; ".join(f"{n}: {theirs.get(n)!r} there, {mine.get(n)!r} now" for n in names[:4])
    more = f" (and {len(names) - 4} more)" if len(names) > 4 else ""
    raise PosetsearchError(f"{what} was made differently: {shown}{more}; {hint}", where=where)
