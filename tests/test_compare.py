"""``posetsearch compare``: the report's table, the figure, no repeated runs; the sailing env."""

from __future__ import annotations

import csv
import json
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import TINY_HOPPER, load_benchmark, run_cli, run_cli_once, write_spec

from posetsearch.envs.sailing import SailingEnv

pytestmark = pytest.mark.slow  # every test trains structures on a real env


@pytest.fixture(scope="module")
def compared(tmp_path_factory):
    """One comparison (parallel and sequential, two seeds, 300 steps) the tests below read."""
    root = tmp_path_factory.mktemp("compare")
    out = root / "cmp"
    args = ["compare", write_spec(root, TINY_HOPPER, "tiny.yaml"), "--structures"]
    args += ["parallel,sequential", "--seeds", "2", "--steps", "300", "--out", out]
    args += ["--workers", "1", "-q"]
    code, stdout, err = run_cli_once(args)
    assert code == 0, err
    rows = list(csv.DictReader((out / "table.csv").open()))
    return SimpleNamespace(out=out, args=args, rows=rows)


def test_compare_tables_every_structure_over_its_seeds(compared):
    assert [r["structure"] for r in compared.rows] == ["parallel", "sequential"]
    for r in compared.rows:
        assert int(r["seeds"]) == 2 and np.isfinite(float(r["max_mean_eval_return"]))
        assert float(r["max_mean_eval_return"]) >= float(r["final_mean_eval_return"]) - 1e-9


def test_the_tables_figure_is_the_best_mean_over_seeds(compared):
    # the paper's Table 2: the max over the episode counts every seed was evaluated at (the
    # evaluations every eval_every episodes; each run's final one is left out) of the mean
    runs = sorted((compared.out / "runs" / "parallel").glob("seed_*/summary.json"))
    evals = [json.loads(p.read_text())["evaluations"] for p in runs]
    assert all(e[-1]["final"] and not any(x["final"] for x in e[:-1]) for e in evals)
    by_episode = [{x["episode"]: x["return"] for x in e[:-1]} for e in evals]
    common = sorted(set(by_episode[0]) & set(by_episode[1]))
    best = np.array([[b[k] for k in common] for b in by_episode]).mean(0).max()
    assert float(compared.rows[0]["max_mean_eval_return"]) == pytest.approx(best)
    assert int(compared.rows[0]["max_at_episode"]) in common


