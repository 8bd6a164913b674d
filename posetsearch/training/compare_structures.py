"""What a comparison's ``--structures`` names: the built-in structures, the spec's references,
``inferred`` and ``inverse`` (of a structure file), ``ddpg``, and any of them but ddpg as
``X+stage1`` (X started from a kept stage-1 run); checked before anything is written."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from posetsearch.errors import PosetsearchError
from posetsearch.planning.choices import BUILDERS, resolve_structure
from posetsearch.planning.planner import Plan
from posetsearch.spec import Spec
from posetsearch.structure import Structure, load_structure
from posetsearch.training.ddpg_baseline import ddpg_available

DEFAULT = ("parallel", "sequential", "independent", "inferred", "inverse")
# a structure named with this suffix ("inferred+stage1") starts from a kept stage-1 run
FROM_STAGE1 = "+stage1"


def resolve_structures(
    labels: Sequence[str], plan: Plan, inferred: Path | None
) -> dict[str, Structure | None]:
    """label -> Structure (``None`` for ddpg, the continuous-action baseline)."""

    out: dict[str, Structure | None] = {}
    for label in labels:
        if label.endswith(FROM_STAGE1):
            base = resolve_structures([label.removesuffix(FROM_STAGE1)], plan, inferred)
            s = next(iter(base.values()))
            if s is None:
                raise PosetsearchError("ddpg has no stage-1 run to start from", "--structures")
            out[label] = Structure(s.levels, s.independent, label=label)
        elif label in BUILDERS or label in plan.spec.reference_structures:
            out[label] = resolve_structure(label, plan)
        elif label in ("inferred", "inverse"):
            if inferred is None:
                raise PosetsearchError("needs the inferred structure file", where=label)
            s = load_structure(inferred, plan.modules)
            s = Structure(s.levels, s.independent, label="inferred")
            out[label] = (
                s if label == "inferred" else Structure(s.inverse().levels, False, label="inverse")
            )
        elif label == "ddpg":
            if not ddpg_available():
                raise PosetsearchError(
                    "ddpg needs stable-baselines3: pip install 'posetsearch[baselines]'",
                    where="--structures ddpg",
                )
            out[label] = None
        else:
            known = ", ".join([*DEFAULT, *plan.spec.reference_structures, "ddpg"])
            raise PosetsearchError(f"unknown structure {label!r}; known: {known}", "--structures")
    return out


def check_compare_args(spec: Spec, labels: Sequence[str], seeds: int, steps: int | None) -> int:
    """Refuse what compare cannot run, before anything is written; returns the budget.

    Unknown or repeated structure names, fewer than one seed, and a budget that does not
    pass the warm-up (``agent.learning_starts``: no update would run) are refused. A name
    with the suffix ``+stage1`` is its structure started from a kept stage-1 run.
    """

    n_steps = steps if steps is not None else spec.train.steps
    for value, where in ((seeds, "--seeds"), (n_steps, "--steps")):
        if value < 1:
            raise PosetsearchError("must be at least 1", where=where)
    if n_steps <= spec.agent.learning_starts:
        raise PosetsearchError(
            f"{n_steps} steps is not past the warm-up (agent.learning_starts = "
            f"{spec.agent.learning_starts}): no update would run",
            where="--steps" if steps is not None else "train.steps",
        )
    if len(set(labels)) != len(labels):
        raise PosetsearchError("a structure is named twice", where="--structures")
    known = [*DEFAULT, *spec.reference_structures, "ddpg"]
    for label in labels:
        label = label.removesuffix(FROM_STAGE1)
        if label not in BUILDERS and label not in known:
            raise PosetsearchError(
                f"unknown structure {label!r}; known: {', '.join(known)}", "--structures"
            )
    return n_steps


def stage1_run_folders(infer_dir: Path) -> list[Path]:
    """The kept stage-1 runs of an inference folder, in run order, or a clear error."""
    runs = sorted(
        (p.parent for p in Path(infer_dir).glob("traces/run_*/final.pt")),
        key=lambda p: int(p.name.removeprefix("run_")),
    )
    if not runs:
        raise PosetsearchError(
            f"{infer_dir} holds no kept stage-1 run (traces/run_<i>/final.pt): give an "
            "inference made with `posetsearch infer --keep-checkpoints`",
            where="--from-stage1",
        )
    return runs
