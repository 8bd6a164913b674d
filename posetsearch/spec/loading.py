"""Reading a spec: safe YAML, errors naming file, line and field, ``--set``, shipped specs."""

from __future__ import annotations

import difflib
import os
import stat
import types
import typing
from pathlib import Path
from typing import Annotated, Any

import yaml
from pydantic import (
    BaseModel,
    ValidationError,
)

from posetsearch.errors import SpecError
from posetsearch.spec.root import Spec
from posetsearch.spec.search import RangeSpec

# ---------------------------------------------------------------------------------------------
# Loading


def unwrap_model(annotation: Any) -> type[BaseModel] | None:
    """The pydantic model inside ``X | None`` / ``Annotated[X, ...]``, if any."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    origin = typing.get_origin(annotation)
    if origin is Annotated:
        return unwrap_model(typing.get_args(annotation)[0])
    if origin in (typing.Union, types.UnionType):
        for arg in typing.get_args(annotation):
            found = unwrap_model(arg)
            if found is not None:
                return found
    return None


def _model_at(path: tuple[Any, ...]) -> type[BaseModel] | None:
    """The model class whose fields live at ``path`` (None where the path leaves the models)."""
    model: type[BaseModel] | None = Spec
    for part in path:
        if model is None or part not in model.model_fields:
            return None
        model = unwrap_model(model.model_fields[part].annotation)
    return model


def _node_at(root: yaml.Node | None, loc: tuple[Any, ...]) -> tuple[yaml.Node | None, bool]:
    """The YAML node deepest along ``loc``; the flag says whether ``loc`` ended on a key."""
    node = root
    for i, part in enumerate(loc):
        if isinstance(node, yaml.MappingNode):
            for key, value in node.value:
                if key.value == str(part):
                    if i == len(loc) - 1:
                        return key, True
                    node = value
                    break
            else:
                return node, False
        elif isinstance(node, yaml.SequenceNode) and isinstance(part, int):
            if part >= len(node.value):
                return node, False
            node = node.value[part]
        else:
            return node, False
    return node, False


def _describe(errors: list[dict[str, Any]], source: str, root: yaml.Node | None) -> str:
    lines = []
    for err in errors:
        loc = tuple(p for p in err["loc"] if not (isinstance(p, str) and "[" in p))
        field = ".".join(str(p) for p in loc) or "(top level)"
        node, _ = _node_at(root, loc)
        where = f"{source}:{node.start_mark.line + 1}" if node is not None else source
        msg = err["msg"].removeprefix("Value error, ")
        if err["type"] == "extra_forbidden":
            known = list((_model_at(loc[:-1]) or Spec).model_fields)
            close = difflib.get_close_matches(str(loc[-1]), known, n=1)
            msg = f"unknown key '{loc[-1]}'"
            msg += f" (did you mean '{close[0]}'?)" if close else f" (known: {', '.join(known)})"
        elif err["type"] == "missing":
            msg = "required field is missing"
        elif loc and "input" in err and err["type"] not in ("model_type", "dict_type"):
            msg += f" (got {_short(repr(err['input']))})"
        lines.append(f"{where}: {field}: {msg}")
    return "\n".join(lines)


def _short(text: str, limit: int = 200) -> str:
    """Values quoted in messages are cut: a spec may hold a huge value (an alias bomb)."""
    return text if len(text) <= limit else text[:limit] + f"... ({len(text):,} characters)"


MAX_SPEC_BYTES = 1 << 20  # a spec is a page of YAML; 1 MiB leaves room for generated ones
MAX_DEPTH = 64  # nesting a spec or --set value may have
MAX_NODES = 100_000  # YAML nodes after aliases are expanded


def check_yaml_depth(text: str, source: str) -> None:
    """Refuse nesting deeper than ``MAX_DEPTH`` before a tree is built: PyYAML's composer
    recurses once per level, so a kilobyte of brackets would end in a RecursionError. The
    event stream is read by a state machine (no recursion) and stopped at the limit."""
    depth = 0
    for event in yaml.parse(text, Loader=yaml.SafeLoader):
        if isinstance(event, (yaml.SequenceStartEvent, yaml.MappingStartEvent)):
            depth += 1
            if depth > MAX_DEPTH:
                line = event.start_mark.line + 1 if event.start_mark is not None else "?"
                raise SpecError(f"nesting deeper than {MAX_DEPTH} levels", where=f"{source}:{line}")
        elif isinstance(event, (yaml.SequenceEndEvent, yaml.MappingEndEvent)):
            depth -= 1


def check_yaml_tree(root: yaml.Node | None, source: str) -> None:
    """Refuse what yaml.safe_load would accept but no spec needs: duplicate keys (PyYAML keeps
    the last silently), nesting deeper than ``MAX_DEPTH``, and aliases that expand to more than
    ``MAX_NODES`` nodes (a few hundred bytes of chained anchors can expand to billions)."""
    stack: list[tuple[yaml.Node, int]] = [(root, 1)] if root is not None else []
    visited = 0
    while stack:
        node, depth = stack.pop()
        visited += 1
        if visited > MAX_NODES:
            raise SpecError(
                f"the YAML expands to more than {MAX_NODES:,} nodes (through aliases '*'); a "
                "spec needs far fewer: write the values out",
                where=source,
            )
        if depth > MAX_DEPTH:
            raise SpecError(
                f"nesting deeper than {MAX_DEPTH} levels",
                where=f"{source}:{node.start_mark.line + 1}",
            )
        if isinstance(node, yaml.MappingNode):
            first: dict[str, int] = {}
            for key, value in node.value:
                line = key.start_mark.line + 1
                if isinstance(key, yaml.ScalarNode):
                    if key.value in first:
                        raise SpecError(
                            f"duplicate key '{_short(key.value, 60)}' (first at line "
                            f"{first[key.value]}, again at line {line}); YAML would keep only "
                            "the last",
                            where=f"{source}:{line}",
                        )
                    first[key.value] = line
                stack.append((key, depth + 1))
                stack.append((value, depth + 1))
        elif isinstance(node, yaml.SequenceNode):
            stack.extend((child, depth + 1) for child in node.value)


def _read_spec_text(path: Path, source: str) -> str:
    """The spec file's text: a regular file of at most ``MAX_SPEC_BYTES`` (never a FIFO or a
    device such as /dev/zero, which would hang or fill memory)."""

    try:
        info = os.stat(path)
    except FileNotFoundError:
        raise SpecError(
            "spec file not found (shipped specs, usable by bare name: "
            + ", ".join(shipped_specs())
            + ")",
            where=source,
        ) from None
    except OSError as exc:
        raise SpecError(f"cannot read spec file: {exc.strerror}", where=source) from None
    if not stat.S_ISREG(info.st_mode):
        raise SpecError("not a regular file (a spec is a YAML file)", where=source)
    if info.st_size > MAX_SPEC_BYTES:
        raise SpecError(
            f"{info.st_size:,} bytes: a spec is at most {MAX_SPEC_BYTES:,} bytes", where=source
        )
    try:
        with path.open("rb") as f:
            data = f.read(MAX_SPEC_BYTES + 1)
        if len(data) > MAX_SPEC_BYTES:
            raise SpecError(f"a spec is at most {MAX_SPEC_BYTES:,} bytes", where=source)
        return data.decode("utf-8")
    except OSError as exc:
        raise SpecError(f"cannot read spec file: {exc.strerror}", where=source) from None
    except UnicodeDecodeError as exc:
        raise SpecError(f"cannot read spec file: not UTF-8 ({exc.reason})", where=source) from None


_FREE_FORM = {"kwargs", "bins", "reference_structures", "space"}


def apply_override(raw: dict[str, Any], text: str) -> None:
    """Apply one ``--set path=value`` (value parsed as YAML) to the raw spec mapping."""
    if "=" not in text:
        raise SpecError(f"expected path=value, got {text!r}", where="--set")
    path_text, value_text = text.split("=", 1)
    parts = path_text.strip().split(".")
    if not all(parts):
        raise SpecError(f"malformed path {path_text!r}", where="--set")
    try:
        check_yaml_depth(value_text, "--set")
        check_yaml_tree(yaml.compose(value_text, Loader=yaml.SafeLoader), "--set")
        value = yaml.safe_load(value_text) if value_text.strip() else None
    except yaml.YAMLError as exc:
        raise SpecError(f"{path_text}: value is not valid YAML: {exc}", where="--set") from None
    model: type[BaseModel] | None = Spec
    node: Any = raw
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        if model is not None:
            if part not in model.model_fields:
                close = difflib.get_close_matches(part, list(model.model_fields), n=1)
                hint = f" (did you mean '{close[0]}'?)" if close else ""
                prefix = ".".join(parts[:i]) or "the spec"
                raise SpecError(
                    f"{path_text}: '{part}' is not a field of {prefix}{hint}", where="--set"
                )
            free = part in _FREE_FORM
            next_model = None if free else unwrap_model(model.model_fields[part].annotation)
            if not last and next_model is None and not free:
                raise SpecError(
                    f"{path_text}: '{part}' is a value, it has no field '{parts[i + 1]}'",
                    where="--set",
                )
            model = next_model
        if last:
            # a mapping given for a section merges into it: --set 'probe={k: 2}' changes k
            # and keeps the section's other keys (a free-form mapping is replaced whole)
            old = node.get(part)
            if isinstance(value, dict) and isinstance(old, dict) and model is not None:
                value = {**old, **value}
            node[part] = value
        else:
            child = node.get(part)
            if not isinstance(child, dict):
                child = {}
                node[part] = child
            node = child


# the short names a search space may use for the fields people tune most
SHORTHANDS = {"bins": "actions.bins", "k": "probe.k", "runs": "probe.runs"}


def spec_path(name: str) -> str:
    return SHORTHANDS.get(name, name)


def check_search_space(spec: Spec) -> None:
    """Every parameter of ``search.space`` must name a spec field (checked at load time, so
    ``validate`` catches a misspelt parameter before a study starts)."""
    if spec.search is None:
        return
    for name, domain in spec.search.space.items():
        probe_value = domain[0] if isinstance(domain, list) and domain else 1
        if isinstance(domain, list) and not domain:
            raise SpecError(
                "an empty list has nothing to try", where=spec.where(f"search.space.{name}")
            )
        try:
            apply_override({}, f"{spec_path(name)}={probe_value!r}")
        except SpecError as exc:
            raise SpecError(
                exc.message.removeprefix(f"{spec_path(name)}: "),
                where=spec.where(f"search.space.{name}"),
            ) from None
    if spec.search.grid:
        ranges = [n for n, d in spec.search.space.items() if isinstance(d, RangeSpec)]
        if ranges:
            raise SpecError(
                "grid mode needs a list of values for every parameter",
                where=spec.where(f"search.space.{ranges[0]}"),
            )


SHIPPED_SPECS = Path(__file__).parent.parent / "specs"


def shipped_specs() -> list[str]:
    """The names of the specs that ship in the package (``posetsearch init NAME``)."""
    return sorted(p.stem for p in SHIPPED_SPECS.glob("*.yaml"))


def resolve_spec_path(path: str | Path) -> Path:
    """``path`` itself, or for a bare name that is no file here (``hopper``), the shipped
    spec of that name. A folder of that name (``infer tiny --out tiny`` makes one) is never a
    spec, so it does not hide the shipped one."""
    path = Path(path)
    if (not path.exists() or path.is_dir()) and path.suffix == "" and path.parent == Path("."):
        shipped = SHIPPED_SPECS / f"{path.name}.yaml"
        if shipped.is_file():
            return shipped
    return path


def load_spec(path: str | Path, *, overrides: list[str] | tuple[str, ...] = ()) -> Spec:
    """Read, override and validate a spec file (or a shipped spec by its bare name, e.g.
    ``hopper``); every problem raises a :class:`SpecError`."""
    path = resolve_spec_path(path)
    source = str(path)
    text = _read_spec_text(path, source)
    try:
        check_yaml_depth(text, source)
        root = yaml.compose(text, Loader=yaml.SafeLoader)
        check_yaml_tree(root, source)
        raw = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{source}:{mark.line + 1}" if mark is not None else source
        problem = getattr(exc, "problem", None) or str(exc)
        raise SpecError(f"malformed YAML: {problem}", where=where) from None
    if raw is None:
        raise SpecError("spec file is empty", where=source)
    if not isinstance(raw, dict):
        raise SpecError(
            f"a spec is a mapping of sections, got a YAML {type(raw).__name__}", where=source
        )
    for override in overrides:
        apply_override(raw, override)
    raw.setdefault("name", path.stem)
    spec = validate_spec_data(raw, source=source, root=root)
    check_search_space(spec)
    return spec


def validate_spec_data(raw: Any, source: str = "<spec>", root: yaml.Node | None = None) -> Spec:
    """Validate an already-parsed spec mapping (used by the loader and by tuning overrides)."""
    try:
        spec = Spec.model_validate(raw)
    except ValidationError as exc:
        raise SpecError(
            "invalid spec\n" + _describe(exc.errors(), source, root), where=source
        ) from None
    spec._source = source
    spec._lines = _line_index(root)
    return spec


def _line_index(root: yaml.Node | None, prefix: str = "") -> dict[str, int]:
    """Dotted field path -> 1-based line of its key, for messages found after validation."""
    lines: dict[str, int] = {}
    if isinstance(root, yaml.MappingNode):
        for key, value in root.value:
            path = f"{prefix}{key.value}"
            lines[path] = key.start_mark.line + 1
            lines.update(_line_index(value, path + "."))
    return lines


def spec_json_schema() -> dict[str, Any]:
    """The spec's JSON Schema, for editor completion (``posetsearch schema spec``)."""
    return Spec.model_json_schema()


def spec_to_yaml(spec: Spec) -> str:
    """The resolved spec as YAML, as written beside every run's outputs."""
    return yaml.safe_dump(spec.model_dump(mode="json"), sort_keys=False)
