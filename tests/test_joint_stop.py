"""``probe.stop: joint``: the runs in rounds, checked together, stopped when the answer is
settled; the decisions, the live stage 1 on the toy env with a known order, and a resume
after a kill."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from conftest import run_cli, run_cli_once, write_spec

from posetsearch.probing.joint import JointCheck, decide

TOP, REST = (0,), (1, 2)


def check(levels, proposed=None, decided=True, runs=3, episodes=10) -> JointCheck:
    return JointCheck(
        episodes=episodes,
        steps=100 * episodes,
        runs=runs,
        levels=levels,
        proposed=proposed or levels,
        p_values=(0.01,) * (len(levels) - 1),
        decided=decided,
    )


def test_settled_once_the_last_checks_were_decided_with_the_same_levels():
    two = (TOP, REST)
    assert not decide([check(two), check(two)], 3, can_add=False).settled
    assert decide([check(two)] * 3, 3, can_add=False).settled
    other = ((1,), (0, 2))
    assert decide([check(other), *[check(two)] * 3], 3, can_add=False).settled
    # a change, or a check that was not decided, starts the count again
    assert not decide([check(two), check(two), check(other)], 3, can_add=False).settled
    broken = [check(two), check(two, decided=False), check(two)]
    assert decide(broken, 3, can_add=False).stable == 1


def test_one_level_is_never_settled():
    one = ((0, 1, 2),)
    assert not decide([check(one, decided=False)] * 5, 3, can_add=False).settled


def test_a_run_is_added_while_the_runs_cannot_confirm_a_steady_proposal():
    one, proposed = ((0, 1, 2),), (TOP, REST)
    steady = [check(one, proposed, decided=False)] * 3
    assert decide(steady, 3, can_add=True).add_run
    assert not decide(steady, 3, can_add=False).add_run  # at max_runs
    flipping = [check(one, p, decided=False) for p in (proposed, ((1,), (0, 2)), proposed)]
    assert not decide(flipping, 3, can_add=True).add_run  # more episodes, not more runs
    # a run was added within the last checks: wait for them all to have it
    mixed = [check(one, proposed, False, runs=3), *[check(one, proposed, False, runs=4)] * 2]
    assert not decide(mixed, 3, can_add=True).add_run


JOINT = """
name: joint-toy
env: {id: posetsearch.envs.toy:ToyOrderEnv}
actions: {bins: 11}
network: {trunk: [32], module_hidden: [16]}
agent: {lr: 1.0e-3, learning_starts: 300, buffer_size: 20_000, target_update: 250,
        epsilon: {decay_steps: 2000}}
probe: {runs: 3, warmup_episodes: 20, score_window: 10, max_steps: 5000, stop: joint,
        check_every: 5, stable_checks: 3, checkpoint_every: 5}
