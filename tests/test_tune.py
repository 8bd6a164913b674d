"""``posetsearch tune``: real Optuna storages, worker processes, kill and resume."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import optuna
import pytest
from conftest import run_cli, write_spec

pytestmark = pytest.mark.slow  # every test runs a study: processes and real envs

TUNE_SPEC = """
name: tunetoy
env: {id: "posetsearch.envs.toy:ToyOrderEnv"}
actions: {bins: 11}
network: {trunk: [32], module_hidden: [16]}
agent: {learning_starts: 200, buffer_size: 5000, target_update: 250, lr: 1.0e-3,
        epsilon: {decay_steps: 1000}}
probe: {runs: 1, warmup_episodes: 10, k: 1.5, score_window: 5, max_steps: 1200}
cluster: {smooth: 5, length: 30, max_clusters: 3, settling: 0}  # trials read only levels
search:
  trials: 3
  repeats: 1
  heartbeat: 1
  space:
    k: [1.2, 1.5]
    agent.lr: {low: 1.0e-4, high: 1.0e-2, log: true}
"""


def finished(url: str, name: str = "tunetoy") -> list[optuna.trial.FrozenTrial]:
    study = optuna.load_study(study_name=name, storage=url)
    return [t for t in study.get_trials() if t.state == optuna.trial.TrialState.COMPLETE]


def test_two_workers_on_one_sqlite_storage_finish_every_trial_once(tmp_path, capsys):
    spec = write_spec(tmp_path, TUNE_SPEC)
    out = tmp_path / "study"
    code, stdout, err = run_cli(["tune", spec, "--workers", "2", "--out", out, "-q"], capsys)
    assert code == 0, err
    url = f"sqlite:///{out / 'study.db'}"
    done = finished(url)
    assert len(done) == 3  # --trials is the total over both workers
    assert len({t.number for t in done}) == 3
    rows = list(csv.DictReader((out / "trials.csv").open()))
    assert [r["state"] for r in rows].count("COMPLETE") == 3
    for t in done:
        assert t.user_attrs["overrides"][0].startswith("probe.k=")  # replayable
        assert 0.0 <= t.values[0] <= 1.0 and t.values[1] > 0
    assert (out / "pareto.png").exists() and (out / "history.png").exists()
    assert list((out / "best").glob("trial_*.json"))
    assert "Pareto front" in stdout
    # running the same command again resumes the study: nothing more to do
    code, stdout, err = run_cli(["tune", spec, "--workers", "2", "--out", out, "-q"], capsys)
    assert code == 0, err
    assert len(finished(url)) == 3


GRID_SPEC = TUNE_SPEC.replace("trials: 3", "trials: 2\n  grid: true").replace(
    "    agent.lr: {low: 1.0e-4, high: 1.0e-2, log: true}\n", ""
)
TESTS = Path(__file__).parent


def _start_until_it_hangs(spec, out, marker, stderr) -> subprocess.Popen:
    """`tune` in its own session on an env that hangs mid-trial once ``marker`` is set;
    returns when a worker has created ``marker`` (hanging there), the command ended, or 180 s
    passed."""
    path = os.pathsep.join(p for p in (str(TESTS), os.environ.get("PYTHONPATH")) if p)
    proc = subprocess.Popen(
        [sys.executable, "-m", "posetsearch", "tune", str(spec), "--out", str(out), "-q"],
        stdout=subprocess.DEVNULL,
        stderr=stderr,
        text=True,
        start_new_session=True,
        env={**os.environ, "HANG_MARKER": str(marker), "PYTHONPATH": path},
    )
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline and proc.poll() is None and not marker.exists():
        time.sleep(0.1)
    return proc


def _kill_mid_trial(spec, out) -> optuna.trial.FrozenTrial:
    """Start `tune` on an env that hangs mid-trial once ``HANG_MARKER`` is set, kill it
    (coordinator and worker) there, and return the trial left RUNNING in the storage."""
    marker, log = out.parent / f"{out.name}.hanging", out.parent / f"{out.name}.stderr"
    with log.open("w") as stderr:
        proc = _start_until_it_hangs(spec, out, marker, stderr)
    if not marker.exists():
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        pytest.fail(f"no trial reached its hanging step; stderr: {log.read_text()[-2000:]}")
    os.killpg(proc.pid, signal.SIGKILL)  # the coordinator and its worker, mid-trial
    proc.wait()
    study = optuna.load_study(study_name="tunetoy", storage=f"sqlite:///{out / 'study.db'}")
    running = study.get_trials(states=(optuna.trial.TrialState.RUNNING,))
    assert len(running) == 1, [t.state for t in study.get_trials()]
    return running[0]


def test_ctrl_c_fails_this_commands_trial_and_ends_its_worker(tmp_path):
    spec = write_spec(
        tmp_path,
        GRID_SPEC.replace("posetsearch.envs.toy:ToyOrderEnv", "envs_for_tests:HangingToyEnv"),
    )
    out, marker = tmp_path / "study", tmp_path / "hanging"
    proc = _start_until_it_hangs(spec, out, marker, subprocess.PIPE)
    time.sleep(0.2)  # the pid is written
    try:
        assert marker.exists(), proc.stderr.read()[-2000:] if proc.poll() is not None else ""
        worker = int(marker.read_text())
        os.kill(proc.pid, signal.SIGINT)  # the driver only, as Ctrl-C in a terminal would not
        _, err = proc.communicate(timeout=60)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and err.rstrip().endswith("interrupted")
    study = optuna.load_study(study_name="tunetoy", storage=f"sqlite:///{out / 'study.db'}")
    (trial,) = [t for t in study.get_trials() if "driver" in t.user_attrs]
    assert trial.state == optuna.trial.TrialState.FAIL
    assert trial.user_attrs["fail_reason"] == "interrupted (Ctrl-C)"
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and Path(f"/proc/{worker}").exists():
        time.sleep(0.1)
    assert not Path(f"/proc/{worker}").exists()  # the hanging worker ended with the driver


def test_ctrl_c_leaves_other_machines_trials_running(tmp_path):
    from posetsearch.tuning.study import fail_running

    url = f"sqlite:///{tmp_path / 'study.db'}"
    study = optuna.create_study(study_name="s", storage=url)
    mine, theirs = study.ask(), study.ask()
    mine.set_user_attr("driver", "me")
    theirs.set_user_attr("driver", "another machine")
    fail_running(study._storage, "s", "interrupted (Ctrl-C)", "me")
    states = {t.number: t.state for t in optuna.load_study(study_name="s", storage=url).trials}
    assert states == {
        mine.number: optuna.trial.TrialState.FAIL,
        theirs.number: optuna.trial.TrialState.RUNNING,
    }


def test_a_killed_study_resumes_to_completion(tmp_path, capsys):
    spec = write_spec(
        tmp_path,
        GRID_SPEC.replace("posetsearch.envs.toy:ToyOrderEnv", "envs_for_tests:HangingToyEnv"),
    )
    out = tmp_path / "killed"
    killed = _kill_mid_trial(spec, out)
    url = f"sqlite:///{out / 'study.db'}"
    time.sleep(3)  # past the heartbeat grace period (2 x 1 s)
    code, _, err = run_cli(["tune", spec, "--out", out, "-q"], capsys)  # HANG_MARKER unset
    assert code == 0, err
    study = optuna.load_study(study_name="tunetoy", storage=url)
    states = [t.state for t in study.get_trials()]
    assert states.count(optuna.trial.TrialState.COMPLETE) == 2, states
    assert study.trials[killed.number].state == optuna.trial.TrialState.FAIL, states  # heartbeat
    assert optuna.trial.TrialState.RUNNING not in states
    # grid mode: each k once, and the paper-style table
    done = [t for t in study.get_trials() if t.state == optuna.trial.TrialState.COMPLETE]
    assert sorted(t.params["k"] for t in done) == [1.2, 1.5]
    table = (out / "grid.md").read_text()
    assert "| k | identical | repeats | success | stage1_steps |" in table
    assert len(list(csv.DictReader((out / "grid.csv").open()))) == 2


def test_grid_points_are_shared_out_across_workers(tmp_path, capsys):
    text = (
        GRID_SPEC.replace("k: [1.2, 1.5]", "k: [1.2, 1.5, 2.0]")
        .replace("trials: 2", "trials: 3")
        .replace("max_steps: 1200", "max_steps: 400")
    )
    out = tmp_path / "grid"
    code, _, err = run_cli(
        ["tune", write_spec(tmp_path, text), "--workers", "2", "--out", out, "-q"], capsys
    )
    assert code == 0, err
    done = finished(f"sqlite:///{out / 'study.db'}")
    assert sorted(t.params["k"] for t in done) == [1.2, 1.5, 2.0]  # each point exactly once


def test_a_trial_killed_before_its_first_heartbeat_is_failed_and_retried(tmp_path, capsys):
    # Optuna never fails a RUNNING trial that has no heartbeat; one killed between its
    # creation and its first heartbeat would block the study's total for ever
    from posetsearch.spec import load_spec
    from posetsearch.tuning import directions, make_sampler, open_storage

    spec_path = write_spec(tmp_path, GRID_SPEC)
    spec = load_spec(spec_path)
    out = tmp_path / "t"
    out.mkdir()
    store, url = open_storage(spec.search, out)
    # tune's own grid sampler, so the silent trial holds a grid point as a killed one does
    study = optuna.create_study(
        study_name="tunetoy",
        storage=store,
        directions=directions(spec.search),
        sampler=make_sampler(spec, 0),
    )
    with pytest.warns(UserWarning, match="Heartbeat"):  # Optuna: heartbeats want optimize()
        silent = study.ask()  # RUNNING, and no heartbeat will ever come
    time.sleep(2.5)  # past the grace period (2 x 1 s)
    code, _, err = run_cli(["tune", spec_path, "--out", out, "-q"], capsys)
    assert code == 0, err
    trials = optuna.load_study(study_name="tunetoy", storage=url).get_trials()
    states = [t.state for t in trials]
    assert states.count(optuna.trial.TrialState.COMPLETE) == 2, states
    assert optuna.trial.TrialState.RUNNING not in states, states
    killed = trials[silent.number]
    assert killed.state == optuna.trial.TrialState.FAIL
    assert killed.user_attrs["fail_reason"] == "killed before its first heartbeat"


def test_a_worker_whose_running_trial_was_failed_by_heartbeat_goes_on(tmp_path):
    # on a loaded machine a worker can stall past the grace period: another worker fails its
    # running trial and queues the retry; the late result is refused by Optuna, and the
    # worker must go on with the study rather than end the command
    from posetsearch.spec import load_spec
    from posetsearch.tuning.storage import open_storage
    from posetsearch.tuning.workers import optimize_until_done

    out = tmp_path / "t"
    out.mkdir()
    store, _ = open_storage(load_spec(write_spec(tmp_path, TUNE_SPEC)).search, out)
    study = optuna.create_study(study_name="stalled", storage=store)
    calls = []

    def objective(trial):
        calls.append(trial.number)
        if len(calls) == 1:  # what another worker's heartbeat check does to a stalled trial
            study._storage.set_trial_state_values(
                trial._trial_id, state=optuna.trial.TrialState.FAIL
            )
        return float(trial.number)

    optimize_until_done(study, objective, n_trials=2, catch=())
    states = [t.state for t in study.get_trials()]
    assert states.count(optuna.trial.TrialState.COMPLETE) == 2, states
    assert states[0] == optuna.trial.TrialState.FAIL and len(calls) == 3


POSTGRES = pytest.param(
    "postgresql",
    marks=pytest.mark.skipif(
        not os.environ.get("POSETSEARCH_TEST_POSTGRES"),
        reason="set POSETSEARCH_TEST_POSTGRES to a PostgreSQL URL (.ci/run does)",
    ),
)


@pytest.mark.parametrize("backend", ["sqlite", POSTGRES])
def test_two_machines_on_one_study_share_the_reference_and_every_structure(tmp_path, backend):
    """Two `tune` commands (as on two machines: each its own out folder) on one storage:
    distinct process numbers and sampler seeds, one reference inferred for both, and each
    machine's best/ holds every best trial's structure, whoever ran it. On PostgreSQL the
    first machine runs two workers, each opening the server's storage itself."""
    spec = write_spec(tmp_path, TUNE_SPEC.replace("trials: 3", "trials: 4"))
    if backend == "sqlite":
        url, name = f"sqlite:///{tmp_path / 'shared.db'}", "tunetoy"
    else:  # a fresh study on the shared server
        url, name = os.environ["POSETSEARCH_TEST_POSTGRES"], f"two{os.getpid()}{time.time_ns()}"
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "posetsearch", "tune", str(spec), "--storage", url]
            + ["--study", name, "--out", str(tmp_path / machine), "-q"]
            + (["--workers", "2"] if backend == "postgresql" and machine == "a" else []),
            stderr=subprocess.PIPE,
            text=True,
        )
        for machine in ("a", "b")
    ]
    for proc in procs:
        _, err = proc.communicate(timeout=600)
        assert proc.returncode == 0, err
    done = finished(url, name)
    assert len(done) == 4
    processes = {t.user_attrs["process"] for t in done}
    seeds = {t.user_attrs["process"]: t.user_attrs["sampler_seed"] for t in done}
    assert len(set(seeds.values())) == len(seeds)  # one seed per process
    points = [(t.params["k"], t.params["agent.lr"]) for t in done]
    assert len(set(points)) == len(points)  # no two processes proposed the same point
    claims = optuna.load_study(study_name=f"{name}:reference", storage=url).get_trials()
    computed = [c for c in claims if c.state == optuna.trial.TrialState.COMPLETE]
    assert len(claims) == 2 and computed  # both asked; one inferred it, the other read it
    assert sum((tmp_path / m / "reference" / "structure.json").exists() for m in "ab") == 1
    assert processes <= {0, 1, 2, 3}
    best = optuna.load_study(study_name=name, storage=url).best_trials
    for machine in ("a", "b"):
        names = {p.name for p in (tmp_path / machine / "best").glob("trial_*.json")}
        assert names == {f"trial_{t.number}.json" for t in best}


def test_tune_workers_on_ray(tmp_path, capsys):
    spec = write_spec(tmp_path, TUNE_SPEC.replace("trials: 3", "trials: 2"))
    out = tmp_path / "ray"
    args = ["tune", spec, "--workers", "2", "--executor", "ray", "--out", out, "-q"]
    code, _, err = run_cli(args, capsys)
    assert code == 0, err
    done = finished(f"sqlite:///{out / 'study.db'}")
    assert len(done) == 2
    assert len({t.user_attrs["sampler_seed"] for t in done}) == len(
        {t.user_attrs["process"] for t in done}
    )
    assert list((out / "best").glob("trial_*.json"))
