"""``posetsearch show``: a structure file as text, or converted by networkx."""

from __future__ import annotations

import io
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import networkx as nx

from posetsearch.errors import PosetsearchError
from posetsearch.optional import optional_import
from posetsearch.structure import read_structure_file

#: ``show --format`` NAME -> a function of (path, graph, file model) to the output text;
#: a new format is one function and one entry here (the CLI's help and the check read it)
Formatter = Callable[[Path, nx.DiGraph, Any], str]
FORMATTERS: dict[str, Formatter] = {}


def formatter(name: str) -> Callable[[Formatter], Formatter]:
    """Register a ``show`` format under ``name``."""

    def register(fn: Formatter) -> Formatter:
        FORMATTERS[name] = fn
        return fn

    return register


def _graph(path: Path) -> tuple[nx.DiGraph, object]:
    data = read_structure_file(path)
    structure = data.structure()
    graph = structure.to_networkx()
    unc = data.uncertainty.per_module
    for m in data.modules:
        graph.nodes[m.name].update(
            index=m.index,
            bins=m.bins,
            low=m.low,
            high=m.high,
            **({"uncertainty": unc[m.name]} if m.name in unc else {}),
        )
    return graph, data


def render_structure(path: Path, fmt: str = "text") -> str:
    """The file at ``path`` in ``fmt`` (one of :data:`FORMATTERS`)."""
    if fmt not in FORMATTERS:
        raise PosetsearchError(
            f"unknown format {fmt!r}; choose one of {', '.join(FORMATTERS)}", where="--format"
        )
    graph, data = _graph(Path(path))
    return FORMATTERS[fmt](Path(path), graph, data)


@formatter("text")
def _text(path: Path, graph: nx.DiGraph, data) -> str:
    unc = data.uncertainty
    prov = data.provenance.model_dump(exclude_none=True)
    lines = [
        f"{path}: {data.env.id}, {len(data.modules)} modules, {len(data.levels)} level(s)"
        + (" (independent trunks)" if data.independent else ""),
    ]
    for j, level in enumerate(data.levels):
        parts = [f"{n} ({unc.per_module[n]:.4g})" if n in unc.per_module else n for n in level]
        lines.append(f"  L{j}: " + ", ".join(parts))
    lines.append(f"  edges: {len(data.edges)} (every higher -> lower pair)")
    if unc.estimator:
        lines.append(f"  estimator: u_{unc.estimator}")
    if data.confidence is not None:
        lines.append(f"  confidence: {data.confidence.verdict}")
    if prov:
        lines.append(
            f"  made by posetsearch {prov.get('posetsearch_version', '?')} on "
            f"{prov.get('created', '?')}, seed {prov.get('seed', '?')}, "
            f"n = {prov.get('n', '?')}, k = {prov.get('k', '?')}"
        )
    return "\n".join(lines)


@formatter("dot")
def _dot(path: Path, graph: nx.DiGraph, data) -> str:
    optional_import(  # networkx writes dot through pydot
        "pydot",
        message="dot output needs pydot: pip install 'posetsearch[dot]' (or use --format "
        "graphml or node-link)",
        where="--format",
    )

    # pydot quotes an id only where it thinks it must: it leaves `<...>` bare (an HTML label)
    # and does not double a trailing backslash, so every id and text value is quoted here.
    def quoted(value: object) -> object:
        if not isinstance(value, str):
            return value
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'

    safe = nx.relabel_nodes(graph, {n: quoted(n) for n in graph.nodes})
    for _, attrs in safe.nodes(data=True):
        attrs.update({key: quoted(value) for key, value in attrs.items()})
    return nx.nx_pydot.to_pydot(safe).to_string()


@formatter("graphml")
def _graphml(path: Path, graph: nx.DiGraph, data) -> str:

    buf = io.BytesIO()
    nx.write_graphml(graph, buf)
    return buf.getvalue().decode("utf-8")


@formatter("node-link")
def _node_link(path: Path, graph: nx.DiGraph, data) -> str:

    return json.dumps(nx.node_link_data(graph, edges="edges"), indent=2)


FORMATS = tuple(FORMATTERS)  # the names, in registration order
