"""``posetsearch infer`` end to end: the toy env's known answer, Hopper-v5, determinism."""

from __future__ import annotations

import json
import subprocess
import sys
from types import SimpleNamespace

import jsonschema
import pytest
from conftest import ROOT, TINY_HOPPER, TOY_SPEC, run_cli, run_cli_once, write_spec

from posetsearch import load_structure
from posetsearch.api import infer
from posetsearch.envs import make_env
from posetsearch.spec import EnvSpec, load_spec
from posetsearch.structure import structure_json_schema

pytestmark = pytest.mark.slow  # every test runs stage 1 on a real env


@pytest.mark.parametrize("engine", ["auto", "autograd"])  # auto: the manual update
def test_toy_inference_recovers_the_known_top_level(tmp_path, engine):
    tops = []
    # only the levels are read: no settling curve or bootstrap (other tests check those)
    quick = ["cluster.settling=0", "cluster.bootstrap=0"]
    for seed in range(5):
        overrides = [f"seed={seed}", f"agent.engine={engine}", *quick]
        spec = load_spec(write_spec(tmp_path, TOY_SPEC), overrides=overrides)
        result = infer(spec, out=tmp_path / f"toy{seed}", workers=1, quiet=True)
        assert result.runs[0].engine == ("autograd" if engine == "autograd" else "manual")
        tops.append(result.structure.levels[0])
    hits = sum(top == ("lead",) for top in tops)
    assert hits >= 4, tops


@pytest.fixture(scope="module")
def hopper(tmp_path_factory):
    """One tiny Hopper-v5 inference (two runs on two workers) that the tests below read."""
    root = tmp_path_factory.mktemp("hopper")
    spec = write_spec(root, TINY_HOPPER, "tiny.yaml")
    out = root / "a"
    args = ["infer", spec, "--out", out, "--workers", "2", "--set", "train.threads=1"]
    code, stdout, err = run_cli_once(args)
    assert code == 0, err
    data = json.loads((out / "structure.json").read_text())
    return SimpleNamespace(spec=spec, out=out, stdout=stdout, data=data, root=root)


def test_inference_writes_a_valid_structure_file_of_hoppers_joints(hopper):
    assert "inferred structure" in hopper.stdout
    jsonschema.validate(hopper.data, structure_json_schema())
    structure = load_structure(hopper.out / "structure.json", env=make_env(EnvSpec(id="Hopper-v5")))
    assert sorted(structure.names) == sorted(["thigh_joint", "leg_joint", "foot_joint"])
    assert set(hopper.data["uncertainty"]["per_module"]) == set(structure.names)
    assert hopper.data["uncertainty"]["estimator"] == "q"


def test_provenance_records_every_run_and_the_spec(hopper):
    prov = hopper.data["provenance"]
    assert prov["n"] == 2 and prov["k"] == 1.5 and len(prov["runs"]) == 2
    assert all(r["steps"] <= 600 and r["wall_seconds"] > 0 for r in prov["runs"])
    assert prov["resolved_spec"]["name"] == "tiny-hopper" and prov["posetsearch_version"]


def test_runs_the_step_guard_ended_are_reported(hopper):
    runs, stage1, stdout = hopper.data["provenance"]["runs"], hopper.data["stage1"], hopper.stdout
    for r in runs:
        assert (r["stopped_by"] == "step_guard") == (not r["reached_target"])
        assert "hit_budget" not in r
    at_guard = [r["run"] for r in runs if r["stopped_by"] == "step_guard"]
    assert ("RAN TO THE STEP GUARD" in stdout) == bool(at_guard)
    assert stage1["runs_at_step_guard"] == at_guard
    assert stage1["ended_by_stop_rule"] == 2 - len(at_guard)
    assert (stage1["warning"] is not None) == bool(at_guard) == ("WARNING:" in stdout)
    if len(at_guard) == 2:
        assert "comes from a stage 1 the stop rule never ended" in stdout


def test_the_file_carries_what_rebuilds_the_agent(hopper):
    spec, network = load_spec(hopper.spec), hopper.data["network"]
    assert network["trunk"] == spec.network.trunk
    assert network["module_hidden"] == spec.network.module_hidden
    assert network["algorithm"] == "ddqn"
    assert hopper.data["env"]["kwargs"] == spec.env.kwargs