def test_compare_writes_its_report_and_curves(compared):
    report = (compared.out / "report.md").read_text()
    assert "| parallel |" in report and "| sequential |" in report and "curves.png" in report
    assert (compared.out / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (compared.out / "curves.png").stat().st_size > 10_000


def test_the_report_gives_intervals_and_the_paired_difference_to_parallel(compared):
    from posetsearch.running.summaries import TrainSummary
    from posetsearch.training.comparison import differences

    for r in compared.rows:  # every figure sits inside its own interval
        for mean, lo, hi in (
            ("max_mean_eval_return", "max_mean_low", "max_mean_high"),
            ("final_mean_eval_return", "final_low", "final_high"),
            ("auc_mean", "auc_low", "auc_high"),
        ):
            assert float(r[lo]) <= float(r[mean]) + 1e-9 <= float(r[hi]) + 2e-9
    (diff,) = list(csv.DictReader((compared.out / "differences.csv").open()))
    assert diff["structure"] == "sequential" and diff["reference"] == "parallel"
    summaries = {}
    for path in compared.out.glob("runs/*/seed_*/summary.json"):
        key = (path.parent.parent.name, int(path.parent.name.removeprefix("seed_")))
        summaries[key] = TrainSummary.read(path)
    by_seed = {seed: s for (lab, seed), s in summaries.items()}
    seeds = sorted(by_seed)
    gaps = [
        summaries[("sequential", s)].best_eval_return - summaries[("parallel", s)].best_eval_return
        for s in seeds
    ]
    assert float(diff["best_diff"]) == pytest.approx(np.mean(gaps))  # paired by seed
    assert 0.0 < float(diff["best_p"]) <= 1.0
    assert differences(["parallel", "sequential"], summaries)[0]["seeds"] == 2
    report = (compared.out / "report.md").read_text()
    assert "Against parallel, paired by seed" in report and "| sequential | 2 |" in report


def test_figure8_renders_its_tables_and_figure_from_a_compare_folder(compared, tmp_path):
    figure8 = load_benchmark("reproduce_figure8")
    assert figure8.main(["--render", "--out", str(compared.out.parent)]) == 0
    text = (compared.out.parent / "figure8.md").read_text()
    assert "## Hopper-v5" in text and "| parallel | 2 |" in text and "sequential" in text
    rows = list(csv.DictReader((compared.out.parent / "figure8.csv").open()))
    assert {r["structure"] for r in rows} == {"parallel", "sequential"}
    assert (compared.out.parent / "figure8.png").read_bytes()[:4] == b"\x89PNG"
    # an interval needs two seeds: refused before anything is written
    assert figure8.main(["--seeds", "1", "--out", str(tmp_path / "f8")]) == 2
    assert not (tmp_path / "f8").exists()


@pytest.mark.parametrize(
    "tamper", ["parallel-under-sequential", "nan-evaluation", "another-budget", "another-lr"]
)
def test_figure8_refuses_a_record_that_is_not_what_its_folder_says(
    tamper, compared, tmp_path, capsys
):
    import shutil

    figure8 = load_benchmark("reproduce_figure8")
    study = tmp_path / "study"
    shutil.copytree(compared.out, study / "cmp")
    runs = study / "cmp" / "runs"
    seed = sorted(p.name for p in (runs / "parallel").iterdir())[0]
    target = runs / "sequential" / seed / "summary.json"
    if tamper == "parallel-under-sequential":
        shutil.copyfile(runs / "parallel" / seed / "summary.json", target)
        words = ["structure 'parallel'", "its folder says 'sequential'"]
    elif tamper == "another-budget":  # a run of another --steps beside the study's
        data = json.loads(target.read_text())
        data["steps"] += 400
        target.write_text(json.dumps(data))
        words = ["trained otherwise than parallel seed", f"steps {data['steps']}"]
    elif tamper == "another-lr":
        data = json.loads(target.read_text())
        data["spec"]["agent"]["lr"] = 0.5
        target.write_text(json.dumps(data))
        words = ["trained otherwise than parallel seed", "agent.lr 0.5"]
    else:
        data = json.loads(target.read_text())
        data["evaluations"][0]["return"] = float("nan")
        target.write_text(json.dumps(data))
        words = ["not a finite number"]
    (study / "figure8.png").write_bytes(b"old figure")
    assert figure8.main(["--render", "--out", str(study)]) == 2
    err = capsys.readouterr().err
    assert all(w in err for w in words) and "summary.json" in err, err
    assert (study / "figure8.png").read_bytes() == b"old figure"
    assert not (study / "figure8.md").exists()


def test_compare_run_again_reuses_every_finished_run(compared):
    stamps = {p: p.stat().st_mtime_ns for p in compared.out.glob("runs/*/*/summary.json")}
    assert len(stamps) == 4
    code, stdout, err = run_cli_once(compared.args)
    assert code == 0 and "0 runs trained, 4 reused" in stdout, err
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps  # nothing was repeated


def test_compare_rejects_unknown_structures(tmp_path, capsys, tiny_hopper):
    code, _, err = run_cli(
        ["compare", tiny_hopper, "--structures", "parallel,zigzag", "--out", tmp_path / "c", "-q"],
        capsys,
    )
    assert code == 2 and "zigzag" in err and "--structures" in err


def test_sailing_env_rewards_follow_the_papers_description():
    env = SailingEnv()
    env.reset(seed=0)
    rewards = []
    for _ in range(400):
        _, r, term, trunc, info = env.step(env.action_space.sample())
        rewards.append(r)
        if term or trunc:
            break
    rewards = np.array(rewards)
    assert rewards.max() <= 1.01 and rewards.min() >= -0.02
    assert info["collisions"] >= 0
    env.reset(seed=1)
    env.obstacles[:] = -1000.0  # out of the way
    env.pos = env.goal - np.array([env.goal_radius * 3, 0.0])
    env.heading, env.wind_dir = 0.0, 0.0  # wind from behind, boat pointing at the goal
    for _ in range(30):  # sail at 45 degrees, full opening, rudder straight
        _, r, term, trunc, _ = env.step(np.array([0.5, 0.0, 1.0]))
        if term or trunc:
            break
    assert term and r > 0.99  # reaching the destination pays 1.0 and ends the episode


def test_infer_runs_on_the_sailing_env(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the game ships in the package: no checkout needed
    spec = write_spec(
        tmp_path,
        """
    name: sail
    env: {id: "posetsearch.envs.sailing:SailingEnv", kwargs: {max_steps: 60}}
    actions: {bins: 25}
    network: {trunk: [32], module_hidden: [16]}
    agent: {learning_starts: 100, buffer_size: 5000}
    probe: {runs: 2, warmup_episodes: 5, score_window: 5, max_steps: 800}
    cluster: {smooth: 3, length: 20, bootstrap: 5}
    """,
    )
    code, stdout, err = run_cli(
        ["infer", spec, "--out", tmp_path / "o", "--workers", "1", "-q"], capsys
    )
    assert code == 0, err
    data = json.loads((tmp_path / "o" / "structure.json").read_text())
    assert sorted(n for level in data["levels"] for n in level) == [
        "rudder",
        "sail_opening",
        "sail_rotation",
    ]
    assert all(m["bins"] == 25 for m in data["modules"])


def test_tianshou_adapter_builds_from_a_structure_file(tmp_path):
    import torch

    from examples.tianshou_adapter import StructuredBranchingNet
    from posetsearch.envs import make_env, resolve_modules
    from posetsearch.spec import ActionsSpec, EnvSpec
    from posetsearch.structure import build_file, from_levels

    modules = resolve_modules(make_env(EnvSpec(id="Hopper-v5")), ActionsSpec(bins=9))
    s = from_levels([["foot_joint"], ["thigh_joint", "leg_joint"]])
    path = tmp_path / "s.json"
    path.write_text(json.dumps(build_file(s, "Hopper-v5", modules).model_dump(mode="json")))
    net = StructuredBranchingNet.from_file(path, obs_dim=11)
    q, state = net(torch.zeros(4, 11))
    assert q.shape == (4, 3, 9) and state is None
    assert net.num_branches == 3 and net.action_per_branch == 9
    assert net.parents["thigh_joint"] == ["foot_joint"] and net.parents["foot_joint"] == []


def test_tianshou_trains_with_the_adapter(tmp_path):
    """The adapter is a working consumer: Tianshou's own BDQN trains with it (a few hundred
    steps), with the sizes the file's network section gives."""
    import torch

    from examples.tianshou_adapter import train
    from posetsearch.envs import make_env, resolve_modules
    from posetsearch.spec import ActionsSpec, EnvSpec
    from posetsearch.structure import build_file, from_levels

    modules = resolve_modules(make_env(EnvSpec(id="Hopper-v5")), ActionsSpec(bins=5))
    s = from_levels([["foot_joint"], ["thigh_joint", "leg_joint"]])
    network = {"algorithm": "ddqn", "trunk": [32], "module_hidden": [16]}
    path = tmp_path / "s.json"
    data = build_file(s, "Hopper-v5", modules, network=network).model_dump(mode="json")
    path.write_text(json.dumps(data))
    out = train(path, steps=600, seed=3)
    net = out["net"]
    assert net.trunk[0].out_features == 32 and net.heads["foot_joint"][0].out_features == 16
    # thigh reads foot's softmax: its first layer sees the trunk output and 5 bins
    assert net.heads["thigh_joint"][0].in_features == 32 + 5
    assert len(out["losses"]) >= 20 and all(torch.isfinite(torch.tensor(out["losses"])))
    assert out["test_return"] > 0  # Hopper's healthy reward: greedy episodes ran


def test_the_ddpg_baseline_is_recorded_like_our_runs(tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    spec = write_spec(tmp_path, TINY_HOPPER, "tiny.yaml")
    out = tmp_path / "cmp"
    args = ["compare", spec, "--structures", "ddpg", "--seeds", "2", "--steps", "300"]
    code, _, err = run_cli([*args, "--out", out, "--workers", "1", "-q"], capsys)
    assert code == 0, err
    runs = sorted((out / "runs" / "ddpg").glob("seed_*"))
    assert len(runs) == 2
    for run in runs:
        summary = json.loads((run / "summary.json").read_text())
        assert summary["steps"] == 300 and summary["structure"]["label"] == "ddpg"
        assert summary["evaluations"] and summary["best_eval_return"] is not None
        rows = list(csv.DictReader((run / "curve.csv").open()))
        assert rows and int(rows[-1]["step"]) <= 300
    assert "ddpg" in (out / "report.md").read_text()


def test_compare_starts_from_an_inference_already_in_its_infer_folder(tmp_path, capsys):
    """A study that runs (or restores) its inference first: the comparison folder holds only
    ``infer/``; compare takes that structure and does not infer again."""
    spec = write_spec(tmp_path, TINY_HOPPER, "tiny.yaml")
    out = tmp_path / "cmp"
    code, _, err = run_cli(["infer", spec, "--out", out / "infer", "--workers", "1", "-q"], capsys)
    assert code == 0, err
    made = (out / "infer" / "structure.json").stat().st_mtime_ns
    args = ["compare", spec, "--structures", "inferred,parallel", "--seeds", "1"]
    code, _, err = run_cli([*args, "--steps", "300", "--out", out, "--workers", "1", "-q"], capsys)
    assert code == 0, err
    assert (out / "infer" / "structure.json").stat().st_mtime_ns == made
    assert len(list(out.glob("runs/inferred/seed_*/summary.json"))) == 1
    other = tmp_path / "other"
    (other / "infer").mkdir(parents=True)  # an infer/ that holds no inference
    code, _, err = run_cli([*args, "--steps", "300", "--out", other, "-q"], capsys)
    assert code == 2 and "holds no posetsearch run" in err
    # an inference made from another seed (or settings) is not this comparison's "inferred"
    import shutil

    shutil.copytree(out / "infer", tmp_path / "reseeded" / "infer")
    reseeded = [*args, "--steps", "300", "--out", tmp_path / "reseeded", "--set", "seed=7"]
    code, _, err = run_cli([*reseeded, "-q"], capsys)
    assert code == 2 and "seed: 0 there, 7 now" in err, err
    assert not (tmp_path / "reseeded" / "runs").exists()


def test_figure8_continues_on_a_new_machine_from_its_records(tmp_path):
    """The records folder alone (a fresh clone): finished runs are read back, not trained
    again, and a record that holds only the inference trains without inferring again."""
    import shutil

    figure8 = load_benchmark("reproduce_figure8")
    spec = write_spec(tmp_path, TINY_HOPPER, "tiny.yaml")
    records = tmp_path / "records"
    study = ["--spec", str(spec), "--steps", "300", "--seeds", "2", "--workers", "1", "-q"]
    study += ["--structures", "inferred,parallel", "--out", str(records)]
    assert figure8.main([*study, "--work", str(tmp_path / "first")]) == 0
    kept = records / "tiny-hopper"
    summaries = sorted(kept.glob("seeds/*/seed_*/summary.json"))
    assert len(summaries) == 4 and (kept / "infer" / "traces" / "run_0" / "series.csv").exists()
    before = {p: p.read_bytes() for p in summaries}
    # the recorded header is the latest seed's compare: two seeds, and the command said so
    header = json.loads((kept / "provenance.json").read_text())
    assert header["seeds"] == 2 and header["steps"] == 300
    assert header["command"][header["command"].index("--seeds") + 1] == "2"

    assert figure8.main([*study, "--work", str(tmp_path / "second")]) == 0
    second = tmp_path / "second" / "tiny-hopper"
    assert {p: p.read_bytes() for p in summaries} == before
    for p in summaries:  # restored from the records, not trained again
        label, seed = p.parent.parent.name, p.parent.name
        assert (second / "runs" / label / seed / "summary.json").read_bytes() == before[p]
    assert not list(second.glob("runs/*/seed_*/resume.pt"))

    only_infer = tmp_path / "only-infer"
    shutil.copytree(kept / "infer", only_infer / "tiny-hopper" / "infer")
    structure = (only_infer / "tiny-hopper" / "infer" / "structure.json").read_bytes()
    only = [*study[:-1], str(only_infer), "--work", str(tmp_path / "third")]
    assert figure8.main(only) == 0
    third = tmp_path / "third" / "tiny-hopper"
    assert (third / "infer" / "structure.json").read_bytes() == structure  # not inferred again
    assert len(list(third.glob("runs/*/seed_*/summary.json"))) == 4


def test_compare_again_with_another_budget_is_refused_and_writes_nothing(compared, capsys):
    before = {p: p.read_bytes() for p in compared.out.rglob("*") if p.is_file()}
    args = [str(a) for a in compared.args]
    args[args.index("--steps") + 1] = "450"  # the runs there were trained for 300
    code, _, err = run_cli(args, capsys)
    assert code == 2, err
    assert "steps: 300 there, 450 now" in err and "--out" in err and "Traceback" not in err
    after = {p: p.read_bytes() for p in compared.out.rglob("*") if p.is_file()}
    assert after == before  # not the report, not the provenance: nothing rewritten
