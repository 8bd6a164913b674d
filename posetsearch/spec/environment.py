"""The spec's environment and its discretisation: ``env`` and ``actions``."""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import (
    Field,
    WithJsonSchema,
    field_validator,
)

from posetsearch.names import module_name_problem
from posetsearch.spec.base import PosInt, Section, int_from_text

DEFAULT_BINS = 17  # the paper's bins per action dimension


class EnvSpec(Section):
    """Which environment stage 1 and training run on."""

    id: str = Field(
        description="A gymnasium id (e.g. 'Hopper-v5') or an entry point 'package.module:Class' "
        "(only that module is imported)."
    )
    kwargs: dict[str, Any] = Field(
        default_factory=dict, description="Keyword arguments for gymnasium.make or the class."
    )
    max_episode_steps: PosInt | None = Field(
        default=None, description="Time limit per episode; null keeps the environment's own."
    )


class ActionsSpec(Section):
    """How each continuous action dimension becomes one action module with ``b`` bins."""

    bins: Annotated[
        Any,
        WithJsonSchema(
            {
                "anyOf": [
                    {"type": "integer", "minimum": 2},
                    {"type": "object", "additionalProperties": {"type": "integer", "minimum": 2}},
                ]
            }
        ),
    ] = Field(
        default=DEFAULT_BINS,
        description="Bins per dimension: one int for all, or {module_name: int} (the others keep "
        "17). Bins are evenly spaced from the action's low to its high bound, both included.",
    )
    names: Annotated[
        Any,
        WithJsonSchema(
            {"anyOf": [{"const": "auto"}, {"type": "array", "items": {"type": "string"}}]}
        ),
    ] = Field(
        default="auto",
        description="Module names: 'auto' takes the MuJoCo actuator names, falling back to the "
        "joint each actuator drives, then a0, a1, ...; or an explicit list, one per dimension.",
    )

    @field_validator("bins", mode="before")
    @classmethod
    def _check_bins(cls, value: Any) -> int | dict[str, int]:
        def one(v: Any, where: str) -> int:
            v = int_from_text(v)
            if isinstance(v, bool) or not isinstance(v, int):
                raise ValueError(f"{where} must be a whole number of bins, got {v!r}")
            if not 2 <= v <= 255:
                raise ValueError(f"{where} must be between 2 and 255, got {v}")
            return v

        if isinstance(value, dict):
            return {str(k): one(v, f"bins for '{k}'") for k, v in value.items()}
        return one(value, "bins")

    @field_validator("names", mode="before")
    @classmethod
    def _check_names(cls, value: Any) -> str | list[str]:
        if value == "auto":
            return value
        if isinstance(value, list) and all(isinstance(n, str) and n for n in value):
            if len(set(value)) != len(value):
                raise ValueError("names must be unique")
            for n in value:
                if (problem := module_name_problem(n)) is not None:
                    raise ValueError(f"module name {n[:60]!r} {problem}")
            return value
        raise ValueError("names must be 'auto' or a list of non-empty strings")
