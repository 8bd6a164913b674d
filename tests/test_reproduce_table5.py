"""benchmarks/reproduce_table5.py: a study that records each inference, resumes from its
records on a fresh machine, lists what is left, and keeps one table over every record."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import pytest
from conftest import ROOT, load_benchmark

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
    return load_benchmark("reproduce_table5")


def _rows(path):
    with path.open(encoding="utf-8", newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.slow  # re-clusters or replays real runs
def test_the_study_records_resumes_from_its_records_and_tables_every_record(
    table5, tmp_path, capsys
):
    record = tmp_path / "record"
    common = ["--envs", "Hopper-v5", "--estimators", "q", "--record", str(record), "--quiet"]
    sets = [arg for s in TINY for arg in ("--set", s)]
    first = [*common, *sets, "--workers", "1", "--out", str(tmp_path / "first")]
    assert table5.main([*first, "--seeds", "1", "2"]) == 0
    kept = record / "Hopper-v5" / "q" / "seed_1"
    assert (kept / "structure.json").exists()
    assert (kept / "traces" / "run_1" / "series.csv").exists()
    capsys.readouterr()

    # A fresh machine that runs only seed 1: it is restored from the record, not inferred
    # again, and the record's table still holds both seeds.
    structure = (kept / "structure.json").read_bytes()
    fresh = [*common, *sets, "--out", str(tmp_path / "fresh"), "--seeds", "1"]
    assert table5.main(fresh) == 0
    restored = tmp_path / "fresh" / "Hopper-v5" / "q" / "seed_1" / "structure.json"
    assert restored.read_bytes() == structure
    assert [r["seed"] for r in _rows(tmp_path / "fresh" / "table5.csv")] == ["1"]
    assert [r["seed"] for r in _rows(record / "table5.csv")] == ["1", "2"]
    assert "Every inference recorded in" in (record / "table5.md").read_text()
    capsys.readouterr()

    # ... but not when this command would have made it otherwise: refused, nothing written
    stamp = (kept / "structure.json").stat().st_mtime_ns
    other = [*common, *sets, "--set", "agent.lr=0.5", "--out", str(tmp_path / "other")]
    assert table5.main([*other, "--seeds", "1"]) == 2
    err = capsys.readouterr().err
    assert "agent.lr: 0.0001 there, 0.5 now" in err and "seed 1 inference" in err, err
    assert (kept / "structure.json").stat().st_mtime_ns == stamp
    assert not (tmp_path / "other" / "table5.csv").exists()

    assert table5.main([*common, *sets, "--seeds", "1", "2", "3", "--status"]) == 0
    out = capsys.readouterr().out
    assert "| Hopper-v5 | q | 1 | recorded |" in out and "| Hopper-v5 | q | 3 | to run |" in out
    assert "2 of 3 planned inferences recorded" in out

    # A spec that asks for more runs: the recorded inference resumes, keeps its two runs
    # and adds the third, and the record holds all three.
    more = [*sets, "--set", "probe.runs=3"]
    assert table5.main([*common, *more, "--seeds", "1", "--status"]) == 0
    assert "| 1 | recorded with 2 runs of 3 (resumes) |" in capsys.readouterr().out
    # an interrupted growth records its finished runs before the structure is made again
    other = record / "Hopper-v5" / "q" / "seed_2" / "traces"
    shutil.copytree(other / "run_1", other / "run_2")
    assert table5.main([*common, *more, "--seeds", "2", "--status"]) == 0
    assert "| 2 | recorded with 2 runs of 3, 3 finished (resumes) |" in capsys.readouterr().out
    series = (kept / "traces" / "run_0" / "series.csv").read_bytes()
    grown = [*common, *more, "--workers", "1", "--out", str(tmp_path / "more"), "--seeds", "1"]
    assert table5.main(grown) == 0
    assert json.loads((kept / "structure.json").read_text())["stage1"]["runs"] == 3
    assert (kept / "traces" / "run_2" / "summary.json").exists()
    assert (kept / "traces" / "run_0" / "series.csv").read_bytes() == series
    assert "runs: 3" in (kept / "spec.resolved.yaml").read_text()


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
    assert per_row[("Humanoid-v5", "q")] == 3 and per_row[("Humanoid-v5", "sigma")] == 1
    assert "0 of 34 planned inferences recorded" in out


@pytest.mark.slow  # re-clusters or replays real runs
def test_ctrl_c_records_the_finished_runs_and_the_same_command_resumes_from_them(
    table5, tmp_path, capsys
):
    """A study stopped mid-inference keeps what it measured: the finished runs go into the
    record (never the unfinished one), and the same command on a fresh folder, as on a new
    machine, runs only the missing run."""
    record = tmp_path / "record"
    # runs long enough that Ctrl-C lands in the second run, after the first has finished
    sets = [s for s in TINY if not s.startswith("probe.max_steps")] + ["probe.max_steps=6000"]
    args = ["--envs", "Hopper-v5", "--estimators", "q", "--seeds", "1", "--workers", "1"]
    args += ["--record", str(record), "--quiet", *[a for s in sets for a in ("--set", s)]]
    script = str(ROOT / "benchmarks" / "reproduce_table5.py")
    first = tmp_path / "first" / "Hopper-v5" / "q" / "seed_1" / "traces"
    proc = subprocess.Popen(
        [sys.executable, script, *args, "--out", str(tmp_path / "first")],
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        # Ctrl-C as at a terminal (a background test run hands its children SIGINT ignored)
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        deadline = time.monotonic() + 300
        while not (first / "run_0" / "summary.json").exists() and time.monotonic() < deadline:
            assert proc.poll() is None, proc.stderr.read()[-2000:]
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not (first.parent / "structure.json").exists(), "the inference ended before Ctrl-C"
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "run the same command again to resume" in err
    kept = record / "Hopper-v5" / "q" / "seed_1"
    assert (kept / "spec.resolved.yaml").exists() and (kept / "provenance.json").exists()
    assert (kept / "traces" / "run_0" / "summary.json").exists()
    assert not (kept / "traces" / "run_1").exists() and not (kept / "structure.json").exists()

    # a mark in the recorded run 0 that training it again would not reproduce
    summary = kept / "traces" / "run_0" / "summary.json"
    summary.write_text(json.dumps({**json.loads(summary.read_text()), "wall_seconds": 12345.5}))
    assert table5.main([*args, "--out", str(tmp_path / "fresh")]) == 0
    fresh = tmp_path / "fresh" / "Hopper-v5" / "q" / "seed_1" / "traces"
    # run 0 came back from the record; only run 1 was trained here
    assert json.loads((fresh / "run_0" / "summary.json").read_text())["wall_seconds"] == 12345.5
    assert json.loads((fresh / "run_1" / "summary.json").read_text())["steps"] > 0
    assert (kept / "structure.json").exists() and (kept / "traces" / "run_1").exists()
    # the header written when the inference started is the one the record keeps
    assert json.loads((kept / "provenance.json").read_text())["workers"] == 1
    capsys.readouterr()
    assert table5.main([*args, "--out", str(tmp_path / "fresh"), "--status"]) == 0
    assert "| Hopper-v5 | q | 1 | recorded |" in capsys.readouterr().out


def test_calibration_counts_other_orders_apart_from_the_one_level_fallback(table5):
    def row(seed, levels):
        return {
            "env": "Hopper-v5",
            "estimator": "q",
            "seed": seed,
            "levels": table5.describe(levels),
            "level_count": len(levels),
        }

    paper = [["foot_joint"], ["thigh_joint", "leg_joint"]]
    rows = [
        row(11, paper),
        row(12, paper),
        row(13, [["thigh_joint", "leg_joint", "foot_joint"]]),
        row(14, [["thigh_joint"], ["leg_joint", "foot_joint"]]),
    ]
    table5.calibrate(rows)
    by_seed = {r["seed"]: r for r in rows}
    # Seed 11: one other seed agrees of three; the one-level seed finds no order, so only
    # seed 14 gives another one.
    assert by_seed[11]["confirmed_by_other_seeds"] == round(1 / 3, 3)
    assert by_seed[11]["contradicted_by_other_seeds"] == 1
    # The one-level seed is itself contradicted by every seed that found an order.
    assert by_seed[13]["contradicted_by_other_seeds"] == 3
    assert by_seed[14]["contradicted_by_other_seeds"] == 2


def test_stage1_wall_time_is_at_least_what_the_runs_own_clocks_say(table5):
    """An inference resumed by a version without the stage clock counted only its last
    invocation; its runs' summaries kept their time, and the table takes the larger."""
    prov = {"wall_seconds": 12.0, "stage1_wall_seconds": 10.0}
    prov["runs"] = [{"wall_seconds": 20.0}, {"wall_seconds": 30.0}]
    assert table5.stage1_seconds(prov, workers=1) == 50.0
    assert table5.stage1_seconds(prov, workers=2) == 30.0  # the longest run bounds it
    assert table5.stage1_seconds({**prov, "stage1_wall_seconds": 70.0}, workers=1) == 70.0
    assert table5.stage1_seconds({**prov, "runs": []}, workers=None) == 10.0


