"""A structure in memory: ordered levels of action modules (top first) and their DAG, in
which every (higher level -> lower level) pair is an edge: the transitive closure of the
level order, as docs/concepts.md section 2 decides."""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import networkx as nx

from posetsearch.errors import StructureError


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
        dupes = duplicates(flat)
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


def duplicates(items: Sequence[str]) -> list[str]:
    """The items that occur more than once (linear: files may hold many modules)."""

    return sorted(n for n, c in Counter(items).items() if c > 1)
