"""Faults outside the user's spec: what a planted file, a full disk, a file-size limit, a
silent address, an env that never ends or a torn checkpoint does to a command. Each must
end (no hang), say what happened (no silent success, exit 2, no traceback) and lose nothing
already written."""

from __future__ import annotations

import json
import os
import resource
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import tracemalloc
from types import SimpleNamespace

import pytest
from conftest import ROOT, good_file, run_cli, run_cli_once, write, write_spec

from posetsearch.errors import PosetsearchError, StructureError
from posetsearch.running.checkpoints import load_checkpoint, save_checkpoint
from posetsearch.running.runs import FolderLock

SUBPROCESS_ENV = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "tests"), str(ROOT)])}


def _clean(code: int, out: str, err: str, words: list[str]) -> None:
    assert code == 2, (out, err)
    assert "Traceback" not in out + err and "Exception in thread" not in out + err
    for word in words:
        assert word in err, f"{word!r} not in {err!r}"


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """One tiny finished training run (best.pt, checkpoint.pt) the checkpoint tests copy."""
    root = tmp_path_factory.mktemp("trained")
    spec = write_spec(
        root,
        "env: {id: Hopper-v5}\nnetwork: {trunk: [16], module_hidden: [8]}\n"
        "agent: {learning_starts: 50, buffer_size: 500, target_update: 100}\n"
        "train: {steps: 250, eval_every: 5, eval_games: 1}\n",
    )
    out = root / "run"
    code, _, err = run_cli_once(["train", spec, "--out", out, "-q"])
    assert code == 0, err
    return SimpleNamespace(root=root, spec=spec, out=out)


