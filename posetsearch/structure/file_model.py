"""The portable structure file's format: pydantic models of every section, and the JSON
Schema made from them (shipped as ``schemas/structure.schema.json``)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from posetsearch.names import module_name_problem
from posetsearch.structure.levels import Structure, from_levels

FORMAT = "posetsearch.structure"
VERSION = 1


# ---------------------------------------------------------------------------------------------
# The portable file


# module_name_problem (names.py) as a JSON Schema pattern, for the ASCII control characters
# (the pattern language of JSON Schema has no portable Unicode categories)
_NAME_PATTERN = r'^[^\x00-\x20\x7f,"](?:[^\x00-\x1f\x7f,"]*[^\x00-\x20\x7f,"])?$'


class _FileModel(BaseModel):
    # strict: as strict as the published schema (no "-1" for a number, no false for an index)
    model_config = ConfigDict(extra="allow", strict=True)


class FileEnv(_FileModel):
    id: str = Field(description="The environment id or entry point the structure was made for.")
    kwargs: dict[str, Any] = Field(
        default_factory=dict,
        description="Keyword arguments the environment was made with (gymnasium.make).",
    )
    max_episode_steps: int | None = Field(
        default=None, ge=1, description="The time limit per episode; null: the env's own."
    )


class FileModule(_FileModel):
    name: str = Field(
        min_length=1,
        description="Module name (unique among the modules): one printable line, no ',' or "
        "'\"', no leading or trailing space.",
        json_schema_extra={"pattern": _NAME_PATTERN},
    )

    @field_validator("name")
    @classmethod
    def _check_name(cls, value: str) -> str:

        if (problem := module_name_problem(value)) is not None:
            raise ValueError(f"module name {value[:60]!r} {problem}")
        return value

    index: int = Field(ge=0, description="Index of the action dimension this module drives.")
    bins: int = Field(ge=2, description="Number of evenly spaced bins, both bounds included.")
    low: float = Field(description="Lowest action value (bin 0).")
    high: float = Field(description="Highest action value (bin bins-1).")


class FileEdge(_FileModel):
    source: str = Field(description="A module of a higher (more confident) level.")
    target: str = Field(description="A module of a lower level that reads the source's Q-values.")


class FileUncertainty(_FileModel):
    estimator: str | None = Field(default=None, description="'q' or 'sigma', null if hand-made.")
    per_module: dict[str, float] = Field(
        default_factory=dict,
        description="Mean uncertainty of each module (lower = more confident).",
    )
    per_level: list[float] = Field(default_factory=list, description="Mean uncertainty per level.")


class FileNetwork(_FileModel):
    """What a consumer needs to rebuild the agent the structure was inferred with."""

    algorithm: str = Field(description="'ddqn' or 'noisy-ddqn' (the stage-1 agent).")
    trunk: list[int] = Field(description="Hidden sizes of the shared trunk (ReLU after each).")
    module_hidden: list[int] = Field(
        description="Hidden sizes of each action module (ReLU after each), then a linear layer "
        "with one output per bin."
    )
    module_inputs: str = Field(
        default="trunk output and the detached softmax of the Q-values of every module it "
        "has an edge from",
        description="What a module's first layer reads.",
    )
    bins: str = Field(
        default="evenly spaced from low to high, both bounds included",
        description="What bin i of a module means: low + i (high - low) / (bins - 1).",
    )
    noisy_trunk: bool | None = Field(default=None, description="Noisy layers in the trunk too.")
    noisy_bias: bool | None = Field(default=None, description="Noisy biases (not only weights).")
    module_bias: bool | None = Field(
        default=None, description="false: the action modules' layers have no bias (x W only)."
    )
    layer_norm: bool | None = Field(default=None, description="A LayerNorm after each trunk layer.")
    dueling: bool | None = Field(
        default=None, description="A dueling head per module: Q = V + A - mean(A)."
    )
    noisy_sigma0: float | None = Field(default=None, description="NoisyNet's sigma_0.")


class FileClustering(_FileModel):
    """How the levels came from the series (inferred files only)."""

    method: str = Field(description="The clustering algorithm.")
    n_clusters: int = Field(ge=1, description="The number of levels chosen.")
    inertias: list[float] = Field(default_factory=list, description="Inertia per candidate c.")
    rule: str | None = Field(default=None, description="Why this number of levels, in words.")
    order: str | None = Field(default=None, description="Which end of u is the top level.")


# a verdict check's name in files written before the 0.1.0 release, read by today's name
# ("separation" is the spec's rule, cluster.separation; the check asks whether there is an order)
EARLIER_CHECK_NAMES = {"separation": "order"}


class FileCheck(_FileModel):
    name: str
    ok: bool
    detail: str | None = None

    @field_validator("name")
    @classmethod
    def _todays_name(cls, name: str) -> str:
        return EARLIER_CHECK_NAMES.get(name, name)


class FileConfidence(_FileModel):
    """How sure the inference is (inferred files only)."""

    verdict: str = Field(description="'firm', or 'not firm (...)' with the failed checks.")
    firm: bool | None = Field(
        default=None,
        description="All six checks held (runs, bootstrap, settling, stop, order, series).",
    )
    resamples: int | None = Field(default=None, ge=0, description="Bootstrap resamples drawn.")
    distinct_resamples: int | None = Field(default=None, ge=0)
    exact: float | None = Field(
        default=None, ge=0, le=1, description="Fraction of resamples giving these levels."
    )
    checks: list[FileCheck] = Field(default_factory=list, description="Each check and detail.")


class FileSettlingPoint(_FileModel):
    episodes: int = Field(ge=0, description="Episodes of every run used at this point.")
    agreement: float = Field(ge=0, le=1, description="Agreement with the final levels.")
    levels: list[list[str]] = Field(description="The levels inferred from that prefix.")


class FileJointCheck(_FileModel):
    """One check of stop ``joint``: the levels of all runs' series after ``episodes`` each."""

    episodes: int = Field(ge=1, description="Episodes per run at this check.")
    steps: int = Field(ge=0, description="Env steps of all runs together so far.")
    runs: int = Field(ge=1)
    levels: list[list[str]] = Field(description="Levels at this check, top first.")
    p_values: list[float] = Field(
        default_factory=list, description="Each boundary's permutation p-value, top first."
    )
    decided: bool = Field(
        description="At least two levels, every boundary at cluster.separation_level."
    )