def test_confidence_and_settling_are_recorded(hopper):
    assert hopper.data["confidence"]["resamples"] == 30 and hopper.data["confidence"]["verdict"]
    assert hopper.data["settling"][-1]["agreement"] == 1.0  # all the episodes: the answer
    series = {c["name"]: c for c in hopper.data["confidence"]["checks"]}["series"]
    shortest = min(r["episodes"] for r in hopper.data["provenance"]["runs"])
    assert f"the shortest run has {shortest} episodes" in series["detail"]
    assert series["ok"] == (shortest >= 2 * 3)  # TINY_HOPPER's cluster.smooth


def test_figures_and_every_runs_series_are_written(hopper):
    for name in ("uncertainty.png", "elbow.png", "structure.png", "confidence.png", "settling.png"):
        assert (hopper.out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for run in (0, 1):
        lines = (hopper.out / "traces" / f"run_{run}" / "series.csv").read_text().splitlines()
        assert lines[0] == "episode,step,return,thigh_joint,leg_joint,foot_joint"
        assert len(lines) > 3


def test_reclustering_without_confidence_or_settling_removes_their_old_figures(
    hopper, tmp_path, capsys
):
    import shutil

    out = tmp_path / "again"
    shutil.copytree(hopper.out, out)
    sets = ["--set", "cluster.bootstrap=0", "--set", "cluster.settling=0"]
    code, stdout, err = run_cli(["infer", hopper.spec, "--out", out, "--resume", *sets], capsys)
    assert code == 0, err
    assert not (out / "confidence.png").exists() and not (out / "settling.png").exists()
    files = next(line for line in stdout.splitlines() if "files in" in line)
    assert "confidence.png" not in files and "settling.png" not in files
    assert "structure.json" in files and "uncertainty.png" in files


def test_the_same_seed_gives_the_same_series_and_levels_in_process(hopper):
    again = hopper.root / "b"
    code, _, err = run_cli_once(
        ["infer", hopper.spec, "--out", again, "--workers", "1", "--set", "train.threads=1", "-q"]
    )
    assert code == 0, err
    assert json.loads((again / "structure.json").read_text())["levels"] == hopper.data["levels"]
    series = "traces/run_1/series.csv"
    assert (again / series).read_text() == (hopper.out / series).read_text()


def test_sigma_estimator_runs_noisy_ddqn(tmp_path, capsys, tiny_hopper):
    out = tmp_path / "s"
    code, _, err = run_cli(
        [
            "infer",
            tiny_hopper,
            "--out",
            out,
            "--workers",
            "1",
            "-q",
            "--set",
            "probe.estimator=sigma",
            "--set",
            "probe.runs=1",
        ],
        capsys,
    )
    assert code == 0, err
    data = json.loads((out / "structure.json").read_text())
    assert data["uncertainty"]["estimator"] == "sigma"
    assert data["provenance"]["resolved_spec"]["agent"]["algorithm"] == "noisy-ddqn"
    assert all(v > 0 for v in data["uncertainty"]["per_module"].values())
    # the authors' orientation: the highest sigma spread on top
    assert data["clustering"]["order"] == "highest u on top"
    per_level = data["uncertainty"]["per_level"]
    assert per_level == sorted(per_level, reverse=True)


def test_portable_example_trains_from_the_file_alone(tmp_path):
    from posetsearch.envs import resolve_modules
    from posetsearch.spec import ActionsSpec
    from posetsearch.structure import build_file, from_levels, independent

    modules = resolve_modules(make_env(EnvSpec(id="Hopper-v5")), ActionsSpec(bins=7))
    network = {"algorithm": "ddqn", "trunk": [32, 16], "module_hidden": [8]}
    cases = [
        (from_levels([["foot_joint"], ["thigh_joint", "leg_joint"]]), "one shared trunk"),
        (independent([m.name for m in modules]), "one trunk per module"),
    ]
    for s, trunks in cases:
        path = tmp_path / "s.json"
        data = build_file(s, "Hopper-v5", modules, network=network).model_dump(mode="json")
        path.write_text(json.dumps(data))
        proc = subprocess.run(
            [
                sys.executable,
                str(ROOT / "examples" / "train_from_structure.py"),
                str(path),
                "--steps",
                "700",
            ],
            capture_output=True,
            text=True,
            timeout=300,
            check=False,
        )
        assert proc.returncode == 0, proc.stderr
        assert f"levels {[list(level) for level in s.levels]}" in proc.stdout
        assert f"network: trunk [32, 16], module hidden [8], {trunks}" in proc.stdout
    source = (ROOT / "examples" / "train_from_structure.py").read_text()
    assert "import posetsearch" not in source and "from posetsearch" not in source


def test_resume_of_a_finished_inference_clusters_it_again_with_new_options(tmp_path):
    spec = load_spec(write_spec(tmp_path, TOY_SPEC))
    out = tmp_path / "toy"
    first = infer(spec, out=out, workers=1, quiet=True)
    series = (out / "traces/run_0/series.csv").read_text()
    again = load_spec(
        write_spec(tmp_path, TOY_SPEC),
        overrides=["cluster.align=truncate", "cluster.elbow=explained"],
    )
    second = infer(again, out=out, workers=1, quiet=True, resume=True)
    data = json.loads((out / "structure.json").read_text())
    assert data["clustering"]["align"] == "truncate" and data["clustering"]["elbow"] == "explained"
    assert (out / "traces/run_0/series.csv").read_text() == series  # stage 1 not repeated
    assert [r.steps for r in second.runs] == [r.steps for r in first.runs]
    # a change stage 1 depends on is still refused
    other = load_spec(write_spec(tmp_path, TOY_SPEC), overrides=["agent.lr=0.01"])
    with pytest.raises(Exception, match="agent"):
        infer(other, out=out, workers=1, quiet=True, resume=True)


def test_resume_orders_a_finished_sigma_inference_the_other_way(tmp_path, capsys, tiny_hopper):
    """probe.sigma_orientation is read only when the levels are ordered: a finished u_sigma
    inference takes the other orientation on --resume, without a new stage 1."""
    out = tmp_path / "s"
    args = ["infer", tiny_hopper, "--out", out, "--workers", "1", "-q"]
    args += ["--set", "probe.estimator=sigma", "--set", "cluster.min_spread=0"]
    code, _, err = run_cli(args, capsys)
    assert code == 0, err
    first = json.loads((out / "structure.json").read_text())
    series = (out / "traces/run_0/series.csv").read_text()
    flipped = [*args, "--resume", "--set", "probe.sigma_orientation=lowest-on-top"]
    code, _, err = run_cli(flipped, capsys)
    assert code == 0, err
    second = json.loads((out / "structure.json").read_text())
    assert (out / "traces/run_0/series.csv").read_text() == series  # stage 1 not repeated
    assert second["clustering"]["order"] == "lowest u on top"
    assert len(first["levels"]) > 1  # (this seed's series split; one level cannot flip)
    assert second["levels"] == first["levels"][::-1]  # the same clusters, the other way up


def test_resume_with_more_runs_keeps_the_finished_ones_and_equals_a_fresh_inference(
    tmp_path, capsys, tiny_hopper
):
    """probe.runs may grow on --resume: the runs made are the first runs of the larger
    inference (each run's seed depends on the spec's seed and its index alone), so only
    the new runs are made, and the result is what the larger inference gives from scratch."""
    grown, fresh = tmp_path / "grown", tmp_path / "fresh"
    base = ["infer", tiny_hopper, "--workers", "1", "-q"]  # the spec's probe.runs is 2
    code, _, err = run_cli([*base, "--out", grown, "--set", "probe.runs=1"], capsys)
    assert code == 0, err
    made = (grown / "traces/run_0/series.csv").read_text()
    code, _, err = run_cli([*base, "--out", grown, "--resume"], capsys)
    assert code == 0, err
    assert (grown / "traces/run_0/series.csv").read_text() == made
    data = json.loads((grown / "structure.json").read_text())
    assert data["stage1"]["runs"] == 2
    assert load_spec(grown / "spec.resolved.yaml").probe.runs == 2  # a later resume sees 2
    code, _, err = run_cli([*base, "--out", fresh], capsys)
    assert code == 0, err
    for r in (0, 1):
        name = f"traces/run_{r}/series.csv"
        assert (grown / name).read_text() == (fresh / name).read_text()
    assert json.loads((fresh / "structure.json").read_text())["levels"] == data["levels"]
    # fewer runs than the folder holds is refused, naming the field
    code, _, err = run_cli([*base, "--out", grown, "--resume", "--set", "probe.runs=1"], capsys)
    assert code == 2 and "probe.runs" in err and "only grow" in err


def test_resume_may_raise_the_step_guard_only_while_no_run_ended_at_it(
    tmp_path, capsys, tiny_hopper
):
    """The guard only ends a run: runs that ended by their stop rule are the same runs
    under a larger guard, so a resume may raise it (and grow the runs); a run that ended at
    the guard would have gone on, so raising it there is refused and the folder kept."""
    by_rule, at_guard = tmp_path / "by_rule", tmp_path / "at_guard"
    base = ["infer", tiny_hopper, "--workers", "1", "-q", "--set", "cluster.bootstrap=0"]
    episodes = [*base, "--set", "probe.stop=episodes", "--set", "probe.episodes=8"]
    code, _, err = run_cli([*episodes, "--out", by_rule, "--set", "probe.runs=1"], capsys)
    assert code == 0, err
    summary = json.loads((by_rule / "traces/run_0/summary.json").read_text())
    # ended by its 8 episodes, under the 600-step guard
    assert summary["stopped_by"] != "step_guard"
    made = (by_rule / "traces/run_0/series.csv").read_text()
    raised = ["--set", "probe.max_steps=900"]
    code, _, err = run_cli([*episodes, "--out", by_rule, "--resume", *raised], capsys)
    assert code == 0, err
    assert (by_rule / "traces/run_0/series.csv").read_text() == made
    saved = load_spec(by_rule / "spec.resolved.yaml").probe
    assert (saved.runs, saved.max_steps) == (2, 900)
    # a lower guard than the folder's is refused
    code, _, err = run_cli([*episodes, "--out", by_rule, "--resume"], capsys)
    assert code == 2 and "probe.max_steps" in err and "only grow" in err

    short = [*base, "--set", "probe.runs=1", "--set", "probe.max_steps=150"]
    code, _, err = run_cli([*short, "--out", at_guard], capsys)
    assert code == 0, err
    ended = json.loads((at_guard / "traces/run_0/summary.json").read_text())["stopped_by"]
    assert ended == "step_guard"
    before = (at_guard / "spec.resolved.yaml").read_text()
    code, _, err = run_cli([*short, "--out", at_guard, "--resume", *raised], capsys)
    assert code == 2 and "run_0 ended at the step guard" in err and "Traceback" not in err
    assert (at_guard / "spec.resolved.yaml").read_text() == before


def test_validate_notes_a_warm_up_that_may_not_fit_the_step_guard(tmp_path, capsys):
    path = write_spec(tmp_path, "env: {id: Hopper-v5}\nprobe: {warmup_episodes: 350}\n")
    code, _, err = run_cli(["validate", path, "--set", "probe.max_steps=200000"], capsys)
    assert code == 0 and "note: probe.warmup_episodes (350) fits probe.max_steps" in err
    code, _, err = run_cli(["validate", path], capsys)
    assert code == 0 and "note:" not in err  # 350 x 1000 fits the default 1,000,000


def test_a_fixed_episode_count_ends_every_run_there(tmp_path):
    spec = load_spec(
        write_spec(tmp_path, TOY_SPEC),
        overrides=[
            "probe.stop=episodes",
            "probe.episodes=30",
            "cluster.bootstrap=0",
            "cluster.settling=0",
        ],
    )
    result = infer(spec, out=tmp_path / "e", workers=1, quiet=True)
    assert [r.episodes for r in result.runs] == [30, 30]
    assert all(r.stopped_by == "episodes" for r in result.runs)
    assert result.file.stage1.runs_at_step_guard == []
