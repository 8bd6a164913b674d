"""Structures: ordered levels of action modules, their DAG, and the portable structure file.

In memory a :class:`Structure` is a tuple of levels (top first). Its DAG has every
(higher level -> lower level) pair as an edge, the transitive closure of the level order, as
docs/concepts.md section 2 decides. On disk the structure file (``structure.json``) carries the
levels, the explicit edges, the modules with their bins and bounds, the uncertainty that
produced it and its provenance; :func:`load_structure` checks all of it.
"""

from posetsearch.structure.file_io import (
    MAX_STRUCTURE_BYTES,
    build_file,
    check_against_modules,
    check_file,
    load_structure,
    parse_structure,
    read_structure_file,
    write_schema_file,
)
from posetsearch.structure.file_model import FORMAT, VERSION, StructureFile, structure_json_schema
from posetsearch.structure.levels import Structure, from_levels, independent, parallel, sequential

__all__ = [
    "FORMAT",
    "MAX_STRUCTURE_BYTES",
    "VERSION",
    "Structure",
    "StructureFile",
    "build_file",
    "check_against_modules",
    "check_file",
    "from_levels",
    "independent",
    "load_structure",
    "parallel",
    "parse_structure",
    "read_structure_file",
    "sequential",
    "structure_json_schema",
    "write_schema_file",
]
