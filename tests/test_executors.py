"""One executor for every command: the same results on local worker processes and on Ray
(a local Ray instance of two workers), a Ray worker killed mid-run, files returned where no
filesystem is shared."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time

import pytest
from conftest import TOY_SPEC, run_cli, write_spec

pytestmark = pytest.mark.slow  # Ray instances, real runs and processes
# one thread a run; no settling curve or bootstrap: the tests compare levels and series
QUICK = [
    "--set",
    "train.threads=1",
    "--set",
    "cluster.settling=0",
    "--set",
    "cluster.bootstrap=0",
]


def _levels(folder):
    return json.loads((folder / "structure.json").read_text())["levels"]


def test_infer_on_ray_gives_the_local_structure(tmp_path, capsys):
    spec = write_spec(tmp_path, TOY_SPEC)
    local, ray_ = tmp_path / "local", tmp_path / "ray"
    code, _, err = run_cli(["infer", spec, "--out", local, "--workers", "2", *QUICK, "-q"], capsys)
    assert code == 0, err
    code, _, err = run_cli(
        ["infer", spec, "--out", ray_, "--executor", "ray", *QUICK, "-q"], capsys
    )
    assert code == 0, err
    assert _levels(ray_) == _levels(local)
    for run in (0, 1):
        series = f"traces/run_{run}/series.csv"
        assert (ray_ / series).read_text() == (local / series).read_text()
    prov = json.loads((ray_ / "provenance.json").read_text())
    assert prov["executor"] == "ray"


def test_ray_tasks_that_share_no_filesystem_return_their_files(tmp_path, capsys, monkeypatch):
    spec = write_spec(tmp_path, TOY_SPEC)
    local, ray_ = tmp_path / "local", tmp_path / "ray"
    assert run_cli(["infer", spec, "--out", local, "--workers", "1", *QUICK, "-q"], capsys)[0] == 0
    monkeypatch.setenv("POSETSEARCH_RAY_TRANSFER", "always")
    code, _, err = run_cli(
        ["infer", spec, "--out", ray_, "--executor", "ray", *QUICK, "-q"], capsys
    )
    assert code == 0, err
    assert _levels(ray_) == _levels(local)
    assert (ray_ / "traces/run_1/summary.json").exists()
    assert not list(tmp_path.glob(".posetsearch-*"))  # no marker left behind


def _table(folder):
    keep = ("structure", "max_mean_eval_return", "final_mean_eval_return")
    with (folder / "table.csv").open() as f:
        return [{k: row[k] for k in keep if k in row} for row in csv.DictReader(f)]


def test_compare_on_ray_gives_the_local_table(tmp_path, capsys):
    spec = write_spec(tmp_path, TOY_SPEC)
    args = ["--structures", "parallel,sequential", "--seeds", "1", "--steps", "400", *QUICK]
    args += ["--set", "train.eval_every=5", "--set", "train.eval_games=1", "-q"]
    local, ray_ = tmp_path / "local", tmp_path / "ray"
    code, _, err = run_cli(["compare", spec, "--out", local, "--workers", "2", *args], capsys)
    assert code == 0, err
    code, _, err = run_cli(["compare", spec, "--out", ray_, "--executor", "ray", *args], capsys)
    assert code == 0, err
    assert _table(ray_) == _table(local) and len(_table(local)) == 2


def _ray_task_pids() -> list[int]:
    out = subprocess.run(["pgrep", "-f", "ray::_ray_entry"], capture_output=True, text=True)
    return [int(p) for p in out.stdout.split()]


def test_a_killed_ray_worker_is_retried_and_the_structure_is_the_same(tmp_path, capsys):
    spec = write_spec(tmp_path, TOY_SPEC)
    slower = [*QUICK, "--set", "probe.checkpoint_every=5", "-q"]
    local = tmp_path / "local"
    assert run_cli(["infer", spec, "--out", local, "--workers", "2", *slower], capsys)[0] == 0
    out = tmp_path / "ray"
    cmd = [sys.executable, "-m", "posetsearch", "infer", str(spec), "--out", str(out)]
    proc = subprocess.Popen([*cmd, "--executor", "ray", *slower], stderr=subprocess.PIPE, text=True)
    killed = None
    deadline = time.monotonic() + 240
    run_dirs = [out / "traces" / f"run_{r}" for r in (0, 1)]
    while time.monotonic() < deadline and proc.poll() is None:
        # Which task runs which run is not known, so kill only when every running task's
        # run holds a checkpoint (a task killed before its first checkpoint starts over):
        # each running task runs an unfinished run, and each unfinished run that holds a
        # checkpoint is running, so no more tasks than such runs means they are those runs'.
        # Ray may run the two one after the other (seen in CI): then it is one of each.
        pids = _ray_task_pids()  # before the files: a run that ends in between is not midway
        midway = [d for d in run_dirs if (d / "checkpoint.pt").exists()]
        midway = [d for d in midway if not (d / "summary.json").exists()]
        if pids and len(pids) <= len(midway):
            try:
                os.kill(pids[0], signal.SIGKILL)
            except ProcessLookupError:  # ended since pgrep saw it: look again
                continue
            killed = pids[0]
            break
        time.sleep(0.05)
    assert killed is not None, "no Ray task was seen running while its run held a checkpoint"
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    assert _levels(out) == _levels(local)
    runs = json.loads((out / "structure.json").read_text())["provenance"]["runs"]
    # the killed task's retry continued from that run's checkpoint, and the series agree
    assert any(r["resumed_from_step"] for r in runs), runs
    for run in (0, 1):
        series = f"traces/run_{run}/series.csv"
        assert (out / series).read_text() == (local / series).read_text()


def test_without_ray_the_ray_executor_names_the_extra(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # as on an install without the extra
    spec = write_spec(tmp_path, TOY_SPEC)
    code, _, err = run_cli(["infer", spec, "--out", tmp_path / "o", "--executor", "ray"], capsys)
    assert code == 2 and "pip install 'posetsearch[ray]'" in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()  # nothing written
