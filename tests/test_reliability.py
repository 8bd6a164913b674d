"""Resume after kill -9, locks, checksummed checkpoints, divergence guard."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import uuid

import pytest
import torch
from conftest import run_cli, write_spec

from posetsearch.errors import RunFolderError
from posetsearch.running.checkpoints import load_checkpoint, save_checkpoint
from posetsearch.running.runs import FolderLock

pytestmark = pytest.mark.slow  # every test kills, resumes or races real runs and processes

RESUMABLE = """
name: resumable
env: {id: Hopper-v5}
network: {trunk: [32], module_hidden: [16]}
agent: {learning_starts: 100, buffer_size: 5000, target_update: 200}
train: {threads: 1}
probe: {runs: 2, warmup_episodes: 400, score_window: 5, max_steps: 2500, checkpoint_every: 5}
cluster: {smooth: 3, length: 20, bootstrap: 5, settling: 0}  # the tests read levels and u
"""


def test_resume_after_kill_gives_the_same_series_and_structure(tmp_path, capsys):
    spec = write_spec(tmp_path, RESUMABLE)
    ref = tmp_path / "ref"
    code, _, err = run_cli(["infer", spec, "--out", ref, "--workers", "1", "-q"], capsys)
    assert code == 0, err

    out = tmp_path / "killed"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "posetsearch",
            "infer",
            str(spec),
            "--out",
            str(out),
            "--workers",
            "1",
            "-q",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    ckpt = out / "traces" / "run_1" / "checkpoint.pt"
    deadline = time.monotonic() + 120
    while not ckpt.exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert proc.poll() is None, "the run ended before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)  # mid-way through run 1, run 0 finished
    proc.wait()
    assert not (out / "structure.json").exists()
    run0_summary = (out / "traces" / "run_0" / "summary.json").read_text()

    code, _, err = run_cli(
        ["infer", spec, "--out", out, "--resume", "--workers", "1", "-q"], capsys
    )
    assert code == 0, err
    for run in (0, 1):
        for name in ("series.csv", "dead_units.csv"):
            a = (ref / "traces" / f"run_{run}" / name).read_text()
            b = (out / "traces" / f"run_{run}" / name).read_text()
            assert a == b, f"run {run}'s {name} differs after resume"
    assert (out / "traces" / "run_0" / "summary.json").read_text() == run0_summary  # not rerun
    resumed = json.loads((out / "traces" / "run_1" / "summary.json").read_text())
    assert resumed["resumed_from_step"] and resumed["resumed_from_step"] < resumed["steps"]
    s_ref = json.loads((ref / "structure.json").read_text())
    s_out = json.loads((out / "structure.json").read_text())
    assert s_ref["levels"] == s_out["levels"]
    assert s_ref["uncertainty"] == s_out["uncertainty"]
    # stage 1's wall time counts the killed invocation too: on one worker, at least the
    # runs' own (resume-proof) times, whatever the clock file kept of the killed invocation
    prov = s_out["provenance"]
    # (all written rounded to the millisecond, so their float sum may exceed it by a hair)
    assert prov["stage1_wall_seconds"] >= sum(r["wall_seconds"] for r in prov["runs"]) - 1e-3
    clock = json.loads((out / "stage1_clock.json").read_text())["wall_seconds"]
    assert 0 < clock <= prov["stage1_wall_seconds"] + 0.5


def test_the_stage_clock_keeps_the_time_of_a_killed_invocation(tmp_path):
    from posetsearch.running.stage_clock import StageClock

    path = tmp_path / "stage1_clock.json"
    code = (
        "import sys, time; from pathlib import Path\n"
        "from posetsearch.running.stage_clock import StageClock\n"
        "StageClock(Path(sys.argv[1]), resume=False, every=0.05).__enter__()\n"
        "time.sleep(120)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code, str(path)])
    deadline = time.monotonic() + 60

    def written() -> float:
        try:
            return json.loads(path.read_text())["wall_seconds"]
        except (OSError, ValueError):
            return 0.0

    while written() < 0.5 and time.monotonic() < deadline:
        assert proc.poll() is None, "the clock's process ended early"
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    before = written()
    assert before >= 0.5
    with StageClock(path, resume=True, every=0.05) as clock:
        assert clock.seconds() >= before  # a resume adds the killed invocation's time
    assert written() >= before
    with StageClock(path, resume=False) as fresh:
        assert fresh.seconds() < before  # a fresh start does not
    assert written() < before


def test_a_second_process_on_one_folder_is_refused(tmp_path, capsys, tiny_hopper):
    out = tmp_path / "busy"
    out.mkdir()
    with FolderLock(out):
        code, _, err = run_cli(["infer", tiny_hopper, "--out", out, "-q"], capsys)
        assert code == 2 and "another posetsearch process" in err and str(os.getpid()) in err
        code, _, err = run_cli(["train", tiny_hopper, "--out", out, "-q"], capsys)
        assert code == 2 and "another posetsearch process" in err
    code, _, err = run_cli(["train", tiny_hopper, "--out", out, "-q"], capsys)
    assert code == 0, err  # free again once the holder is gone


def test_corrupt_checkpoint_is_reported_and_the_previous_one_used(tmp_path):
    path = tmp_path / "checkpoint.pt"
    save_checkpoint({"step": torch.tensor(1)}, path)
    save_checkpoint({"step": torch.tensor(2)}, path)
    state, warnings = load_checkpoint(path)
    assert int(state["step"]) == 2 and not warnings
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    state, warnings = load_checkpoint(path)
    assert int(state["step"]) == 1 and "corrupt" in warnings[0]
    prev = tmp_path / "checkpoint.pt.prev"
    prev.write_bytes(b"garbage")
    with pytest.raises(RunFolderError, match="no intact checkpoint"):
        load_checkpoint(path)


def test_existing_inference_is_not_overwritten_and_resume_needs_the_same_spec(
    tmp_path, capsys, toy_spec
):
    out = tmp_path / "o"
    assert run_cli(["infer", toy_spec, "--out", out, "--workers", "1", "-q"], capsys)[0] == 0
    before = (out / "structure.json").read_text()
    code, _, err = run_cli(["infer", toy_spec, "--out", out, "-q"], capsys)
    assert code == 2 and "--resume" in err
    code, _, err = run_cli(["infer", toy_spec, "--out", out, "--resume", "--seed", "9"], capsys)
    assert code == 2 and "seed" in err
    code, _, err = run_cli(["infer", toy_spec, "--resume"], capsys)
    assert code == 2 and "--out" in err
    assert (out / "structure.json").read_text() == before


def test_diverging_loss_stops_with_the_step_named(tmp_path, capsys):
    spec = write_spec(
        tmp_path,
        """
        env: {id: Hopper-v5}
        network: {trunk: [16], module_hidden: [8]}
        agent: {learning_starts: 50, lr: 1.0e+30, grad_clip: null, buffer_size: 1000}
        train: {steps: 400, eval_every: 1000, eval_games: 1}
        """,
    )
    code, out, err = run_cli(["train", spec, "--out", tmp_path / "o", "-q"], capsys)
    assert code == 2 and "diverged" in err and "at step" in err and "Traceback" not in err


TRAIN_RESUMABLE = """
name: train-resumable
env: {id: Hopper-v5}
network: {trunk: [32], module_hidden: [16]}
agent: {learning_starts: 100, buffer_size: 5000, target_update: 200}
train: {steps: 3000, eval_every: 5, eval_games: 1, threads: 1}
"""


def test_train_resumes_after_kill_with_the_same_curve_and_weights(tmp_path, capsys):
    spec = write_spec(tmp_path, TRAIN_RESUMABLE)
    ref = tmp_path / "ref"
    code, _, err = run_cli(["train", spec, "--out", ref, "-s", "sequential", "-q"], capsys)
    assert code == 0, err
    assert not (ref / "resume.pt").exists()  # a finished run keeps no replay copy

    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "posetsearch", "train", str(spec), "--out", str(out)]
    proc = subprocess.Popen(
        [*cmd, "-s", "sequential", "-q"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    resume_file = out / "resume.pt.prev"  # the second resumable state: well into the run
    deadline = time.monotonic() + 120
    while not resume_file.exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.02)
    assert proc.poll() is None, "the run ended before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (out / "summary.json").exists()
    spent = load_checkpoint(out / "resume.pt")[0]["train"]["wall_seconds"]
    assert spent > 0

    code, _, err = run_cli(["train", spec, "--out", out, "-s", "sequential", "-q"], capsys)
    assert code == 2 and "--resume" in err  # never overwritten by accident
    code, _, err = run_cli(
        ["train", spec, "--out", out, "-s", "sequential", "--resume", "-q"], capsys
    )
    assert code == 0, err
    assert (ref / "curve.csv").read_text() == (out / "curve.csv").read_text()
    a, b = (json.loads((d / "summary.json").read_text()) for d in (ref, out))
    assert 0 < b["resumed_from_step"] < b["steps"] == a["steps"]
    assert b["wall_seconds"] >= spent  # the time before the kill is counted too
    assert a["evaluations"] == b["evaluations"]
    wa = load_checkpoint(ref / "checkpoint.pt")[0]["learner"]["online"]
    wb = load_checkpoint(out / "checkpoint.pt")[0]["learner"]["online"]
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    # resuming a finished run repeats nothing
    code, _, err = run_cli(
        ["train", spec, "--out", out, "-s", "sequential", "--resume", "-q"], capsys
    )
    assert code == 0 and json.loads((out / "summary.json").read_text()) == b


def test_compare_continues_an_interrupted_run_where_it_stopped(tmp_path, capsys):
    spec = write_spec(tmp_path, TRAIN_RESUMABLE)
    args = ["--structures", "parallel", "--seeds", "1", "--workers", "1", "-q"]
    ref = tmp_path / "ref"
    assert run_cli(["compare", spec, "--out", ref, *args], capsys)[0] == 0
    out = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, "-m", "posetsearch", "compare", str(spec), "--out", str(out), *args],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if list(out.glob("runs/parallel/seed_*/resume.pt.prev")):
            break
        time.sleep(0.02)
    assert proc.poll() is None, "the comparison ended before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    code, _, err = run_cli(["compare", spec, "--out", out, *args], capsys)
    assert code == 0, err
    (run_ref,) = ref.glob("runs/parallel/seed_*")
    (run_out,) = out.glob("runs/parallel/seed_*")
    assert json.loads((run_out / "summary.json").read_text())["resumed_from_step"] > 0
    assert (run_ref / "curve.csv").read_text() == (run_out / "curve.csv").read_text()
    code, _, err = run_cli(["compare", spec, "--out", out, "--set", "seed=5", *args], capsys)
    assert code == 2 and "seed" in err  # a re-run with another spec is refused


def test_a_nan_observation_stops_stage1_naming_the_env_and_keeps_series_and_checkpoint(
    tmp_path, capsys
):
    spec = write_spec(
        tmp_path,
        """
        env: {id: "envs_for_tests:NaNAfterEnv"}
        network: {trunk: [16], module_hidden: [8]}
        agent: {learning_starts: 1000, buffer_size: 2000}
        probe: {runs: 1, warmup_episodes: 50, max_steps: 2000, checkpoint_every: 2}
        """,
    )
    out = tmp_path / "o"
    code, _, err = run_cli(["infer", spec, "--out", out, "--workers", "1", "-q"], capsys)
    assert code == 2 and "Traceback" not in err
    # named at once, as the environment's fault, not later as a diverged loss
    assert "envs_for_tests:NaNAfterEnv returned a non-finite observation at step 55" in err
    assert "diverged" not in err
    run = out / "traces" / "run_0"
    rows = (run / "series.csv").read_text().splitlines()[1:]
    assert len(rows) == 5  # the five episodes before the one that broke
    state, warnings = load_checkpoint(run / "checkpoint.pt")
    assert state["episode"] == 4 and not warnings


def test_a_full_disk_is_a_clear_error_and_the_run_resumes_from_what_was_saved(tmp_path, capsys):
    # RLIMIT_FSIZE stands in for a full disk: a write past it fails (EFBIG) the way a write to
    # a full disk fails (ENOSPC), without filling this machine's disk
    import resource

    spec = write_spec(tmp_path, TRAIN_RESUMABLE)
    ref = tmp_path / "ref"
    assert run_cli(["train", spec, "--out", ref, "-q"], capsys)[0] == 0
    out = tmp_path / "full"

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (150_000, 150_000))

    proc = subprocess.run(
        [sys.executable, "-m", "posetsearch", "train", str(spec), "--out", str(out), "-q"],
        preexec_fn=limit,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 2, proc.stderr
    assert "cannot write resume.pt: File too large" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not list(out.glob(".*.tmp")) and not (out / "summary.json").exists()
    assert json.loads((out / "provenance.json").read_text())["seed"] == 0  # still intact
    state, warnings = load_checkpoint(out / "resume.pt")  # falls back to the previous copy
    assert state["step"] > 0 and warnings == []
    code, _, err = run_cli(["train", spec, "--out", out, "--resume", "-q"], capsys)
    assert code == 0, err
    assert (ref / "curve.csv").read_text() == (out / "curve.csv").read_text()


def _processes_marked(mark: str) -> list[int]:
    """Pids of live processes whose environment holds ``mark`` (Linux /proc)."""
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/environ", "rb") as f:
                if mark.encode() in f.read():
                    found.append(int(entry))
        except OSError:
            continue
    return found


def _series_rows(out) -> int:
    return sum(
        max(0, len(p.read_text().splitlines()) - 1) for p in out.glob("traces/run_*/series.csv")
    )


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_two_worker_inference_killed_three_times_resumes_to_the_same_structure(tmp_path, capsys):
    spec = write_spec(tmp_path, RESUMABLE)
    ref = tmp_path / "ref"
    code, _, err = run_cli(["infer", spec, "--out", ref, "--workers", "1", "-q"], capsys)
    assert code == 0, err
    total = _series_rows(ref)
    out = tmp_path / "killed"
    for i, fraction in enumerate((0.1, 0.4, 0.7)):
        mark = f"POSETSEARCH_KILL_TEST={uuid.uuid4().hex}"
        args = [sys.executable, "-m", "posetsearch", "infer", str(spec), "--out", str(out)]
        args += ["--workers", "2", "-q"] + (["--resume"] if i else [])
        env = {**os.environ, mark.split("=")[0]: mark.split("=")[1]}
        proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        deadline = time.monotonic() + 120
        while _series_rows(out) < fraction * total and time.monotonic() < deadline:
            assert proc.poll() is None, "the inference ended before it could be killed"
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        # every worker and the manager die with it: nothing keeps appending or holds the lock
        deadline = time.monotonic() + 10
        while _processes_marked(mark) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _processes_marked(mark), "processes of the killed inference live on"
        rows = _series_rows(out)
        time.sleep(1.0)
        assert _series_rows(out) == rows
        with FolderLock(out):
            pass
        assert not (out / "structure.json").exists()
    # the time a run had spent when its checkpoint was written travels with it
    from posetsearch.running.checkpoints import has_checkpoint, load_checkpoint

    spent = {}
    for run in (0, 1):
        ckpt = out / "traces" / f"run_{run}" / "checkpoint.pt"
        if has_checkpoint(ckpt):
            spent[run] = load_checkpoint(ckpt)[0]["stage1"]["elapsed"]["wall_seconds"]
    assert spent and all(seconds > 0 for seconds in spent.values())
    code, _, err = run_cli(["infer", spec, "--out", out, "--resume", "-q"], capsys)
    assert code == 0, err
    for run, seconds in spent.items():  # a resumed run's summary counts its time before
        summary = json.loads((out / "traces" / f"run_{run}" / "summary.json").read_text())
        assert summary["resumed_from_step"] and summary["wall_seconds"] >= seconds
    assert not list(out.rglob(".*.tmp"))  # temporaries of interrupted writes are gone
    for run in (0, 1):
        a = (ref / "traces" / f"run_{run}" / "series.csv").read_text()
        b = (out / "traces" / f"run_{run}" / "series.csv").read_text()
        assert a == b, f"run {run} differs after three kills"
    s_ref = json.loads((ref / "structure.json").read_text())
    s_out = json.loads((out / "structure.json").read_text())
    assert s_ref["levels"] == s_out["levels"]


def test_temporaries_of_interrupted_writes_are_cleaned_when_a_run_starts(tmp_path):
    from posetsearch.running.runs import run_folder

    folder = tmp_path / "o"
    (folder / "traces" / "run_0").mkdir(parents=True)
    (folder / "spec.resolved.yaml").write_text("name: x\n")
    left = [folder / ".resume.pt.k2j3.tmp", folder / "traces" / "run_0" / ".series.csv.x.tmp"]
    for path in left:
        path.write_bytes(b"partial")
    keep = folder / "traces" / "run_0" / "series.csv"
    keep.write_text("episode\n")
    with run_folder(folder, fresh=False, kind="inference"):
        assert not any(p.exists() for p in left)
    assert keep.exists()


def test_json_outputs_are_standard_json():
    from posetsearch.running.runs import standard_json

    text = standard_json({"a": float("inf"), "b": [float("nan"), 1.5], "c": {"d": -float("inf")}})
    assert json.loads(text) == {"a": None, "b": [None, 1.5], "c": {"d": None}}
    assert "Infinity" not in text and "NaN" not in text


def test_outputs_get_the_usual_file_mode(tmp_path):
    from posetsearch.running.runs import atomic_write_json

    old = os.umask(0o022)
    try:
        atomic_write_json(tmp_path / "a.json", {"x": 1})
    finally:
        os.umask(old)
    assert (tmp_path / "a.json").stat().st_mode & 0o777 == 0o644


def _children(pid: int) -> list[int]:
    kids = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    if int(f.read().rsplit(")", 1)[1].split()[1]) == pid:
                        kids.append(int(entry))
            except (OSError, IndexError, ValueError):
                continue
    return kids


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_worker_killed_alone_ends_infer_with_a_clear_error_and_it_resumes(tmp_path, capsys):
    spec = write_spec(tmp_path, RESUMABLE)
    out = tmp_path / "o"
    args = [sys.executable, "-m", "posetsearch", "infer", str(spec), "--out", str(out)]
    proc = subprocess.Popen(
        [*args, "--workers", "2", "-q"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    deadline = time.monotonic() + 120
    while _series_rows(out) < 10 and time.monotonic() < deadline:
        time.sleep(0.05)
    # the pool's workers train; the spawned manager (if any) and resource tracker do not
    busy = max(_children(proc.pid), key=lambda p: _cpu_ticks(p))
    os.kill(busy, signal.SIGKILL)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 2 and "Traceback" not in err, err
    assert "a worker process died" in err and "--resume" in err
    code, _, err = run_cli(["infer", spec, "--out", out, "--resume", "-q"], capsys)
    assert code == 0, err


def _cpu_ticks(pid: int) -> int:
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return int(fields[11]) + int(fields[12])
    except (OSError, IndexError, ValueError):
        return -1
