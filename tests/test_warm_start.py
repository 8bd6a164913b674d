"""Stage 2 from stage 1: a structured network that starts as a kept stage-1 run's function,
with its replay and schedule, and the refusals when the run does not fit."""

from __future__ import annotations

import json

import pytest
import torch
from conftest import branching_net, run_cli, run_cli_once, write_spec

from posetsearch.errors import RunFolderError
from posetsearch.training.warm_start import structured_weights

BINS = [5, 7, 5, 6]


@pytest.mark.parametrize(
    "levels",
    [[[2], [0, 1, 3]], [[3, 1], [0], [2]], [[0], [1], [2], [3]], [[0, 1, 2, 3]]],
    ids=["two", "three", "sequential", "parallel"],
)
@pytest.mark.parametrize(
    "options",
    [{}, {"noisy": True}, {"dueling": True}, {"layer_norm": True, "module_hidden": (8, 6)}],
    ids=["plain", "noisy", "dueling", "norm-deep"],
)
def test_the_structured_network_starts_as_the_parallel_ones_function(levels, options):
    torch.manual_seed(0)
    options = {"trunk": (16, 12), "module_hidden": (8,), **options}
    parallel = branching_net(9, BINS, [[0, 1, 2, 3]], **options)
    torch.manual_seed(1)  # another initialisation: the copy, not chance, makes them agree
    structured = branching_net(9, BINS, levels, **options)
    structured.load_state_dict(structured_weights(parallel.state_dict(), structured))
    parallel.eval()
    structured.eval()
    obs = torch.randn(32, 9)
    with torch.no_grad():
        torch.testing.assert_close(structured(obs), parallel(obs), rtol=1e-5, atol=1e-6)
        # ... and the rows that read the parents are what differs: change one, it differs
        if structured.reads:
            structured.reads[0].weight.add_(0.5)
            assert not torch.allclose(structured(obs), parallel(obs))


def test_a_network_of_other_sizes_is_refused_by_name():
    parallel = branching_net(9, BINS, [[0, 1, 2, 3]], trunk=(16, 12), module_hidden=(8,))
    wider = branching_net(9, BINS, [[0], [1, 2, 3]], trunk=(16, 14), module_hidden=(8,))
    with pytest.raises(RunFolderError, match="trunk.1.weight.*network"):
        structured_weights(parallel.state_dict(), wider)


KEPT = """
name: kept
env: {id: posetsearch.envs.toy:ToyOrderEnv}
actions: {bins: 11}
network: {trunk: [32], module_hidden: [16]}
agent: {lr: 1.0e-3, learning_starts: 300, buffer_size: 20_000, target_update: 250,
        epsilon: {decay_steps: 2000}}
train: {steps: 600, eval_every: 10, eval_games: 2}
probe: {runs: 2, warmup_episodes: 15, score_window: 10, max_steps: 1200, stop: episodes,
        episodes: 30}
cluster: {smooth: 5, length: 20, max_clusters: 3, bootstrap: 0, settling: 0}
"""


@pytest.fixture(scope="module")
def kept(tmp_path_factory):
    """An inference whose runs kept their weights and replay (``--keep-checkpoints``)."""
    root = tmp_path_factory.mktemp("kept")
    spec = write_spec(root, KEPT, "kept.yaml")
    out = root / "infer"
    args = ["infer", spec, "--out", out, "--workers", "1", "-q", "--keep-checkpoints"]
    code, _, err = run_cli_once(args)
    assert code == 0, err
    return spec, out


@pytest.mark.slow
def test_infer_keeps_each_runs_final_state_when_asked(kept):
    _, out = kept
    for run in (0, 1):
        final = out / "traces" / f"run_{run}" / "final.pt"
        state = torch.load(final, weights_only=True)
        summary = json.loads((out / "traces" / f"run_{run}" / "summary.json").read_text())
        assert state["step"] == summary["steps"] and state["episode"] == summary["episodes"]
        assert int(state["replay"]["starts"].sum()) == summary["steps"]  # every transition kept
        assert not (out / "traces" / f"run_{run}" / "checkpoint.pt").exists()


