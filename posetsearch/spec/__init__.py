"""The YAML spec: pydantic models, safe loading with line numbers, and ``--set`` overrides.

Every field says what it does where it is defined; ``posetsearch schema spec`` and the docs' spec
reference come from these descriptions. Config is data: nothing here evaluates a string.
One module per part: ``base`` (what every section shares), ``environment``, ``learning``,
``probing``, ``search``, ``root`` (the whole spec) and ``loading``.
"""

from posetsearch.spec.base import Float, Int, PosInt, Section
from posetsearch.spec.environment import DEFAULT_BINS, ActionsSpec, EnvSpec
from posetsearch.spec.learning import AgentSpec, EpsilonSpec, LogSpec, NetworkSpec, TrainSpec
from posetsearch.spec.loading import (
    MAX_DEPTH,
    MAX_NODES,
    MAX_SPEC_BYTES,
    SHIPPED_SPECS,
    SHORTHANDS,
    apply_override,
    check_search_space,
    check_yaml_tree,
    load_spec,
    resolve_spec_path,
    shipped_specs,
    spec_json_schema,
    spec_path,
    spec_to_yaml,
    unwrap_model,
    validate_spec_data,
)
from posetsearch.spec.probing import ClusterSpec, ProbeSpec, needs_noisy
from posetsearch.spec.root import Spec
from posetsearch.spec.search import Levels, RangeSpec, SearchSpec

__all__ = [
    "DEFAULT_BINS",
    "MAX_DEPTH",
    "MAX_NODES",
    "MAX_SPEC_BYTES",
    "SHIPPED_SPECS",
    "SHORTHANDS",
    "ActionsSpec",
    "AgentSpec",
    "ClusterSpec",
    "EnvSpec",
    "EpsilonSpec",
    "Float",
    "Int",
    "Levels",
    "LogSpec",
    "NetworkSpec",
    "PosInt",
    "ProbeSpec",
    "RangeSpec",
    "SearchSpec",
    "Section",
    "Spec",
    "TrainSpec",
    "apply_override",
    "check_search_space",
    "check_yaml_tree",
    "load_spec",
    "needs_noisy",
    "resolve_spec_path",
    "shipped_specs",
    "spec_json_schema",
    "spec_path",
    "spec_to_yaml",
    "unwrap_model",
    "validate_spec_data",
]
