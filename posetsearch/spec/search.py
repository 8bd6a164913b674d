"""The Optuna study around the inference: ``search``."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import (
    Field,
    model_validator,
)

from posetsearch.spec.base import PosInt, Section


class RangeSpec(Section):
    """A numeric search range: integers when both bounds are whole numbers, else floats."""

    low: int | float = Field(description="Lower bound (inclusive).")
    high: int | float = Field(description="Upper bound (inclusive).")
    log: bool = Field(default=False, description="Sample on a log scale.")

    @model_validator(mode="after")
    def _check(self) -> RangeSpec:
        if not self.low < self.high:
            raise ValueError(f"low ({self.low}) must be below high ({self.high})")
        if self.log and self.low <= 0:
            raise ValueError("a log range needs low > 0")
        return self

    @property
    def is_int(self) -> bool:
        return isinstance(self.low, int) and isinstance(self.high, int)


class SearchSpec(Section):
    """An Optuna study around the inference (``posetsearch tune``)."""

    trials: PosInt = Field(default=30, description="Total finished trials of the study.")
    objective: Literal["stability", "score"] = Field(
        default="stability",
        description="stability: maximise agreement with the reference structure and minimise "
        "stage-1 steps (two objectives). score: maximise the evaluation return of the "
        "inferred structure after train_steps of stage 2.",
    )
    storage: str | None = Field(
        default=None,
        description="Optuna storage URL (sqlite:///..., postgresql://..., mysql://...); null: "
        "a SQLite file study.db in the out folder.",
    )
    study: str | None = Field(default=None, description="Study name; null: the spec name.")
    reference: str | None = Field(
        default=None,
        description="stability: a structure file to agree with; null: the structure inferred "
        "at the most expensive setting of the space.",
    )
    repeats: PosInt = Field(default=3, description="stability: inferences per trial (seeds).")
    train_steps: PosInt = Field(default=200_000, description="score: stage-2 steps per trial.")
    grid: bool = Field(
        default=False,
        description="Try every combination of the space's lists (Optuna's GridSampler); with "
        "stability this gives the paper's Tables 3-4 as grid.md.",
    )
    heartbeat: PosInt = Field(
        default=60,
        description="Seconds between trial heartbeats; a trial silent for 2x this is failed "
        "and retried (a killed worker).",
    )
    space: dict[str, list[Any] | RangeSpec] = Field(
        default_factory=dict,
        description="Parameter -> list (categorical) or {low, high, log}. bins, k and runs "
        "mean actions.bins, probe.k and probe.runs; any other key is a dotted spec path.",
    )


Levels = list[list[str]]
