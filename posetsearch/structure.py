"""Structures: ordered levels of action modules, their DAG, and the portable structure file.

In memory a :class:`Structure` is a tuple of levels (top first). Its DAG has every
(higher level -> lower level) pair as an edge, the transitive closure of the level order, as
METHOD.md section 2 decides. On disk the structure file (``structure.json``) carries the
levels, the explicit edges, the modules with their bins and bounds, the uncertainty that
produced it and its provenance; :func:`load_structure` checks all of it.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import networkx as nx
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from .errors import StructureError

FORMAT = "posetsearch.structure"
VERSION = 1


@dataclass(frozen=True)
class Structure:
    """Levels of module names, top (most confident) first.

    ``independent`` means one separate trunk per module (IDDQN); it has a single level.
    """

    levels: tuple[tuple[str, ...], ...]
    independent: bool = False
    label: str = "custom"

    @property
    def names(self) -> list[str]:
        return [n for level in self.levels for n in level]

    def level_of(self) -> dict[str, int]:
        return {n: j for j, level in enumerate(self.levels) for n in level}

    def edges(self) -> list[tuple[str, str]]:
        """Every (higher -> lower) pair: a module reads all modules of the levels above."""
        return [
            (src, dst)
            for j, upper in enumerate(self.levels)
            for lower in self.levels[j + 1 :]
            for src in upper
            for dst in lower
        ]

    def to_networkx(self) -> nx.DiGraph:
        graph = nx.DiGraph()
        for j, level in enumerate(self.levels):
            for name in level:
                graph.add_node(name, level=j)
        graph.add_edges_from(self.edges())
        return graph

    def inverse(self) -> Structure:
        return Structure(tuple(reversed(self.levels)), self.independent, f"inverse({self.label})")

    def check_partition(self, names: Sequence[str], where: str) -> None:
        """Raise unless the levels partition exactly ``names``."""
        flat = self.names
        if any(not level for level in self.levels):
            raise StructureError("a level is empty", where=where)
        dupes = _duplicates(flat)
        if dupes:
            raise StructureError(f"module(s) {dupes} appear in more than one place", where=where)
        unknown = sorted(set(flat) - set(names))
        if unknown:
            raise StructureError(
                f"unknown module(s) {unknown[:10]}; the modules are {list(names)[:20]}",
                where=where,
            )
        present = set(flat)
        missing = [n for n in names if n not in present]
        if missing:
            raise StructureError(
                f"levels must partition all modules; missing {missing}", where=where
            )

    def describe(self) -> str:
        text = " > ".join("{" + ", ".join(level) + "}" for level in self.levels)
        return f"independent {text}" if self.independent else text


def parallel(names: Sequence[str]) -> Structure:
    """BDQN: one level, every module sees only the trunk."""
    return Structure((tuple(names),), label="parallel")


def sequential(names: Sequence[str]) -> Structure:
    """SDQN: a total order in index order."""
    return Structure(tuple((n,) for n in names), label="sequential")


def independent(names: Sequence[str]) -> Structure:
    """IDDQN: one separate agent (own trunk) per dimension."""
    return Structure((tuple(names),), independent=True, label="independent")


def from_levels(levels: Iterable[Iterable[str]], label: str = "custom") -> Structure:
    return Structure(tuple(tuple(level) for level in levels), label=label)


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
        from .names import module_name_problem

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
    noisy_sigma0: float | None = Field(default=None, description="NoisyNet's sigma_0.")


class FileClustering(_FileModel):
    """How the levels came from the series (inferred files only)."""

    method: str = Field(description="The clustering algorithm.")
    n_clusters: int = Field(ge=1, description="The number of levels chosen.")
    inertias: list[float] = Field(default_factory=list, description="Inertia per candidate c.")
    rule: str | None = Field(default=None, description="Why this number of levels, in words.")
    order: str | None = Field(default=None, description="Which end of u is the top level.")


class FileCheck(_FileModel):
    name: str
    ok: bool
    detail: str | None = None


class FileConfidence(_FileModel):
    """How sure the inference is (inferred files only)."""

    verdict: str = Field(description="'firm', or 'not firm (...)' with the failed checks.")
    firm: bool | None = Field(default=None, description="All four checks held.")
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


class FileStage1(_FileModel):
    stop_rule: str | None = None
    max_steps: int | None = Field(default=None, ge=1)
    runs: int | None = Field(default=None, ge=1)
    runs_at_step_guard: list[int] = Field(
        default_factory=list, description="Runs the step guard ended before the stop rule."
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
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": "https://posetsearch.dev/schemas/structure-v1.json",
        "title": "posetsearch structure file, version 1",
        **{k: v for k, v in schema.items() if k != "title"},
    }


def build_file(
    structure: Structure,
    env_id: str,
    modules: Sequence[Any],
    uncertainty: dict[str, Any] | None = None,
    provenance: dict[str, Any] | None = None,
    env_kwargs: dict[str, Any] | None = None,
    max_episode_steps: int | None = None,
    network: dict[str, Any] | None = None,
) -> StructureFile:
    """Assemble a structure file for ``modules`` (objects with name/index/bins/low/high);
    ``network`` holds :class:`FileNetwork`'s fields."""
    return StructureFile(
        format=FORMAT,
        version=VERSION,
        env=FileEnv(id=env_id, kwargs=env_kwargs or {}, max_episode_steps=max_episode_steps),
        modules=[
            FileModule(name=m.name, index=m.index, bins=m.bins, low=m.low, high=m.high)
            for m in modules
        ],
        levels=[list(level) for level in structure.levels],
        edges=[FileEdge(source=s, target=t) for s, t in structure.edges()],
        independent=structure.independent,
        uncertainty=FileUncertainty(**(uncertainty or {})),
        network=FileNetwork(**network) if network is not None else None,
        provenance=FileProvenance(**(provenance or {})),
    )


