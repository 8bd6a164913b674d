"""The portable structure file: schema, round trip, conversions, every malformation refused."""

from __future__ import annotations

import copy
import json

import jsonschema
import pytest
from conftest import run_cli
from hypothesis import given, settings
from hypothesis import strategies as st

from posetsearch import load_structure
from posetsearch.envs import make_env, resolve_modules
from posetsearch.errors import StructureError
from posetsearch.spec import ActionsSpec, EnvSpec
from posetsearch.structure import (
    build_file,
    from_levels,
    independent,
    parallel,
    parse_structure,
    sequential,
    structure_json_schema,
)

NAMES = ["thigh_joint", "leg_joint", "foot_joint"]


def hopper_modules(bins=17):
    return resolve_modules(make_env(EnvSpec(id="Hopper-v5")), ActionsSpec(bins=bins))


def good_file() -> dict:
    s = from_levels([["foot_joint"], ["thigh_joint", "leg_joint"]])
    return build_file(s, "Hopper-v5", hopper_modules()).model_dump(mode="json")


def write(tmp_path, data, name="s.json"):
    path = tmp_path / name
    path.write_text(json.dumps(data) if not isinstance(data, str) else data)
    return path


def test_builders_and_dag():
    assert parallel(NAMES).levels == (tuple(NAMES),)
    assert sequential(NAMES).edges() == [
        ("thigh_joint", "leg_joint"),
        ("thigh_joint", "foot_joint"),
        ("leg_joint", "foot_joint"),
    ]
    assert independent(NAMES).independent
    s = from_levels([["foot_joint"], ["thigh_joint", "leg_joint"]])
    assert s.inverse().levels == (("thigh_joint", "leg_joint"), ("foot_joint",))
    g = s.to_networkx()
    assert set(g.edges) == {("foot_joint", "thigh_joint"), ("foot_joint", "leg_joint")}


def test_file_has_the_contract_keys_and_validates_against_the_shipped_schema(tmp_path):
    data = good_file()
    assert {
        "format",
        "version",
        "env",
        "modules",
        "levels",
        "edges",
        "uncertainty",
        "provenance",
    } <= set(data)
    assert data["format"] == "posetsearch.structure" and data["version"] == 1
    assert data["edges"] == [
        {"source": "foot_joint", "target": "thigh_joint"},
        {"source": "foot_joint", "target": "leg_joint"},
    ]
    from importlib.resources import files

    shipped = json.loads(files("posetsearch").joinpath("schemas/structure.schema.json").read_text())
    assert shipped == structure_json_schema()  # the shipped file is current
    jsonschema.validate(data, shipped)
    loaded = load_structure(write(tmp_path, data), env=make_env(EnvSpec(id="Hopper-v5")))
    assert loaded.levels == (("foot_joint",), ("thigh_joint", "leg_joint"))


def test_schema_structure_command(capsys):
    code, out, _ = run_cli(["schema", "structure"], capsys)
    assert code == 0 and json.loads(out) == structure_json_schema()


def _mutations():
    def m(fn):
        d = good_file()
        fn(d)
        return d

    return {
        "bad format": (m(lambda d: d.update(format="other")), "format"),
        "bad version": (m(lambda d: d.update(version=2)), "version 2"),
        "unknown module in levels": (m(lambda d: d["levels"][1].append("knee")), "unknown"),
        "duplicate module": (
            m(lambda d: d["modules"].append(copy.deepcopy(d["modules"][0]))),
            "duplicate",
        ),
        "module twice in levels": (
            m(lambda d: d["levels"][0].append("leg_joint")),
            "more than one",
        ),
        "not a partition": (m(lambda d: d["levels"][1].remove("leg_joint")), "partition"),
        "empty level": (m(lambda d: d["levels"].append([])), "empty"),
        "edge goes up": (
            m(lambda d: d["edges"].append({"source": "thigh_joint", "target": "foot_joint"})),
            "cycle",
        ),
        "edge within a level": (
            m(lambda d: d["edges"].append({"source": "thigh_joint", "target": "leg_joint"})),
            "must go down",
        ),
        "edge to unknown": (
            m(lambda d: d["edges"].append({"source": "foot_joint", "target": "nose"})),
            "unknown module 'nose'",
        ),
        "missing edge": (m(lambda d: d["edges"].pop()), "every (higher level"),
        "missing key": (m(lambda d: d.pop("levels")), "levels"),
        "bins wrong type": (m(lambda d: d["modules"][0].update(bins="many")), "bins"),
        "bad indices": (m(lambda d: d["modules"][0].update(index=7)), "indices"),
        "low above high": (m(lambda d: d["modules"][0].update(low=2.0)), "low"),
    }


