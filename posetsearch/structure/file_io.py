"""Writing and reading structure files: assemble one, and check one beyond its schema
(partition, edges downward and acyclic, complete) and against an environment's modules."""

from __future__ import annotations

import json
import os
import stat
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import networkx as nx
from pydantic import ValidationError

from posetsearch.errors import StructureError
from posetsearch.structure.file_model import (
    FORMAT,
    VERSION,
    FileClustering,
    FileConfidence,
    FileEdge,
    FileEnv,
    FileModule,
    FileNetwork,
    FileProvenance,
    FileSettlingPoint,
    FileStage1,
    FileUncertainty,
    StructureFile,
    structure_json_schema,
)
from posetsearch.structure.levels import Structure, duplicates


def build_file(
    structure: Structure,
    env_id: str,
    modules: Sequence[Any],
    uncertainty: dict[str, Any] | None = None,
    provenance: dict[str, Any] | None = None,
    env_kwargs: dict[str, Any] | None = None,
    max_episode_steps: int | None = None,
    network: dict[str, Any] | None = None,
    *,
    clustering: FileClustering | dict[str, Any] | None = None,
    stage1: FileStage1 | dict[str, Any] | None = None,
    confidence: FileConfidence | dict[str, Any] | None = None,
    settling: Sequence[FileSettlingPoint | dict[str, Any]] | None = None,
) -> StructureFile:
    """Assemble a structure file for ``modules`` (objects with name/index/bins/low/high);
    ``network`` holds :class:`FileNetwork`'s fields. The records of how the structure was
    found (``clustering``, ``stage1``, ``confidence``, ``settling``) are typed parts, each
    checked against its section's model here, so what is written is the model."""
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
        clustering=_part(FileClustering, clustering),
        confidence=_part(FileConfidence, confidence),
        settling=None if settling is None else [_part(FileSettlingPoint, p) for p in settling],
        stage1=_part(FileStage1, stage1),
        provenance=FileProvenance(**(provenance or {})),
    )


def _part(model: type[Any], value: Any) -> Any:
    return value if value is None or isinstance(value, model) else model.model_validate(value)


def check_file(data: StructureFile, where: str) -> Structure:
    """The checks beyond the schema: partition, edges downward and acyclic, and complete.
    Every check is linear in the modules and edges."""
    names = [m.name for m in data.modules]
    dupes = duplicates(names)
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
    _check_complete(structure, data.edges, where)
    if data.independent and len(structure.levels) != 1:
        raise StructureError("an independent structure has exactly one level", where=where)
    return Structure(structure.levels, data.independent, label=Path(where).name)


def _check_complete(structure: Structure, edges: Sequence[FileEdge], where: str) -> None:
    """The given edges must be every (higher level -> lower level) pair. They are already
    known to go downward between known modules, so it suffices that they are distinct and
    as many as the levels imply: counted from the level sizes, never listed (a chain of
    20,000 modules implies 2e8 of them)."""
    sizes = [len(level) for level in structure.levels]
    implied, above = 0, 0
    for size in sizes:
        implied += above * size
        above += size
    given = {(e.source, e.target) for e in edges}
    if len(given) != len(edges):
        raise StructureError("an edge is listed twice", where=f"{where}: edges")
    if len(given) == implied:
        return
    missing = []  # a few examples, found without listing every implied pair
    for src, dst in _implied_edges(structure):
        if (src, dst) not in given:
            missing.append((src, dst))
            if len(missing) == 3:
                break
    raise StructureError(
        "edges must be every (higher level -> lower level) pair, as the levels imply "
        f"({implied:,} here, {len(given):,} given); missing e.g. {missing}",
        where=f"{where}: edges",
    )


def _implied_edges(structure: Structure):
    for j, upper in enumerate(structure.levels):
        for lower in structure.levels[j + 1 :]:
            for src in upper:
                for dst in lower:
                    yield src, dst


def _refuse_duplicate_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    keys = [k for k, _ in pairs]
    dupes = duplicates(keys)
    if dupes:
        raise _JSONRefusal(f"key {dupes[0]!r} appears twice in one object")
    return dict(pairs)


def _refuse_constant(name: str) -> Any:
    raise _JSONRefusal(f"{name} is not a number JSON allows (bounds and figures are finite)")


MAX_INT_DIGITS = 30


def _bounded_int(text: str) -> int:
    if len(text.lstrip("-")) > MAX_INT_DIGITS:
        raise _JSONRefusal(f"an integer of {len(text):,} digits (at most {MAX_INT_DIGITS})")
    return int(text)


def _finite_float(text: str) -> float:
    value = float(text)
    if value in (float("inf"), float("-inf")):
        raise _JSONRefusal(f"{text[:40]} overflows a float (bounds and figures are finite)")
    return value


class _JSONRefusal(ValueError):
    """What strict JSON reading refuses: a duplicate key, NaN or Infinity, a huge number."""


def strict_json_loads(text: str) -> Any:
    """``json.loads`` that refuses what JSON parsers disagree on or Python would blow up on:
    duplicate keys (which one wins differs between readers), NaN and Infinity (not JSON),
    and numbers too large for a float or of more than 30 digits."""
    return json.loads(
        text,
        object_pairs_hook=_refuse_duplicate_keys,
        parse_constant=_refuse_constant,
        parse_int=_bounded_int,
        parse_float=_finite_float,
    )


def parse_structure(raw: Any, where: str) -> StructureFile:
    """Validate parsed JSON as a structure file (schema plus :func:`check_file`)."""
    if isinstance(raw, dict):
        if raw.get("format") != FORMAT:
            raise StructureError(
                f"not a structure file: format is {raw.get('format')!r}, expected {FORMAT!r}",
                where=where,
            )
        version = raw.get("version")
        if type(version) is not int:  # true == 1 in Python, not in JSON; "1" is text
            raise StructureError(
                f"version must be a whole number, got {json.dumps(version)[:40]} "
                f"(this posetsearch reads version {VERSION})",
                where=where,
            )
        if version != VERSION:
            raise StructureError(
                f"structure file version {version} is not supported "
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
        raw = strict_json_loads(text)
    except _JSONRefusal as exc:
        raise StructureError(f"not accepted as JSON: {exc}", where=str(path)) from None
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


def load_structure(path: str | Path, modules: Sequence[Any] | None = None) -> Structure:
    """Load a structure file; given ``modules`` (objects with ``name``, ``bins``, ``low`` and
    ``high``, such as a plan's), check that the file fits them. ``posetsearch.load_structure``
    also takes a gymnasium env."""
    data = read_structure_file(path)
    if modules is not None:
        check_against_modules(data, modules, str(path))
    return Structure(
        tuple(tuple(level) for level in data.levels), data.independent, label=Path(path).name
    )


def write_schema_file(path: str | Path) -> None:
    Path(path).write_text(json.dumps(structure_json_schema(), indent=2) + "\n", encoding="utf-8")