@pytest.fixture(scope="module")
def recorded(table5, tmp_path_factory):
    """A tiny recorded study of one seed, which the tampering tests copy."""
    root = tmp_path_factory.mktemp("recorded")
    sets = [arg for s in TINY for arg in ("--set", s)]
    args = [
        "--envs",
        "Hopper-v5",
        "--estimators",
        "q",
        "--seeds",
        "1",
        "--record",
        str(root / "record"),
        "--out",
        str(root / "out"),
        "--workers",
        "1",
        "--quiet",
        *sets,
    ]
    assert table5.main(args) == 0
    return root / "record"


def _tamper_symlinked_seed(seeds):
    (seeds / "seed_2").symlink_to(seeds / "seed_1", target_is_directory=True)
    return "symbolic link"


def _tamper_provenance(seeds):
    path = seeds / "seed_1" / "structure.json"
    data = json.loads(path.read_text())
    data["provenance"]["runs"] = data["provenance"]["runs"] * 3
    data["env"]["id"] = "Walker2d-v5"
    path.write_text(json.dumps(data))
    return "structure.json"


def _tamper_missing_run(seeds):
    shutil.rmtree(seeds / "seed_1" / "traces" / "run_1")
    return "incomplete: run 1 has no summary.json"


def _tamper_other_seed(seeds):
    shutil.copytree(seeds / "seed_1", seeds / "seed_2")
    return "seed is 1, its folder says 2"


