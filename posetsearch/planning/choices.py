"""What a structure argument names: ``parallel``, ``sequential``, ``independent``, a spec's
reference structure, ``inverse:X`` or a structure file (``train --structure``, ``compare``)."""

from __future__ import annotations

from pathlib import Path

from posetsearch.errors import PosetsearchError
from posetsearch.planning.planner import Plan
from posetsearch.structure import (
    Structure,
    from_levels,
    independent,
    load_structure,
    parallel,
    sequential,
)

BUILDERS = {"parallel": parallel, "sequential": sequential, "independent": independent}


def resolve_structure(arg: str, plan: Plan) -> Structure:
    """``parallel`` | ``sequential`` | ``independent`` | ``inverse:PATH`` | a structure file."""
    if arg in BUILDERS:
        return BUILDERS[arg](plan.names)
    if arg in plan.spec.reference_structures:
        return from_levels(plan.spec.reference_structures[arg], label=arg)
    if arg.startswith("inverse:"):
        return resolve_structure(arg.removeprefix("inverse:"), plan).inverse()
    path = Path(arg)
    if not path.exists():
        raise PosetsearchError(
            f"{arg!r} is neither parallel, sequential, independent, inverse:PATH, a reference "
            "structure of the spec, nor an existing structure file",
            where="--structure",
        )
    return load_structure(path, plan.modules)
