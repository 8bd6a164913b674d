"""The portable structure file: schema, round trip, conversions, every malformation refused."""

from __future__ import annotations

import json

import jsonschema
import pytest
from conftest import NAMES, good_file, run_cli, write
from hypothesis import given, settings
from hypothesis import strategies as st

from posetsearch import load_structure
from posetsearch.envs import make_env
from posetsearch.errors import StructureError
from posetsearch.spec import EnvSpec
from posetsearch.structure import (
    build_file,
    from_levels,
    independent,
    parallel,
    parse_structure,
    sequential,
    structure_json_schema,
)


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
        assert "digraph" in out and '"foot_joint" -> "thigh_joint"' in out
    elif fmt == "graphml":
        assert "<graphml" in out and 'source="foot_joint"' in out
    else:
        assert "L0: foot_joint" in out


@pytest.mark.parametrize("odd", ["a\\", "<b>&amp;</b>", "x -> y", "node", "é{}"])
def test_show_dot_quotes_any_module_name_pydot_can_read_back(odd, tmp_path, capsys):
    import pydot

    data = good_file()
    text = json.dumps(data).replace("foot_joint", odd.replace("\\", "\\\\"))
    code, out, err = run_cli(["show", write(tmp_path, text), "--format", "dot"], capsys)
    assert code == 0, err
    (graph,) = pydot.graph_from_dot_data(out)
    names = {n.get_name().strip('"').replace("\\\\", "\\") for n in graph.get_nodes()}
    assert names == {odd, "thigh_joint", "leg_joint"}
    assert len(graph.get_edges()) == 2


def test_a_show_format_is_one_registered_function(tmp_path, capsys):
    """The contributors' recipe for a new ``show`` format (docs/contributing.md): one
    function registered with ``formatter``; the command and the API take it at once."""
    from posetsearch.structure import render

    @render.formatter("levels-csv")
    def _levels_csv(path, graph, data) -> str:
        return "\n".join(f"{j},{name}" for j, level in enumerate(data.levels) for name in level)

    try:
        code, out, err = run_cli(
            ["show", write(tmp_path, good_file()), "--format", "levels-csv"], capsys
        )
        assert code == 0, err
        assert out.split() == ["0,foot_joint", "1,thigh_joint", "1,leg_joint"]
    finally:
        del render.FORMATTERS["levels-csv"]
    code, _, err = run_cli(["show", write(tmp_path, good_file()), "-f", "levels-csv"], capsys)
    assert code == 2 and "levels-csv" in err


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


def test_a_file_of_20000_modules_is_read_and_checked(tmp_path, capsys):
    """The checks are linear (benchmarks/bench_structure.py times them); here: they pass."""
    import json as json_

    from conftest import run_cli

    from posetsearch.envs.discretise import ModuleInfo
    from posetsearch.structure import build_file, from_levels

    modules = [ModuleInfo(f"m{i}", i, 3, -1.0, 1.0) for i in range(20_000)]
    data = build_file(from_levels([[m.name for m in modules]]), "X-v0", modules)
    path = tmp_path / "big.json"
    path.write_text(json_.dumps(data.model_dump(mode="json")))
    code, out, err = run_cli(["show", path], capsys)
    assert code == 0, err
    assert "20000 modules, 1 level(s)" in out


def test_a_file_made_before_the_order_check_was_renamed_reads_it_as_order():
    """Shipped records name the check `separation`, the spec rule's word; read, it is `order`."""
    from conftest import ROOT

    from posetsearch.structure.file_io import read_structure_file

    path = ROOT / "benchmarks/results/table5/Hopper-v5/sigma/seed_11/structure.json"
    raw = [c["name"] for c in json.loads(path.read_text())["confidence"]["checks"]]
    assert "separation" in raw and "order" not in raw
    names = [c.name for c in read_structure_file(path).confidence.checks]
    assert names == [{"separation": "order"}.get(n, n) for n in raw]