@pytest.mark.slow
def test_a_trainer_started_from_stage1_has_its_function_replay_and_schedule(kept):
    from posetsearch.agent.trainer import Trainer, build_network
    from posetsearch.planning.planner import make_plan
    from posetsearch.planning.trainer_plan import plan_trainer
    from posetsearch.spec import load_spec
    from posetsearch.structure import load_structure
    from posetsearch.training.warm_start import read_stage1_start, start_from_stage1

    spec_path, out = kept
    spec = load_spec(spec_path)
    plan = make_plan(spec)
    structure = load_structure(out / "structure.json", plan.modules)
    start = read_stage1_start(out / "traces" / "run_1", plan.modules, spec.agent.algorithm)
    trainer = Trainer(plan_trainer(spec, plan.modules, structure, seed=5, threads=1))
    start_from_stage1(trainer, start)
    from posetsearch.structure import parallel

    stage1 = build_network(spec.network, "ddqn", plan.modules, parallel(plan.names), plan.obs_dim)
    stage1.load_state_dict(start.online)
    obs = torch.randn(16, plan.obs_dim)
    trainer.net.eval()
    with torch.no_grad():
        torch.testing.assert_close(trainer.net(obs), stage1.eval()(obs), rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(trainer.learner.target(obs), stage1(obs), rtol=1e-5, atol=1e-6)
    assert len(trainer.buffer) == start.steps and trainer.schedule_offset == start.steps
    assert not trainer.warming_up  # its warm-up was stage 1's


@pytest.mark.slow
def test_train_from_stage1_records_where_it_started(kept, tmp_path, capsys):
    spec, out = kept
    run = out / "traces" / "run_0"
    args = ["train", spec, "--structure", out / "structure.json", "--from-stage1", run]
    code, _, err = run_cli([*args, "--out", tmp_path / "t", "-q"], capsys)
    assert code == 0, err
    summary = json.loads((tmp_path / "t" / "summary.json").read_text())
    stage1 = json.loads((run / "summary.json").read_text())
    assert summary["started_from"]["steps"] == stage1["steps"] and summary["steps"] == 600
    assert summary["started_from"]["stage1_run"].endswith("run_0")


@pytest.mark.slow
@pytest.mark.parametrize(
    "case",
    ["no-final", "other-env", "other-trunk", "independent"],
)
def test_from_stage1_that_does_not_fit_is_refused(kept, tmp_path, capsys, case):
    spec, out = kept
    run, structure, sets = out / "traces" / "run_0", str(out / "structure.json"), []
    words = ["--from-stage1"]
    if case == "no-final":
        run = tmp_path  # a folder with nothing kept
        words += ["final.pt", "--keep-checkpoints"]
    elif case == "other-env":
        spec = write_spec(tmp_path, "env: {id: Hopper-v5}\n", "hopper.yaml")
        structure = "parallel"
        words += ["modules"]
    elif case == "other-trunk":
        sets = ["--set", "network.trunk=[48]"]
        words += ["network"]
    else:
        structure = "independent"
        words += ["independent"]
    args = ["train", spec, "--structure", structure, "--from-stage1", run, *sets]
    code, stdout, err = run_cli([*args, "--out", tmp_path / "t", "-q"], capsys)
    assert code == 2, (stdout, err)
    assert all(w in err for w in words), err
    assert "Traceback" not in err
    assert not (tmp_path / "t" / "summary.json").exists()


@pytest.mark.slow
def test_compare_trains_a_structure_from_stage1_beside_the_same_from_scratch(
    kept, tmp_path, capsys
):
    spec, out = kept
    args = ["compare", spec, "--structures", "inferred,inferred+stage1", "--seeds", "2"]
    args += ["--steps", "400", "--from-stage1", out, "--out", tmp_path / "c", "--workers", "1"]
    code, _, err = run_cli([*args, "-q"], capsys)
    assert code == 0, err
    inferred = json.loads((out / "structure.json").read_text())["levels"]
    for seed_dir in sorted((tmp_path / "c" / "runs" / "inferred+stage1").iterdir()):
        warm = json.loads((seed_dir / "summary.json").read_text())
        cold = json.loads(
            (tmp_path / "c" / "runs" / "inferred" / seed_dir.name / "summary.json").read_text()
        )
        assert warm["structure"]["levels"] == cold["structure"]["levels"] == inferred
        assert warm["started_from"] is not None and cold.get("started_from") is None
    runs = {
        json.loads((d / "summary.json").read_text())["started_from"]["run"]
        for d in (tmp_path / "c" / "runs" / "inferred+stage1").iterdir()
    }
    assert runs == {0, 1}  # seed k from run k mod 2
    assert "| inferred+stage1 |" in (tmp_path / "c" / "report.md").read_text()


@pytest.mark.slow
def test_compare_from_an_inference_that_kept_nothing_is_refused(tmp_path, capsys):
    spec = write_spec(tmp_path, KEPT, "kept.yaml")
    args = ["compare", spec, "--structures", "parallel+stage1", "--from-stage1", tmp_path]
    code, _, err = run_cli([*args, "--out", tmp_path / "c", "-q"], capsys)
    assert code == 2 and "--from-stage1" in err and "--keep-checkpoints" in err, err
    assert not (tmp_path / "c").exists()
