"""benchmarks/replay_stage1.py: stop rules replayed on the Table 5 study's own records (real
runs of the shipped HalfCheetah-v5 spec), through the clustering ``infer`` runs."""

from __future__ import annotations

import json
import shutil

import pytest
from conftest import ROOT, load_benchmark

pytestmark = pytest.mark.slow  # every test clusters recorded runs

RECORD = ROOT / "benchmarks" / "results" / "table5" / "HalfCheetah-v5" / "q" / "seed_12"


@pytest.fixture(scope="module")
def replay():
    return load_benchmark("replay_stage1")


@pytest.fixture(scope="module")
def record(replay):
    return replay.read_record(RECORD)


def test_the_shipped_rule_replayed_gives_back_the_records_own_answer(replay, record, tmp_path):
    book = replay.CheckBook(record, tmp_path)
    outcome = replay.replay(record, book, "score:1.5")
    row = replay.judge(record, outcome)
    assert row["same_as_record"] and not row["beyond_record"]
    summaries = [
        json.loads(p.read_text()) for p in sorted(RECORD.glob("traces/run_*/summary.json"))
    ]
    assert outcome.episodes == tuple(s["episodes"] for s in summaries)  # S where each stopped
    assert outcome.steps == sum(s["steps"] for s in summaries)


def test_a_rule_cannot_be_replayed_past_the_record(replay, record, tmp_path):
    book = replay.CheckBook(record, tmp_path)
    assert replay.replay(record, book, "score:3").beyond_record  # S at k = 3 not recorded
    assert replay.replay(record, book, "runs:4").beyond_record  # 3 runs were recorded
    never = replay.replay(record, book, "joint:every=5,stable=1000,from=30")
    assert never.beyond_record and never.levels is None and never.checks >= 1


def test_the_joint_rule_stops_at_its_first_settled_check_and_keeps_its_checks(
    replay, record, tmp_path
):
    book = replay.CheckBook(record, tmp_path)
    outcome = replay.replay(record, book, "joint:every=2,stable=2,from=6")
    book.save()
    kept = json.loads(next(tmp_path.glob("*.json")).read_text())
    assert set(kept["checks"]) == {f"3:{e}" for e in range(6, 6 + 2 * outcome.checks, 2)}
    last = [kept["checks"][f"3:{e}"] for e in outcome.episodes[:1]]
    assert last[0]["decided"] and outcome.steps == last[0]["steps"]
    # the kept checks are read back, not clustered again
    again = replay.CheckBook(record, tmp_path)
    assert again.checks == kept["checks"]


def test_a_changed_series_is_clustered_again_not_read_from_the_kept_checks(
    replay, record, tmp_path
):
    book = replay.CheckBook(record, tmp_path / "checks")
    replay.replay(record, book, "joint:every=2,stable=2,from=6")
    book.save()
    copy = tmp_path / "seed_12"
    shutil.copytree(RECORD, copy)
    series = copy / "traces" / "run_0" / "series.csv"
    lines = series.read_text().splitlines()
    cells = lines[3].split(",")
    cells[3] = str(float(cells[3]) * 1.5)  # one u value of one episode
    series.write_text("\n".join([*lines[:3], ",".join(cells), *lines[4:]]) + "\n")
    changed = replay.CheckBook(replay.read_record(copy), tmp_path / "checks")
    assert changed.key != book.key and changed.checks == {}


def test_bad_rules_are_refused_with_what_to_give(replay):
    for text in ("joint:every=0", "joint:stable=2,runs=4-3", "joint:oops=1", "fraction:2", "k:1"):
        with pytest.raises(SystemExit, match="give score:K"):
            replay.parse_rule(text)
