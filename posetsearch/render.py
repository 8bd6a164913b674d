"""``posetsearch show``: a structure file as text, or converted by networkx."""

from __future__ import annotations

import io
import json
from pathlib import Path

import networkx as nx

from .errors import PosetsearchError
from .structure import read_structure_file

FORMATS = ("text", "dot", "graphml", "node-link")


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
    """The file at ``path`` in ``fmt`` (text | dot | graphml | node-link)."""
    if fmt not in FORMATS:
        raise PosetsearchError(
            f"unknown format {fmt!r}; choose one of {', '.join(FORMATS)}", where="--format"
        )
    graph, data = _graph(Path(path))
    if fmt == "dot":
        try:
            import pydot  # noqa: F401  (networkx writes dot through it)
        except ImportError:
            raise PosetsearchError(
                "dot output needs pydot: pip install 'posetsearch[dot]' (or use --format "
                "graphml or node-link)",
                where="--format",
            ) from None
        return nx.nx_pydot.to_pydot(graph).to_string()
    if fmt == "graphml":
        buf = io.BytesIO()
        nx.write_graphml(graph, buf)
        return buf.getvalue().decode("utf-8")
    if fmt == "node-link":
        return json.dumps(nx.node_link_data(graph, edges="edges"), indent=2)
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