@pytest.mark.parametrize("case", sorted(_mutations()))
def test_malformed_files_are_refused(case, tmp_path, capsys):
    data, words = _mutations()[case]
    path = write(tmp_path, data)
    with pytest.raises(StructureError, match=None) as info:
        load_structure(path)
    assert words in str(info.value)
    code, out, err = run_cli(["show", path], capsys)
    assert code == 2 and words in err and "Traceback" not in err + out


def test_not_json_and_missing_file(tmp_path, capsys):
    code, _, err = run_cli(["show", write(tmp_path, "{nope")], capsys)
    assert code == 2 and "not valid JSON" in err and "line 1" in err
    code, _, err = run_cli(["show", tmp_path / "absent.json"], capsys)
    assert code == 2 and "not found" in err


@pytest.mark.parametrize(
    "mutate, words",
    [
        (lambda d: d["modules"][2].update(bins=5), "bins"),
        (lambda d: d["modules"][0].update(low=-0.5), "bounds"),
        (
            lambda d: (
                d["modules"][0].update(name="hip")
                or d["levels"][1].__setitem__(0, "hip")
                or [e.update(target="hip") for e in d["edges"] if e["target"] == "thigh_joint"]
            ),
            "names",
        ),
    ],
)
def test_files_that_do_not_fit_the_environment_are_refused(tmp_path, mutate, words):
    data = good_file()
    mutate(data)
    path = write(tmp_path, data)
    load_structure(path)  # a valid file on its own
    with pytest.raises(StructureError, match=words):
        load_structure(path, env=hopper_modules())


def test_module_count_mismatch(tmp_path):
    data = build_file(
        parallel(["a", "b"]),
        "X",
        [
            type("M", (), {"name": n, "index": i, "bins": 3, "low": -1.0, "high": 1.0})()
            for i, n in enumerate(["a", "b"])
        ],
    ).model_dump(mode="json")
    with pytest.raises(StructureError, match="2 modules"):
        load_structure(write(tmp_path, data), env=make_env(EnvSpec(id="Hopper-v5")))


@pytest.mark.parametrize("fmt", ["text", "dot", "graphml", "node-link"])
def test_show_converts(fmt, tmp_path, capsys):
    code, out, _ = run_cli(["show", write(tmp_path, good_file()), "--format", fmt], capsys)
    assert code == 0
    if fmt == "node-link":
        data = json.loads(out)
        assert len(data["edges"]) == 2 and {n["id"] for n in data["nodes"]} == set(NAMES)
    elif fmt == "dot":
        assert "digraph" in out and "foot_joint -> thigh_joint" in out
    elif fmt == "graphml":
        assert "<graphml" in out and 'source="foot_joint"' in out
    else:
        assert "L0: foot_joint" in out


def test_show_unknown_format(tmp_path, capsys):
    code, _, err = run_cli(["show", write(tmp_path, good_file()), "--format", "svg"], capsys)
    assert code == 2 and "--format" in err


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-3, 20) | st.text(max_size=6),
    lambda children: (
        st.lists(children, max_size=3) | st.dictionaries(st.text(max_size=6), children, max_size=3)
    ),
    max_leaves=10,
)


@settings(max_examples=80, deadline=None)
@given(
    key=st.sampled_from(
        ["format", "version", "env", "modules", "levels", "edges", "uncertainty", "independent"]
    ),
    value=json_values,
)
def test_any_file_is_a_structure_or_a_clean_error(key, value):
    data = good_file()
    data[key] = value
    try:
        parsed = parse_structure(data, "prop.json")
    except StructureError as exc:
        assert str(exc)
    else:
        assert parsed.structure().levels