def _duplicates(items: Sequence[str]) -> list[str]:
    """The items that occur more than once (linear: files may hold many modules)."""
    from collections import Counter

    return sorted(n for n, c in Counter(items).items() if c > 1)


def check_file(data: StructureFile, where: str) -> Structure:
    """The checks beyond the schema: partition, edges downward and acyclic, and complete.
    Every check is linear in the modules and edges."""
    names = [m.name for m in data.modules]
    dupes = _duplicates(names)
    if dupes:
        raise StructureError(f"duplicate module name(s) {dupes}", where=f"{where}: modules")
    indices = sorted(m.index for m in data.modules)
    if indices != list(range(len(names))):
        raise StructureError(
            f"module indices must be 0..{len(names) - 1} once each, got {indices}",
            where=f"{where}: modules",
        )
    for m in data.modules:
        if not m.low < m.high:
            raise StructureError(
                f"module '{m.name}' has low {m.low} not below high {m.high}",
                where=f"{where}: modules",
            )
    structure = data.structure()
    structure.check_partition(names, where=f"{where}: levels")
    level = structure.level_of()
    graph = nx.DiGraph()
    graph.add_nodes_from(names)
    for e in data.edges:
        for end in (e.source, e.target):
            if end not in level:
                raise StructureError(
                    f"edge {e.source} -> {e.target} names unknown module '{end}'",
                    where=f"{where}: edges",
                )
        graph.add_edge(e.source, e.target)
    if not nx.is_directed_acyclic_graph(graph):
        cycle = nx.find_cycle(graph)
        raise StructureError(
            f"edges form a cycle: {' -> '.join(u for u, _ in cycle)} -> {cycle[0][0]}",
            where=f"{where}: edges",
        )
    for e in data.edges:
        if level[e.source] >= level[e.target]:
            raise StructureError(
                f"edge {e.source} -> {e.target} goes from level {level[e.source]} to level "
                f"{level[e.target]}; edges must go down (to a higher level number)",
                where=f"{where}: edges",
            )
    expected = set(structure.edges())
    given = {(e.source, e.target) for e in data.edges}
    if given != expected:
        missing = sorted(expected - given)[:3]
        raise StructureError(
            "edges must be every (higher level -> lower level) pair, as the levels imply "
            f"(METHOD.md section 2); missing e.g. {missing}",
            where=f"{where}: edges",
        )
    if data.independent and len(structure.levels) != 1:
        raise StructureError("an independent structure has exactly one level", where=where)
    return Structure(structure.levels, data.independent, label=Path(where).name)