class FileStage1(_FileModel):
    stop_rule: str | None = None
    steps: int | None = Field(
        default=None, ge=0, description="Env steps of all stage-1 runs together."
    )
    ended: str | None = Field(
        default=None,
        description="stop joint: why stage 1 ended (settled after how many checks, or the "
        "step guard).",
    )
    joint_checks: list[FileJointCheck] | None = Field(
        default=None,
        description="stop joint: every check of all runs' series, in order (when the answer "
        "settled).",
    )
    max_steps: int | None = Field(default=None, ge=1)
    runs: int | None = Field(default=None, ge=1)
    runs_at_step_guard: list[int] = Field(
        default_factory=list, description="Runs the step guard ended before the stop rule."
    )
    ended_by_stop_rule: int | None = Field(default=None, ge=0)
    reached_target: int | None = Field(default=None, ge=0, description="Runs that reached S.")
    warning: str | None = Field(default=None, description="Runs the stop rule never ended.")
    dead_units: dict[str, float] | None = Field(
        default=None,
        description="Per module, the fraction of its hidden units that never activated over "
        "a run's last episode (mean over runs).",
    )
    sigma_at_init: dict[str, float] | None = Field(
        default=None,
        description="Per module, the fraction of its weight sigmas still at their initial "
        "value after a run's last episode (mean over runs; noisy networks only).",
    )


class FileProvenance(_FileModel):
    posetsearch_version: str | None = None
    seed: int | None = Field(default=None, ge=0)
    spec_name: str | None = None
    created: str | None = Field(default=None, description="ISO 8601 time of writing.")
    command: list[str] | None = Field(default=None, description="The command line.")


class StructureFile(_FileModel):
    """The portable structure file (``structure.json``), version 1.

    Readers need only ``modules``, ``levels`` and ``edges``. A module of level j reads the
    trunk output and softmax(q) of every module it has an edge from. More keys may be added
    within a version; a reader ignores keys it does not know.
    """

    format: Literal["posetsearch.structure"] = Field(description="Always 'posetsearch.structure'.")
    version: Literal[1] = Field(description="Format version; readers refuse versions they lack.")
    env: FileEnv
    modules: list[FileModule] = Field(min_length=1)
    levels: list[list[str]] = Field(
        min_length=1,
        description="Module names per level, top first; together the levels hold every module "
        "once.",
    )
    edges: list[FileEdge] = Field(description="Explicit parent -> child pairs.")
    independent: bool = Field(default=False, description="One trunk per module (IDDQN).")
    uncertainty: FileUncertainty = Field(default_factory=FileUncertainty)
    network: FileNetwork | None = Field(
        default=None, description="The network the structure was inferred with."
    )
    clustering: FileClustering | None = None
    confidence: FileConfidence | None = None
    settling: list[FileSettlingPoint] | None = Field(
        default=None, description="Levels inferred from growing prefixes of the runs."
    )
    stage1: FileStage1 | None = None
    provenance: FileProvenance = Field(
        default_factory=FileProvenance, description="What produced this file."
    )

    def structure(self) -> Structure:
        return from_levels(self.levels, label="file")


def structure_json_schema() -> dict[str, Any]:
    """The JSON Schema of the structure file (shipped as ``schemas/structure.schema.json``)."""
    schema = StructureFile.model_json_schema()
    # non-empty levels, no name twice within one: said here, not as pydantic constraints, so
    # that load_structure's own message ("a level is empty") names the problem
    schema["properties"]["levels"]["items"].update(minItems=1, uniqueItems=True)
    # the same module or edge twice (module names and indices must also be unique: a rule
    # JSON Schema cannot say of one field of the items, which load_structure checks)
    schema["properties"]["modules"]["uniqueItems"] = True
    schema["properties"]["edges"]["uniqueItems"] = True
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": "https://posetsearch.dev/schemas/structure-v1.json",
        "title": "posetsearch structure file, version 1",
        **{k: v for k, v in schema.items() if k != "title"},
    }
