"""benchmarks/clustering_variants.py: recorded inferences clustered again under other
cluster settings, from their series alone."""

from __future__ import annotations

import json

import pytest
from conftest import load_benchmark, run_cli


@pytest.fixture(scope="module")
def variants():
    return load_benchmark("clustering_variants")


@pytest.mark.slow  # runs a stage 1 and re-clusters it
def test_the_recorded_clustering_is_what_infer_wrote_and_a_variant_is_applied(
    variants, tmp_path, capsys, tiny_hopper
):
    out = tmp_path / "i"
    code, _, err = run_cli(["infer", tiny_hopper, "--out", out, "--workers", "1", "-q"], capsys)
    assert code == 0, err
    written = json.loads((out / "structure.json").read_text())["levels"]
    assert len(written) > 1  # (the tiny spec's seed gives an order) so that one level differs
    # one cluster at most: a variant that must give a single level, whatever the series
    rows = variants.variants_of(out, [["cluster.max_clusters=1"]])
    assert [r["variant"] for r in rows] == ["as recorded", "cluster.max_clusters=1"]
    assert [sorted(lv) for lv in rows[0]["levels"]] == [sorted(lv) for lv in written]
    assert len(rows[1]["levels"]) == 1 and sorted(rows[1]["levels"][0]) == sorted(
        ["thigh_joint", "leg_joint", "foot_joint"]
    )
    out_md = tmp_path / "v.md"
    assert (
        variants.main([str(out), "--variant", "cluster.max_clusters=1", "--out", str(out_md)]) == 0
    )
    text = out_md.read_text()
    assert "| cluster.max_clusters=1 |" in text and "of 1 |" in text


def test_a_bad_variant_or_no_inference_is_exit_2_naming_it(variants, tmp_path, capsys, tiny_hopper):
    out = tmp_path / "i"
    code, _, err = run_cli(["infer", tiny_hopper, "--out", out, "--workers", "1", "-q"], capsys)
    assert code == 0, err
    assert variants.main([str(out), "--variant", "cluster.smooth=-3"]) == 2
    assert "cluster.smooth" in capsys.readouterr().err
    assert variants.main([str(tmp_path / "nowhere")]) == 2
    assert "none of the folders" in capsys.readouterr().err