def _tamper_truncated_structure(seeds):
    path = seeds / "seed_1" / "structure.json"
    path.write_text(path.read_text()[:200])
    return "structure.json"


TAMPERING = {
    "structure-truncated": _tamper_truncated_structure,
    "symlinked-seed": _tamper_symlinked_seed,
    "provenance-runs-tripled-other-env": _tamper_provenance,
    "a-run-missing": _tamper_missing_run,
    "another-seeds-record": _tamper_other_seed,
}


@pytest.mark.parametrize("how", TAMPERING, ids=list(TAMPERING))
def test_a_tampered_record_is_refused_by_name_and_no_table_is_written(
    how, table5, recorded, tmp_path, capsys
):
    record = tmp_path / "record"
    shutil.copytree(recorded, record, symlinks=True)
    words = TAMPERING[how](record / "Hopper-v5" / "q")
    tables = {p.name: p.read_bytes() for p in record.glob("table5.*")}
    out = tmp_path / "out"
    args = [
        "--envs",
        "Hopper-v5",
        "--estimators",
        "q",
        "--seeds",
        "1",
        "2",
        "--record",
        str(record),
        "--out",
        str(out),
        "--table-only",
        "--quiet",
    ]
    assert table5.main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and words in err and "Traceback" not in err
    assert {p.name: p.read_bytes() for p in record.glob("table5.*")} == tables
    assert table5.main([*args[:-2], "--status"]) == 0
    assert "refused" in capsys.readouterr().out


def test_recluster_of_a_record_that_lacks_a_run_never_trains(table5, recorded, tmp_path, capsys):
    record = tmp_path / "record"
    shutil.copytree(recorded, record)
    shutil.rmtree(record / "Hopper-v5" / "q" / "seed_1" / "traces" / "run_1")
    out = tmp_path / "out"
    sets = [arg for s in TINY for arg in ("--set", s)]
    args = [
        "--envs",
        "Hopper-v5",
        "--estimators",
        "q",
        "--seeds",
        "1",
        "--record",
        str(record),
        "--out",
        str(out),
        "--recluster",
        "--quiet",
        *sets,
    ]
    assert table5.main(args) == 2
    assert "incomplete: run 1" in capsys.readouterr().err
    assert not (out / "Hopper-v5" / "q" / "seed_1" / "traces" / "run_1").exists()


@pytest.mark.parametrize(
    ("overrides", "refused_for"),
    [
        ([], None),  # today's spec: its step guard (raised since) never acted on these runs
        (["probe.max_steps=100000"], "probe.max_steps"),  # a guard the runs went past
        (["agent.lr=0.001"], "agent.lr"),
        (["seed=12"], "seed"),
    ],
)
def test_a_recorded_inference_is_reused_only_when_this_command_would_make_it(
    overrides, refused_for
):
    from posetsearch.errors import PosetsearchError
    from posetsearch.running.records import check_inference_reusable
    from posetsearch.spec import load_spec

    record = ROOT / "benchmarks/results/table5/Hopper-v5/q/seed_11"
    spec = load_spec(ROOT / "specs/hopper.yaml", overrides=["seed=11", *overrides])
    if refused_for is None:
        check_inference_reusable(spec, record, what="it", hint="")
        return
    with pytest.raises(PosetsearchError, match=refused_for) as raised:
        check_inference_reusable(spec, record, what="the Hopper-v5 seed 11 inference", hint="")
    assert "Hopper-v5 seed 11" in str(raised.value) and raised.value.where == str(record)