def parse_structure(raw: Any, where: str) -> StructureFile:
    """Validate parsed JSON as a structure file (schema plus :func:`check_file`)."""
    if isinstance(raw, dict):
        if raw.get("format") != FORMAT:
            raise StructureError(
                f"not a structure file: format is {raw.get('format')!r}, expected {FORMAT!r}",
                where=where,
            )
        version = raw.get("version")
        if type(version) is not int or version != VERSION:  # true == 1 in Python, not in JSON
            raise StructureError(
                f"structure file version {raw.get('version')!r} is not supported "
                f"(this posetsearch reads version {VERSION})",
                where=where,
            )
    try:
        data = StructureFile.model_validate(raw)
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in err['loc']) or '(top level)'}: {err['msg']}"
            for err in exc.errors()[:5]
        )
        raise StructureError(f"invalid structure file: {problems}", where=where) from None
    check_file(data, where)
    return data


MAX_STRUCTURE_BYTES = 64 << 20  # far above a 20,000-module file's few MB


def read_structure_file(path: str | Path) -> StructureFile:
    """Read and validate a structure file, without an environment."""
    import os
    import stat

    path = Path(path)
    try:
        info = os.stat(path)
        if not stat.S_ISREG(info.st_mode):  # a FIFO would hang, /dev/zero fill memory
            raise StructureError("not a regular file (a structure file is JSON)", where=str(path))
        if info.st_size > MAX_STRUCTURE_BYTES:
            raise StructureError(
                f"{info.st_size:,} bytes: a structure file is at most "
                f"{MAX_STRUCTURE_BYTES:,} bytes",
                where=str(path),
            )
        with path.open("rb") as f:
            text = f.read(MAX_STRUCTURE_BYTES + 1).decode("utf-8")
        raw = json.loads(text)
    except FileNotFoundError:
        raise StructureError("structure file not found", where=str(path)) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise StructureError(f"cannot read structure file: {exc}", where=str(path)) from None
    except json.JSONDecodeError as exc:
        raise StructureError(
            f"not valid JSON (line {exc.lineno}, column {exc.colno}): {exc.msg}", where=str(path)
        ) from None
    except RecursionError:
        raise StructureError("JSON nested too deeply", where=str(path)) from None
    return parse_structure(raw, str(path))


def check_against_modules(data: StructureFile, modules: Sequence[Any], where: str) -> None:
    """Raise unless the file's modules match the environment's (names, count, bins, bounds)."""
    env_names = [m.name for m in modules]
    file_names = [m.name for m in sorted(data.modules, key=lambda m: m.index)]
    if len(file_names) != len(env_names):
        raise StructureError(
            f"the file has {len(file_names)} modules but the environment has {len(env_names)} "
            f"action dimensions ({env_names})",
            where=where,
        )
    if file_names != env_names:
        raise StructureError(
            f"module names {file_names} do not match the environment's {env_names}", where=where
        )
    by_name = {m.name: m for m in data.modules}
    for m in modules:
        f = by_name[m.name]
        if f.bins != m.bins:
            raise StructureError(
                f"module '{m.name}' has {f.bins} bins in the file but {m.bins} in the spec",
                where=where,
            )
        if abs(f.low - m.low) > 1e-6 or abs(f.high - m.high) > 1e-6:
            raise StructureError(
                f"module '{m.name}' bounds [{f.low}, {f.high}] differ from the environment's "
                f"[{m.low}, {m.high}]",
                where=where,
            )


def load_structure(path: str | Path, env: Any = None) -> Structure:
    """Load a structure file; given ``env``, check that the file fits it.

    ``env`` is a gymnasium ``Env`` (names, count and bounds are checked; bins are a choice of
    the spec, not of the env) or a sequence of modules with ``name``, ``bins``, ``low`` and
    ``high`` such as a plan's (bins checked too).
    """
    data = read_structure_file(path)
    if env is not None:
        if hasattr(env, "action_space"):
            from .envs.make import resolve_modules
            from .spec import ActionsSpec

            by_name = {m.name: m.bins for m in data.modules}
            modules = resolve_modules(env, ActionsSpec())
            env = [
                type(m)(m.name, m.index, by_name.get(m.name, m.bins), m.low, m.high)
                for m in modules
            ]
        check_against_modules(data, env, str(path))
    return Structure(
        tuple(tuple(level) for level in data.levels), data.independent, label=Path(path).name
    )


def write_schema_file(path: str | Path) -> None:
    Path(path).write_text(json.dumps(structure_json_schema(), indent=2) + "\n", encoding="utf-8")