def _copy(trained, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(trained.out, run)
    return run


# --- the run folder's lock ------------------------------------------------------------------
@pytest.mark.parametrize("planted", ["fifo", "huge-number", "garbage"])
def test_a_planted_lock_pid_neither_blocks_nor_breaks_taking_the_lock(planted, tmp_path):
    holder = tmp_path / ".lock.pid"
    if planted == "fifo":
        os.mkfifo(holder)
    else:
        holder.write_text("9" * 5000 if planted == "huge-number" else "pid: me")
    done = threading.Event()

    def take() -> None:
        with FolderLock(tmp_path):
            assert holder.read_text() == str(os.getpid())  # replaced by a regular file
        done.set()

    thread = threading.Thread(target=take, daemon=True)
    thread.start()
    thread.join(10)
    assert done.is_set(), "taking the lock blocked on the planted .lock.pid"


# --- work bounded by the input, not by what it implies ---------------------------------------
def test_a_20000_module_chain_is_refused_in_linear_memory(tmp_path):
    from posetsearch.structure import read_structure_file

    n = 20_000
    data = good_file()
    data["modules"] = [
        {"name": f"m{i}", "index": i, "bins": 3, "low": -1.0, "high": 1.0} for i in range(n)
    ]
    data["levels"] = [[f"m{i}"] for i in range(n)]
    data["edges"] = []
    path = write(tmp_path, data)
    tracemalloc.start()
    try:
        with pytest.raises(StructureError, match="199,990,000 here, 0 given"):
            read_structure_file(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 300 << 20, f"{peak / 2**20:.0f} MiB: the implied edges were built"


# --- envs that never end an episode -----------------------------------------------------------
def test_an_env_that_never_ends_an_episode_finishes_train_within_its_budget(tmp_path, capsys):
    spec = write_spec(
        tmp_path,
        "env: {id: 'envs_for_tests:NeverEndingEnv'}\nnetwork: {trunk: [8], module_hidden: [4]}\n"
        "agent: {learning_starts: 50, buffer_size: 500}\n"
        "train: {steps: 300, eval_games: 1, eval_max_steps: 400}\n",
    )
    started = time.monotonic()
    with pytest.warns(RuntimeWarning, match="had not ended after 400 steps"):
        code, _, err = run_cli(["train", spec, "--out", tmp_path / "t", "-q"], capsys)
    assert code == 0, err
    assert time.monotonic() - started < 60
    summary = json.loads((tmp_path / "t" / "summary.json").read_text())
    assert summary["steps"] == 300 and summary["episodes"] == 0


# --- checkpoints ---------------------------------------------------------------------------
def test_a_full_disk_while_best_pt_is_written_leaves_the_old_one_in_place(trained, tmp_path):
    run = _copy(trained, tmp_path)
    before = (run / "best.pt").read_bytes()
    code = (
        "import resource, sys, torch\n"
        "from posetsearch.running.checkpoints import save_checkpoint\n"
        f"limit = {len(before)} + 4096\n"
        "resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))\n"
        "big = {'weights': torch.zeros(4 * limit // 4)}\n"
        f"save_checkpoint(big, {str(run / 'best.pt')!r})\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode != 0 and "File too large" in proc.stderr, proc.stderr[-500:]
    assert (run / "best.pt").read_bytes() == before  # never renamed away
    state, notes = load_checkpoint(run / "best.pt")
    assert notes == [] and "learner" in state
    assert not list(run.glob(".*.tmp"))


def test_saving_keeps_the_previous_copy_and_never_leaves_the_file_absent(tmp_path):
    path = tmp_path / "best.pt"
    save_checkpoint({"step": 1}, path)
    save_checkpoint({"step": 2}, path)
    assert load_checkpoint(path)[0]["step"] == 2
    assert load_checkpoint(path.with_name("best.pt.prev"))[0]["step"] == 1
    # a kill between the sidecar and the rename: the new sidecar beside the old file
    (tmp_path / "best.pt.sha256").write_text("0" * 64 + "\n")
    state, notes = load_checkpoint(path)
    assert state["step"] == 1 and "used its previous copy best.pt.prev" in notes[-1]


@pytest.mark.parametrize("damage", ["missing", "torn"])
def test_evaluate_and_export_play_the_previous_copy_and_say_so(damage, trained, tmp_path, capsys):
    run = _copy(trained, tmp_path)
    save_checkpoint(load_checkpoint(run / "best.pt")[0], run / "best.pt")  # makes a .prev
    if damage == "missing":
        (run / "best.pt").unlink()
    else:
        data = (run / "best.pt").read_bytes()
        (run / "best.pt").write_bytes(data[: len(data) // 2])
    code, out, err = run_cli(["evaluate", run, "--episodes", "1"], capsys)
    assert code == 0, err
    assert f"best.pt is {'missing' if damage == 'missing' else 'not intact'}" in out
    assert "best.pt.prev" in out
    code, out, err = run_cli(["export", run, "--out", tmp_path / "p.pt"], capsys)
    assert code == 0 and "previous copy best.pt.prev" in err, err


def test_an_empty_checkpoint_with_a_matching_sidecar_is_refused(trained, tmp_path, capsys):
    run = _copy(trained, tmp_path)
    (run / "summary.json").unlink()
    (run / "resume.pt").write_bytes(b"")
    (run / "resume.pt.sha256").write_text(
        "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855\n"
    )
    args = ["train", trained.spec, "--out", run, "--resume", "-q"]
    _clean(*run_cli(args, capsys), ["resume.pt", "not a posetsearch checkpoint"])


def test_a_checkpoint_whose_step_is_not_a_number_is_refused(trained, tmp_path, capsys):
    run = _copy(trained, tmp_path)
    state = load_checkpoint(run / "best.pt")[0]
    state["step"] = "many"
    save_checkpoint(state, run / "best.pt")
    _clean(*run_cli(["evaluate", run], capsys), ["best.pt", "'many'", "not a step count"])


@pytest.mark.parametrize("command", ["evaluate", "export"])
@pytest.mark.parametrize("planted", ["bare-tensor", "list", "nan-weights", "inf-weights"])
def test_a_best_pt_that_is_no_run_state_or_holds_broken_weights_is_refused(
    planted, command, trained, tmp_path, capsys
):
    import torch

    run = _copy(trained, tmp_path)
    state = load_checkpoint(run / "best.pt")[0]
    if planted == "bare-tensor":
        state = torch.zeros(3)
    elif planted == "list":
        state = [1, 2]
    else:
        online = state["learner"]["online"]
        name = next(k for k, v in online.items() if v.is_floating_point())
        online[name] = (
            online[name].clone().fill_(float("nan" if planted == "nan-weights" else "inf"))
        )
    save_checkpoint(state, run / "best.pt")
    args = ["evaluate", run, "--episodes", "1"] if command == "evaluate" else ["export", run]
    if command == "export":
        args += ["--out", tmp_path / "p.pt"]
    words = ["not finite"] if planted.endswith("weights") else ["not a posetsearch checkpoint"]
    _clean(*run_cli(args, capsys), ["best.pt", *words])
    assert not (tmp_path / "p.pt").exists()


@pytest.mark.parametrize("target", ["a-file", "/dev/null"])
def test_evaluate_video_into_something_that_is_not_a_folder(target, trained, tmp_path, capsys):
    pytest.importorskip("moviepy")
    video = tmp_path / "clip.mp4" if target == "a-file" else "/dev/null"
    if target == "a-file":
        video.write_text("x")
    args = ["evaluate", trained.out, "--episodes", "1", "--video", video]
    _clean(*run_cli(args, capsys), ["not a folder"])


# --- output that cannot all be written ---------------------------------------------------------
@pytest.mark.parametrize("command", [["schema", "spec"], ["show", "{file}", "--format", "graphml"]])
def test_output_cut_by_a_file_size_limit_is_an_error(command, tmp_path):
    structure = write(tmp_path, good_file())
    args = [str(structure) if a == "{file}" else a for a in command]

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (512, 512))

    with (tmp_path / "out.txt").open("wb") as sink:
        proc = subprocess.run(
            [sys.executable, "-m", "posetsearch", *args],
            stdout=sink,
            stderr=subprocess.PIPE,
            text=True,
            preexec_fn=limit,
            env=SUBPROCESS_ENV,
        )
    _clean(proc.returncode, "", proc.stderr, ["standard output", "cut", "File too large"])


def test_tensorboard_into_a_folder_that_cannot_be_written(trained, tmp_path, capsys):
    pytest.importorskip("tensorboard")
    run = _copy(trained, tmp_path)
    (run / "summary.json").unlink()
    (run / "tensorboard").write_text("a file where the folder goes")
    args = ["train", trained.spec, "--out", run, "--resume", "--tensorboard", "-q"]
    _clean(*run_cli(args, capsys), ["tensorboard", "cannot write TensorBoard files"])


# --- the Python API: its arguments checked, nothing written before -------------------------
@pytest.mark.parametrize(
    "call, where",
    [
        (lambda p, s: p.evaluate(s.out, episodes="2"), "--episodes"),
        (lambda p, s: p.train(s.spec, out=s.tmp / "o", steps="abc", quiet=True), "--steps"),
        (lambda p, s: p.train(s.spec, out=s.tmp / "o", steps=0, quiet=True), "--steps"),
        (lambda p, s: p.infer(s.spec, out=s.tmp / "o", workers="2", quiet=True), "--workers"),
        (lambda p, s: p.infer(s.spec, out=s.tmp / "o", workers=0, quiet=True), "--workers"),
        (lambda p, s: p.compare(s.spec, seeds=1.5, out=s.tmp / "o", quiet=True), "--seeds"),
        (lambda p, s: p.validate(s.spec, overrides=None), "overrides"),
        (lambda p, s: p.validate(s.spec, overrides="seed=3"), "overrides"),
        (lambda p, s: p.validate(42), "spec"),
    ],
)
def test_the_api_refuses_wrong_arguments_before_writing(call, where, trained, tmp_path):
    import posetsearch

    state = SimpleNamespace(spec=trained.spec, out=trained.out, tmp=tmp_path)
    with pytest.raises(PosetsearchError) as info:
        call(posetsearch, state)
    assert info.value.where == where
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("env", ["Hopper-v5", 3, [1, 2], "discrete"])
def test_load_structure_refuses_what_is_not_an_env(env, tmp_path):
    import gymnasium as gym

    import posetsearch

    path = write(tmp_path, good_file())
    if env == "discrete":
        env = gym.make("CartPole-v1")
    with pytest.raises(PosetsearchError, match="Discrete|gymnasium Env or a sequence"):
        posetsearch.load_structure(path, env=env)


# --- a Ray address where nothing answers ---------------------------------------------------
def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]  # closed again once this returns


def _infer_on_ray(spec, port: int, out) -> list[str]:
    """``posetsearch infer`` on the Ray executor at a local port (the probe tests' command)."""
    return [sys.executable, "-m", "posetsearch", "infer", str(spec), "--executor", "ray"] + [
        "--ray-address",
        f"127.0.0.1:{port}",
        "--out",
        str(out),
        "-q",
    ]


@pytest.mark.slow
def test_a_ray_address_that_does_not_answer_fails_fast(tmp_path):
    pytest.importorskip("ray")
    spec = write_spec(tmp_path, "env: {id: Hopper-v5}\n")
    started = time.monotonic()
    proc = subprocess.run(
        _infer_on_ray(spec, _closed_port(), tmp_path / "o"),
        capture_output=True,
        text=True,
        timeout=60,
        env=SUBPROCESS_ENV,
    )
    assert time.monotonic() - started < 30
    _clean(proc.returncode, proc.stdout, proc.stderr, ["--ray-address", "nothing answers"])
    assert not (tmp_path / "o").exists()


@pytest.mark.slow  # imports Ray in a subprocess
def test_a_probe_time_that_is_no_number_of_seconds_is_refused_and_named(tmp_path):
    pytest.importorskip("ray")
    spec = write_spec(tmp_path, "env: {id: Hopper-v5}\n")
    proc = subprocess.run(
        _infer_on_ray(spec, _closed_port(), tmp_path / "o"),
        capture_output=True,
        text=True,
        timeout=60,
        env={**SUBPROCESS_ENV, "POSETSEARCH_RAY_PROBE_SECONDS": "soon"},
    )
    _clean(proc.returncode, proc.stdout, proc.stderr, ["POSETSEARCH_RAY_PROBE_SECONDS", "soon"])
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_ctrl_c_while_waiting_for_a_ray_address_ends_it_at_once(tmp_path):
    """A listening socket with a full backlog takes no connection: the probe waits, and
    SIGINT must end the command within 5 s."""
    pytest.importorskip("ray")
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(0)
    port = server.getsockname()[1]
    fillers = []
    for _ in range(4):  # fill the accept queue; later connects get no answer
        c = socket.socket()
        c.setblocking(False)
        c.connect_ex(("127.0.0.1", port))
        fillers.append(c)
    spec = write_spec(tmp_path, "env: {id: Hopper-v5}\n")
    proc = subprocess.Popen(
        _infer_on_ray(spec, port, tmp_path / "o"),
        stderr=subprocess.PIPE,
        text=True,
        # a probe of 120 s: ending within 30 s of Ctrl-C is "at once" even on a loaded machine
        env={**SUBPROCESS_ENV, "POSETSEARCH_RAY_PROBE_SECONDS": "120"},
        # Ctrl-C as at a terminal: a test run started in the background (`cmd &`) hands its
        # children SIGINT ignored, and Python then installs no KeyboardInterrupt handler
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        time.sleep(6)  # imports done, the probe waiting
        assert proc.poll() is None, "the probe did not wait: the test's premise failed"
        proc.send_signal(signal.SIGINT)
        sent = time.monotonic()
        proc.wait(timeout=60)
        assert time.monotonic() - sent < 30
        assert proc.returncode == 130 and "interrupted" in proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
        for c in fillers:
            c.close()
        server.close()


@pytest.mark.parametrize(
    "args",
    [["train", "{spec}", "--steps", "0"], ["infer", "{spec}", "--workers", "0"]],
    ids=["train-steps-0", "infer-workers-0"],
)
def test_a_bad_count_on_the_command_line_leaves_no_folder(args, trained, tmp_path, capsys):
    args = [str(trained.spec) if a == "{spec}" else a for a in args]
    _clean(*run_cli([*args, "--out", tmp_path / "o", "-q"], capsys), ["must be at least 1"])
    assert not (tmp_path / "o").exists()


def test_evaluate_and_export_take_device_and_quiet(trained, tmp_path, capsys):
    code, out, err = run_cli(["evaluate", trained.out, "-n", "2", "--device", "cpu"], capsys)
    assert code == 0 and "episode 2/2: return" in err, err
    code, out, err = run_cli(["evaluate", trained.out, "-n", "1", "-q"], capsys)
    assert code == 0 and "episode" not in err
    args = ["export", trained.out, "--out", tmp_path / "p.pt", "--device", "cpu"]
    code, out, err = run_cli(args, capsys)
    assert code == 0 and "checked against the network" in err, err
    bad = ["evaluate", trained.out, "--device", "tpu"]
    _clean(*run_cli(bad, capsys), ["--device", "tpu"])


# --- a stage-1 record read back: every file is untrusted input -----------------------------
@pytest.fixture(scope="module")
def inferred(tmp_path_factory):
    """One tiny finished Hopper-v5 inference (two runs) that the record tests copy and damage."""
    root = tmp_path_factory.mktemp("inferred")
    spec = write_spec(
        root,
        "env: {id: Hopper-v5}\nnetwork: {trunk: [16], module_hidden: [8]}\n"
        "agent: {learning_starts: 50, buffer_size: 500, target_update: 100}\n"
        "probe: {runs: 2, warmup_episodes: 5, score_window: 5, max_steps: 400}\n"
        "cluster: {smooth: 3, length: 20}\n",
    )
    out = root / "infer"
    code, _, err = run_cli_once(["infer", spec, "--out", out, "-q", "--workers", "1"])
    assert code == 0, err
    return SimpleNamespace(spec=spec, out=out)


def _edit_summary(path, **fields):
    data = json.loads(path.read_text())
    data.update(fields)
    path.write_text(json.dumps(data))


def _edit_series(path, edit):
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(edit(lines)))


def _set_cell(lines, column, value):
    header = lines[0].rstrip("\n").split(",")
    row = lines[2].rstrip("\n").split(",")
    row[header.index(column)] = value
    return [lines[0], lines[1], ",".join(row) + "\n", *lines[3:]]


def _drop_column(lines, column):
    index = lines[0].rstrip("\n").split(",").index(column)
    return [
        ",".join(c for j, c in enumerate(line.rstrip("\n").split(",")) if j != index) + "\n"
        for line in lines
    ]


RECORD_DAMAGE = {
    # (what is damaged, how, words the error must hold besides the file's name)
    "summary-run-of-another-folder": (
        "summary.json",
        lambda p: _edit_summary(p, run=1),
        ["run is 1, its folder says 0"],
    ),
    "summary-steps-past-the-guard": (
        "summary.json",
        lambda p: _edit_summary(p, steps=1e9),
        ["past the step guard"],
    ),
    "summary-seed-of-another-run": (
        "summary.json",
        lambda p: _edit_summary(p, seed=12345),
        ["seed is 12345"],
    ),
    "summary-a-list": (
        "summary.json",
        lambda p: p.write_text("[1, 2]"),
        ["not a readable stage-1 run summary"],
    ),
    "summary-torn": (
        "summary.json",
        lambda p: p.write_text(p.read_text()[:40]),
        ["not a readable stage-1 run summary"],
    ),
    "series-nan": (
        "series.csv",
        lambda p: _edit_series(p, lambda ls: _set_cell(ls, "foot_joint", "nan")),
        ["line 3", "'foot_joint'", "not a finite value"],
    ),
    "series-1e308": (
        "series.csv",
        lambda p: _edit_series(p, lambda ls: _set_cell(ls, "leg_joint", "1e308")),
        ["line 3", "'leg_joint'", "not a finite value"],
    ),
    "series-a-word": (
        "series.csv",
        lambda p: _edit_series(p, lambda ls: _set_cell(ls, "leg_joint", "abc")),
        ["line 3", "'abc' is not a number"],
    ),
    "series-column-dropped": (
        "series.csv",
        lambda p: _edit_series(p, lambda ls: _drop_column(ls, "thigh_joint")),
        ["no column 'thigh_joint'"],
    ),
    "series-last-row-torn": (
        "series.csv",
        lambda p: p.write_text(p.read_text().rstrip("\n").rsplit(",", 2)[0] + "\n"),
        ["field(s) where the header has", "torn"],
    ),
    "series-header-only": (
        "series.csv",
        lambda p: _edit_series(p, lambda ls: ls[:1]),
        ["holds 0 episode(s)", "incomplete or was edited"],
    ),
    "series-a-row-missing": (
        "series.csv",
        lambda p: _edit_series(p, lambda ls: ls[:-1]),
        ["episode(s), its summary.json says"],
    ),
    "series-empty": ("series.csv", lambda p: p.write_text(""), ["empty"]),
}


@pytest.mark.parametrize("damage", RECORD_DAMAGE, ids=list(RECORD_DAMAGE))
def test_a_damaged_stage1_record_is_refused_by_name_and_nothing_is_rewritten(
    damage, inferred, tmp_path, capsys
):
    name, edit, words = RECORD_DAMAGE[damage]
    out = tmp_path / "infer"
    shutil.copytree(inferred.out, out)
    edit(out / "traces" / "run_0" / name)
    before = _outputs(out)
    args = ["infer", inferred.spec, "--out", out, "--resume", "-q"]
    _clean(*run_cli(args, capsys), [f"run_0/{name}", *words])
    assert _outputs(out) == before


def _outputs(folder):
    """The inference's own files (the stage clock keeps counting the time of every try)."""
    return {
        p.name: p.read_bytes()
        for p in folder.iterdir()
        if p.is_file() and p.name not in ("stage1_clock.json", ".lock", ".lock.pid")
    }


def test_a_symlinked_series_is_refused_not_followed(inferred, tmp_path, capsys):
    out = tmp_path / "infer"
    shutil.copytree(inferred.out, out)
    series = out / "traces" / "run_0" / "series.csv"
    elsewhere = tmp_path / "elsewhere.csv"
    series.rename(elsewhere)
    series.symlink_to(elsewhere)
    args = ["infer", inferred.spec, "--out", out, "--resume", "-q"]
    _clean(*run_cli(args, capsys), ["run_0/series.csv", "symbolic link"])


@pytest.mark.parametrize("window", ["[100000,100001]", "[0.5,0.5000001]", "[3,4]"])
def test_a_cluster_window_that_keeps_a_point_or_two_is_refused(window, inferred, tmp_path, capsys):
    out = tmp_path / "infer"
    shutil.copytree(inferred.out, out)
    before = (out / "structure.json").read_bytes()
    args = [
        "infer",
        inferred.spec,
        "--out",
        out,
        "--resume",
        "-q",
        "--set",
        f"cluster.episodes={window}",
    ]
    _clean(*run_cli(args, capsys), ["cluster.episodes", "run 0", "re-cluster"])
    assert (out / "structure.json").read_bytes() == before