cluster: {smooth: 10, length: 50, max_clusters: 3, bootstrap: 5, settling: 0}
"""


@pytest.fixture(scope="module")
def joint(tmp_path_factory):
    root = tmp_path_factory.mktemp("joint")
    spec = write_spec(root, JOINT, "joint.yaml")
    out = root / "infer"
    code, _, err = run_cli_once(["infer", spec, "--out", out, "--workers", "1", "-q"])
    assert code == 0, err
    return spec, out, json.loads((out / "structure.json").read_text())


@pytest.mark.slow
def test_joint_stage1_settles_on_the_toy_order(joint):
    _, out, data = joint
    assert data["levels"][0] == ["lead"]  # the toy's known top module
    stage1 = data["stage1"]
    assert stage1["stop_rule"] == "joint" and stage1["ended"].startswith("settled")
    checks = stage1["joint_checks"]
    assert [c["episodes"] for c in checks] == list(range(20, 20 + 5 * len(checks), 5))
    assert all(c["decided"] and c["levels"] == data["levels"] for c in checks[-3:])
    # ... and it stopped at the first check where that held
    history = [
        check(tuple(map(tuple, c["levels"])), decided=c["decided"], episodes=c["episodes"])
        for c in checks
    ]
    assert decide(history, 3, can_add=False).settled
    assert not decide(history[:-1], 3, can_add=False).settled
    summaries = [
        json.loads((out / "traces" / f"run_{i}" / "summary.json").read_text()) for i in range(3)
    ]
    assert {s["episodes"] for s in summaries} == {checks[-1]["episodes"]}
    assert all(s["stopped_by"] == "joint" for s in summaries)
    assert stage1["steps"] == sum(s["steps"] for s in summaries) == checks[-1]["steps"]
    assert not list(out.glob("traces/run_*/checkpoint.pt*"))  # finished runs keep no replay


@pytest.mark.slow
def test_killed_mid_stage1_resume_gives_the_same_answer(joint, tmp_path, capsys):
    spec, ref, data = joint
    out = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, "-m", "posetsearch", "infer", str(spec), "--out", str(out)]
        + ["--workers", "1", "-q"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    state = out / "joint.json"
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline and proc.poll() is None:
        if state.exists() and len(json.loads(state.read_text() or "{}").get("checks", [])) >= 2:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "stage 1 ended before it could be killed"
    time.sleep(0.3)  # into the next round
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (out / "structure.json").exists()
    code, _, err = run_cli(
        ["infer", spec, "--out", out, "--resume", "--workers", "1", "-q"], capsys
    )
    assert code == 0, err
    resumed = json.loads((out / "structure.json").read_text())
    assert resumed["levels"] == data["levels"]
    assert resumed["stage1"]["joint_checks"] == data["stage1"]["joint_checks"]
    for run in range(3):
        a = (ref / "traces" / f"run_{run}" / "series.csv").read_text()
        assert a == (out / "traces" / f"run_{run}" / "series.csv").read_text(), run


@pytest.mark.slow
def test_a_run_of_stop_episodes_continues_from_a_paused_checkpoint(tmp_path):
    """Its stop rule is named like the checkpoint's episode count: both survive a pause."""
    from posetsearch.planning.planner import make_plan
    from posetsearch.probing.stage1 import probe_run
    from posetsearch.spec import load_spec

    spec = load_spec(write_spec(tmp_path, JOINT, "joint.yaml"))
    spec = spec.model_copy(
        update={"probe": spec.probe.model_copy(update={"stop": "episodes", "episodes": 30})}
    )
    plan = make_plan(spec)
    job, stop = plan.probe_jobs[0], plan.stop
    straight, paused = tmp_path / "straight", tmp_path / "paused"
    probe_run(spec, plan.modules, job, stop, straight, threads=1)
    first = probe_run(spec, plan.modules, job, stop, paused, threads=1, pause_at=12)
    assert first.stopped_by == "paused" and first.episodes == 12
    done = probe_run(spec, plan.modules, job, stop, paused, threads=1, resume=True)
    assert done.stopped_by == "episodes" and done.episodes == 30
    for name in ("series.csv", "dead_units.csv"):
        a = (straight / "traces" / "run_0" / name).read_text()
        assert a == (paused / "traces" / "run_0" / name).read_text(), name


@pytest.mark.slow
def test_rounds_on_two_workers_share_one_pool_and_give_the_same_answer(joint, tmp_path, capsys):
    spec, ref, data = joint
    out = tmp_path / "two"
    code, _, err = run_cli(["infer", spec, "--out", out, "--workers", "2", "-q"], capsys)
    assert code == 0, err
    two = json.loads((out / "structure.json").read_text())
    assert two["levels"] == data["levels"]
    assert two["stage1"]["joint_checks"] == data["stage1"]["joint_checks"]
    for run in range(3):
        a = (ref / "traces" / f"run_{run}" / "series.csv").read_text()
        assert a == (out / "traces" / f"run_{run}" / "series.csv").read_text(), run


@pytest.mark.slow
def test_a_kept_pool_serves_every_run_of_its_session():
    from posetsearch.running.executors import LocalExecutor
    from posetsearch.running.jobs import Job

    executor = LocalExecutor(2, quiet=True)
    with executor.session():
        pool = executor._kept[2]
        first = executor.run([Job(str(i), _pid, {}) for i in range(2)])
        second = executor.run([Job(str(i), _pid, {}) for i in range(2)])
        assert executor._kept[2] is pool
    assert executor._kept is None
    assert len(first) == len(second) == 2
    assert len(set(first) | set(second)) <= 2  # the same two workers, not new ones


def _pid(payload, progress):
    import os
    import time

    time.sleep(0.2)  # both workers take a job
    return os.getpid()
