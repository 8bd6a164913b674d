"""benchmarks/steps_to_s.py: a run's series replayed through the stop rule gives the step at
which the run itself stopped, and the IS and S it recorded."""

from __future__ import annotations

import json

import pytest
from conftest import load_benchmark, run_cli, write_spec

SPEC = """
name: reach
env: {id: Hopper-v5}
network: {trunk: [32], module_hidden: [16]}
agent: {learning_starts: 100, buffer_size: 5000, target_update: 200}
probe: {runs: 3, warmup_episodes: 5, score_window: 3, k: 1.05, max_steps: 3000}
cluster: {smooth: 3, length: 20}
"""


@pytest.mark.slow  # re-clusters or replays real runs
def test_replaying_a_runs_series_gives_where_the_stop_rule_ended_it(tmp_path, capsys):
    steps_to_s = load_benchmark("steps_to_s")
    out = tmp_path / "inf"
    code, _, err = run_cli(["infer", write_spec(tmp_path, SPEC), "--out", out, "-q"], capsys)
    assert code == 0, err
    reached = 0
    for run in sorted((out / "traces").glob("run_*")):
        summary = json.loads((run / "summary.json").read_text())
        r = steps_to_s.replay(run / "series.csv", warmup=5, k=1.05, window=3)
        assert r["IS"] == pytest.approx(summary["initial_score"])
        assert r["S"] == pytest.approx(summary["target_score"])
        if summary["reached_target"]:
            reached += 1
            assert r["reached_at"][1] == summary["steps"] and r["progress"] >= 1.0
        else:
            assert r["reached_at"] is None and r["last_step"] == summary["steps"]
    assert reached >= 1  # (k 1.05 over a short warm-up: some run reaches S)
    assert steps_to_s.main([str(out)]) == 0
    assert f"{reached} of 3 runs reached S" in capsys.readouterr().out
