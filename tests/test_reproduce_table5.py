"""benchmarks/reproduce_table5.py: a study that records each inference, resumes from its
records on a fresh machine, lists what is left, and keeps one table over every record."""

from __future__ import annotations

import csv
import importlib.util
import shutil

import pytest
from conftest import ROOT

# The shipped Hopper spec made tiny: the study itself, with the paper specs, is hours.
TINY = [
    "network.trunk=[32]",
    "network.module_hidden=[16]",
    "agent.learning_starts=100",
    "agent.buffer_size=5000",
    "agent.target_update=200",
    "probe.runs=2",
    "probe.warmup_episodes=5",
    "probe.score_window=5",
    "probe.max_steps=600",
    "cluster.smooth=3",
    "cluster.length=20",
]


@pytest.fixture(scope="module")
def table5():
    path = ROOT / "benchmarks" / "reproduce_table5.py"
    module_spec = importlib.util.spec_from_file_location("reproduce_table5", path)
    module = importlib.util.module_from_spec(module_spec)
    module_spec.loader.exec_module(module)
    return module


def _rows(path):
    with path.open(encoding="utf-8", newline="") as fh:
        return list(csv.DictReader(fh))


def test_the_study_records_resumes_from_its_records_and_tables_every_record(
    table5, tmp_path, capsys
):
    record = tmp_path / "record"
    common = ["--envs", "Hopper-v5", "--estimators", "q", "--record", str(record), "--quiet"]
    sets = [arg for s in TINY for arg in ("--set", s)]
    first = [*common, *sets, "--workers", "1", "--out", str(tmp_path / "first")]
    assert table5.main([*first, "--seeds", "1"]) == 0
    kept = record / "Hopper-v5" / "q" / "seed_1"
    assert (kept / "structure.json").exists()
    assert (kept / "traces" / "run_1" / "series.csv").exists()
    capsys.readouterr()

    # A second recorded inference (seed 2: the first one's record, copied), then a fresh
    # machine that runs only seed 1: it is restored from the record, not inferred again,
    # and the record's table still holds both seeds.
    shutil.copytree(kept, record / "Hopper-v5" / "q" / "seed_2")
    structure = (kept / "structure.json").read_bytes()
    fresh = [*common, *sets, "--out", str(tmp_path / "fresh"), "--seeds", "1"]
    assert table5.main(fresh) == 0
    restored = tmp_path / "fresh" / "Hopper-v5" / "q" / "seed_1" / "structure.json"
    assert restored.read_bytes() == structure
    assert [r["seed"] for r in _rows(tmp_path / "fresh" / "table5.csv")] == ["1"]
    assert [r["seed"] for r in _rows(record / "table5.csv")] == ["1", "2"]
    assert "Every inference recorded in" in (record / "table5.md").read_text()
    capsys.readouterr()

    assert table5.main([*common, "--seeds", "1", "2", "3", "--status"]) == 0
    out = capsys.readouterr().out
    assert "| Hopper-v5 | q | 1 | recorded |" in out and "| Hopper-v5 | q | 3 | to run |" in out
    assert "2 of 3 planned inferences recorded" in out


def test_the_plan_runs_five_seeds_a_row_and_fewer_on_humanoid(table5, tmp_path, capsys):
    args = ["--status", "--record", str(tmp_path / "none"), "--out", str(tmp_path / "out")]
    assert table5.main(args) == 0
    out = capsys.readouterr().out
    planned = [line for line in out.splitlines() if line.startswith("| ") and "state" not in line]
    per_row = {}
    for line in planned:
        env, est = line.split("|")[1].strip(), line.split("|")[2].strip()
        per_row[env, est] = per_row.get((env, est), 0) + 1
    assert per_row[("Walker2d-v5", "sigma")] == 5 and per_row[("HalfCheetah-v5", "q")] == 5
    assert per_row[("Humanoid-v5", "q")] == 2 and per_row[("Humanoid-v5", "sigma")] == 1
    assert "0 of 33 planned inferences recorded" in out
