"""benchmarks/pooled_runs.py: the runs of several inferences of one spec pooled, and subsets
of them clustered as inferences of their own. Read from the Table 5 study's own records
(real runs of the shipped Hopper-v5 spec), so no stage 1 runs here."""

from __future__ import annotations

import json
import shutil

import pytest
from conftest import ROOT, load_benchmark

RECORDS = ROOT / "benchmarks" / "results" / "table5" / "Hopper-v5" / "q"
SEEDS = [RECORDS / "seed_11", RECORDS / "seed_12"]  # three runs each, under one guard


@pytest.fixture(scope="module")
def pooled():
    return load_benchmark("pooled_runs")


def test_every_run_of_every_seed_is_pooled_and_the_whole_pool_gives_the_pooled_answer(pooled):
    names, runs = pooled.pooled_runs(SEEDS)
    assert names == ["thigh_joint", "leg_joint", "foot_joint"]
    assert [label.rsplit("/", 2)[-2:] for label, _ in runs] == [
        [seed, f"run_{r}"] for seed in ("seed_11", "seed_12") for r in range(3)
    ]
    assert all(series.shape[0] == 3 and series.shape[1] > 100 for _, series in runs)
    whole, rows = pooled.study(SEEDS, [6], trials=2)
    assert whole["runs"] == 6
    assert sorted(m for level in whole["levels"] for m in level) == sorted(names)
    (six,) = rows
    assert six["n"] == 6 and six["trials"] == 2
    # a subset of all six runs is the pool itself, whichever order they were drawn in
    assert six["pooled_top"] == 2
    assert six["commonest"] == [(pooled._text(whole["levels"]), 2)]


def test_runs_of_another_spec_or_a_subset_larger_than_the_pool_are_exit_2(pooled, tmp_path, capsys):
    other = tmp_path / "other"
    shutil.copytree(SEEDS[1], other)
    structure = other / "structure.json"
    data = json.loads(structure.read_text())
    data["provenance"]["resolved_spec"]["network"]["trunk"] = [64]
    structure.write_text(json.dumps(data))
    assert pooled.main([str(SEEDS[0]), str(other)]) == 2
    err = capsys.readouterr().err
    assert str(other) in err and "network" in err
    # another guard pools only where no run ended at it
    data["provenance"]["resolved_spec"]["network"]["trunk"] = [512, 256]
    data["provenance"]["resolved_spec"]["probe"]["max_steps"] = 123_456
    structure.write_text(json.dumps(data))
    assert len(pooled.pooled_runs([SEEDS[0], other])[1]) == 6  # every run ended by S
    # an inference grown to more runs pools with the smaller ones beside it
    data["provenance"]["resolved_spec"]["probe"]["runs"] = 6
    structure.write_text(json.dumps(data))
    assert len(pooled.pooled_runs([SEEDS[0], other])[1]) == 6
    summary = other / "traces" / "run_0" / "summary.json"
    summary.write_text(json.dumps({**json.loads(summary.read_text()), "stopped_by": "step_guard"}))
    assert pooled.main([str(SEEDS[0]), str(other)]) == 2
    assert "probe.max_steps" in capsys.readouterr().err
    assert pooled.main([*map(str, SEEDS), "--runs", "7"]) == 2
    assert "--runs" in capsys.readouterr().err
    assert pooled.main([str(tmp_path / "nowhere")]) == 2
    assert "traces" in capsys.readouterr().err
    out = tmp_path / "p.md"
    assert pooled.main([*map(str, SEEDS), "--runs", "2", "--trials", "1", "--out", str(out)]) == 0
    assert "All 6 runs together" in out.read_text() and "| 2 | 1 |" in out.read_text()
