"""What one run reports when it ends: the ``summary.json`` of a stage-1 run and of a training
run, as typed values (each stage reads the fields it needs by name, and a summary written by
an older build is read with its missing fields at their defaults)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from posetsearch.errors import RunFolderError

Summary = TypeVar("Summary", bound="_Summary")


# how a stage-1 run that ran to ``probe.max_steps`` before its stop rule ended says so
STEP_GUARD = "step_guard"


class _Summary(BaseModel):
    # extra="allow": a summary written by a newer build keeps its fields when read here
    model_config = ConfigDict(extra="allow", frozen=True, populate_by_name=True)
    what: ClassVar[str] = "summary"

    def to_json(self) -> dict[str, Any]:
        return self.model_dump(mode="json", by_alias=True)

    @classmethod
    def read(cls: type[Summary], path: Path) -> Summary:
        """The summary in ``path``, or an error that names the file and the field (a record
        is read as untrusted input: a torn, hand-edited or planted file is refused)."""

        path = Path(path)
        if path.is_symlink():
            raise RunFolderError(
                f"is a symbolic link; a {cls.what} is read where it is, never followed",
                where=str(path),
            )
        try:
            return cls.model_validate_json(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError) as exc:
            said = getattr(exc, "strerror", None) or str(exc)
            raise RunFolderError(f"cannot be read ({said})", where=str(path)) from None
        except ValidationError as exc:
            first = exc.errors()[0]
            field = ".".join(str(p) for p in first["loc"]) or "(top level)"
            raise RunFolderError(
                f"is not a readable {cls.what}: {field}: {first['msg']}", where=str(path)
            ) from None


class ProbeRunSummary(_Summary):
    """A stage-1 run (``traces/run_<i>/summary.json``)."""

    what: ClassVar[str] = "stage-1 run summary"
    run: int = Field(ge=0)
    seed: int
    steps: int = Field(ge=0)
    episodes: int = Field(ge=0)
    wall_seconds: float
    steps_per_second: float
    engine: str | None = None
    initial_score: float | None = None
    target_score: float | None = None
    final_score: float | None = None
    reached_target: bool = False
    stop_rule: str = "score"
    # the stop rule's name, "step_guard" (it ran to probe.max_steps first) or "paused"
    stopped_by: str = "score"
    resumed_from_step: int | None = None
    note: str = ""
    # per module, over the last episode: hidden units never active, weight sigmas at init
    dead_units: dict[str, float] | None = None
    sigma_at_init: dict[str, float] | None = None
    # the git commit (and whether the checkout differed from it) of the code that ran it
    source: dict[str, Any] | None = None

    @model_validator(mode="before")
    @classmethod
    def _step_guard_by_one_name(cls, data: Any) -> Any:
        """Summaries written before 0.1.0 named the step guard "budget" and repeated it in
        ``hit_budget``; they read as ``stopped_by: step_guard``."""
        if isinstance(data, dict) and ("hit_budget" in data or data.get("stopped_by") == "budget"):
            data = {k: v for k, v in data.items() if k != "hit_budget"}
            if data.get("stopped_by") == "budget":
                data["stopped_by"] = STEP_GUARD
        return data

    @property
    def at_step_guard(self) -> bool:
        """Whether the run ran to ``probe.max_steps`` before its stop rule ended it."""
        return self.stopped_by == STEP_GUARD


class Evaluation(_Summary):
    """One greedy evaluation: after ``episode`` training episodes and ``step`` env steps.
    ``final`` marks the evaluation at the step budget, after the run's last (cut) episode;
    the others come every ``train.eval_every`` episodes."""

    episode: int
    step: int
    ret: float | None = Field(alias="return")  # "return" is a Python keyword
    final: bool = False


class TrainedStructure(_Summary):
    description: str
    label: str | None = None
    levels: list[list[str]] = []
    independent: bool = False


class TrainSummary(_Summary):
    """A training run (``train``'s and each ``compare`` run's ``summary.json``)."""

    what: ClassVar[str] = "training run summary"

    steps: int
    episodes: int
    wall_seconds: float
    train_seconds: float | None = None
    eval_seconds: float = 0.0
    steps_per_second: float
    final_eval_return: float | None
    best_eval_return: float | None
    evaluations: list[Evaluation] = []
    structure: TrainedStructure
    seed: int
    device: str | None = None
    engine: str | None = None
    # the torch threads the run used: {"auto": ..., "cap": ..., "chosen": [[step, n], ...]}
    threads: dict[str, Any] | None = None
    resumed_from_step: int | None = None
    spec: dict[str, Any] = {}
    # the git commit (and whether the checkout differed from it) of the code that ran it
    source: dict[str, Any] | None = None
    # the kept stage-1 run it started from (train --from-stage1): its folder, index, steps
    started_from: dict[str, Any] | None = None

    @model_validator(mode="before")
    @classmethod
    def _mark_final(cls, data: Any) -> Any:
        # a finished run always appends its final evaluation last; summaries written before
        # the mark existed get it there
        evaluations = data.get("evaluations") if isinstance(data, dict) else None
        if (
            isinstance(evaluations, list)
            and evaluations
            and all(isinstance(e, dict) and not e.get("final") for e in evaluations)
        ):
            data = {**data, "evaluations": [*evaluations[:-1], {**evaluations[-1], "final": True}]}
        return data

    @property
    def periodic_evaluations(self) -> list[Evaluation]:
        """The evaluations every ``train.eval_every`` episodes (the final one left out)."""
        return [e for e in self.evaluations if not e.final]

    @property
    def final_evaluation(self) -> Evaluation | None:
        return next((e for e in reversed(self.evaluations) if e.final), None)
