"""benchmarks/pooled_runs.py: the runs of several inferences of one spec pooled, and subsets
of them clustered as inferences of their own."""

from __future__ import annotations

import json
import shutil

import pytest
from conftest import TINY_HOPPER, load_benchmark, run_cli_once, write_spec


@pytest.fixture(scope="module")
def pooled():
    return load_benchmark("pooled_runs")


@pytest.fixture(scope="module")
def two_seeds(tmp_path_factory):
    """Two real inferences of the tiny Hopper spec, seeds 1 and 2 (two runs each)."""
    tmp = tmp_path_factory.mktemp("pool")
    spec = write_spec(tmp, TINY_HOPPER, "tiny.yaml")
    folders = []
    for seed in (1, 2):
        out = tmp / f"seed_{seed}"
        code, _, err = run_cli_once(["infer", spec, "--seed", seed, "--out", out, "-q"])
        assert code == 0, err
        folders.append(out)
    return folders


def test_every_run_of_every_seed_is_pooled_and_the_whole_pool_gives_the_pooled_answer(
    pooled, two_seeds
):
    names, runs = pooled.pooled_runs(two_seeds)
    assert names == ["thigh_joint", "leg_joint", "foot_joint"]
    assert [label.rsplit("/", 2)[-2:] for label, _ in runs] == [
        ["seed_1", "run_0"],
        ["seed_1", "run_1"],
        ["seed_2", "run_0"],
        ["seed_2", "run_1"],
    ]
    assert all(series.shape[0] == 3 for _, series in runs)
    whole, rows = pooled.study(two_seeds, [1, 4], trials=3)
    assert whole["runs"] == 4
    assert sorted(m for level in whole["levels"] for m in level) == sorted(names)
    one, four = rows
    assert one["n"] == 1 and one["trials"] == 3
    # a subset of all four runs is the pool itself, whichever order they were drawn in
    assert four["pooled_top"] == 3
    assert four["commonest"] == [(pooled._text(whole["levels"]), 3)]


def test_runs_of_another_spec_or_a_subset_larger_than_the_pool_are_exit_2(
    pooled, two_seeds, tmp_path, capsys
):
    other = tmp_path / "other"
    shutil.copytree(two_seeds[1], other)
    structure = other / "structure.json"
    data = json.loads(structure.read_text())
    data["provenance"]["resolved_spec"]["network"]["trunk"] = [64]
    structure.write_text(json.dumps(data))
    assert pooled.main([str(two_seeds[0]), str(other)]) == 2
    err = capsys.readouterr().err
    assert str(other) in err and "network" in err
    assert pooled.main([*map(str, two_seeds), "--runs", "5"]) == 2
    assert "--runs" in capsys.readouterr().err
    assert pooled.main([str(tmp_path / "nowhere")]) == 2
    assert "traces" in capsys.readouterr().err
    out = tmp_path / "p.md"
    assert (
        pooled.main([*map(str, two_seeds), "--runs", "2", "--trials", "2", "--out", str(out)]) == 0
    )
    assert "All 4 runs together" in out.read_text() and "| 2 | 2 |" in out.read_text()
