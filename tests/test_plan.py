"""The planner resolves real MuJoCo environments into modules, bins and probe jobs."""

from __future__ import annotations

import json

import pytest
from conftest import SPECS, run_cli, write_spec

from posetsearch.planning.planner import derive_seeds, make_plan
from posetsearch.spec import load_spec

EXPECTED = {
    "hopper": ["thigh_joint", "leg_joint", "foot_joint"],
    "walker": [
        "thigh_joint",
        "leg_joint",
        "foot_joint",
        "thigh_left_joint",
        "leg_left_joint",
        "foot_left_joint",
    ],
    "halfcheetah": ["bthigh", "bshin", "bfoot", "fthigh", "fshin", "ffoot"],
}


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_plan_resolves_module_names_from_the_mujoco_model(name):
    plan = make_plan(load_spec(SPECS / f"{name}.yaml"))
    assert plan.names == EXPECTED[name]
    assert all(m.bins == 17 and m.low == -1.0 and m.high == 1.0 for m in plan.modules)
    assert plan.joint_actions == 17 ** len(EXPECTED[name])


def test_humanoid_plan_has_17_named_modules_and_the_papers_joint_action_count():
    plan = make_plan(load_spec(SPECS / "humanoid.yaml"))
    assert len(plan.modules) == 17
    assert plan.names[0] == "abdomen_y" and plan.names[-1] == "left_elbow"
    assert plan.modules[0].low == pytest.approx(-0.4)
    assert f"{float(plan.joint_actions):.3g}" == "8.27e+20"  # docs/concepts.md section 1


def test_plan_json_lists_jobs_stop_rule_and_bins_per_module(tmp_path, capsys):
    path = write_spec(tmp_path, "env: {id: Hopper-v5}\nseed: 3\nactions: {bins: {foot_joint: 5}}\n")
    code, out, _ = run_cli(["plan", path, "--json", "--set", "probe.runs=4"], capsys)
    assert code == 0
    plan = json.loads(out)
    assert [m["bins"] for m in plan["modules"]] == [17, 17, 5]
    assert plan["joint_actions"] == 17 * 17 * 5
    assert [j["seed"] for j in plan["probe"]["jobs"]] == derive_seeds(3, 4)
    assert "S = IS + 0.5 x |IS|" in plan["probe"]["stop_rule"]


def test_plan_text_and_explicit_names(tmp_path, capsys):
    path = write_spec(tmp_path, "env: {id: Hopper-v5}\nactions: {names: [hip, knee, ankle]}\n")
    code, out, _ = run_cli(["plan", path, "--set", "cluster.smooth=30"], capsys)
    assert code == 0 and "hip" in out and "ankle" in out and "joint actions" in out
    assert "a firm verdict needs 60+ episodes per run" in out  # the series check


def test_seeds_are_distinct_and_stable():
    seeds = derive_seeds(0, 5)
    assert len(set(seeds)) == 5 and seeds == derive_seeds(0, 5) and seeds != derive_seeds(1, 5)


def test_validate_all_shipped_specs(capsys):
    for spec in sorted(SPECS.glob("*.yaml")):
        code, out, err = run_cli(["validate", spec], capsys)
        assert code == 0 and out.startswith("ok:"), err


def test_validate_warns_when_the_guard_is_one_under_which_shipped_runs_hit_it(capsys):
    # the first Walker2d study: 12 of 15 u_q runs ended at the 200k guard before S
    code, _, err = run_cli(["validate", "walker", "--set", "probe.max_steps=200000"], capsys)
    assert code == 0 and "12 of 15 stage-1 runs of Walker2d-v5 (u_q)" in err
    assert "raise probe.max_steps" in err
    # under 500k the records' u_q seed 15 had a run still short of S: 500k is noted too
    code, _, err = run_cli(["validate", "walker", "--set", "probe.max_steps=500000"], capsys)
    assert code == 0 and "1 of 11 stage-1 runs of Walker2d-v5 (u_q)" in err
    # the shipped guard, a higher one, or another stop rule than the study's, is not what the
    # study measured (the runs under the 1M guard all reached S: nothing to say either)
    for override in ("probe.max_steps=600000", "probe.max_steps=1000000", "probe.stop=settled"):
        code, out, err = run_cli(["validate", "walker", "--set", override], capsys)
        assert code == 0 and out.startswith("ok:"), err
        assert "stage-1 runs of Walker2d-v5" not in err, override
    code, out, err = run_cli(["validate", "walker"], capsys)
    assert code == 0 and "stage-1 runs of Walker2d-v5" not in err, err
    # one recorded Hopper u_sigma run ended at the old 200k guard: that guard is noted, the
    # shipped one (above it) is not, for either estimator
    sigma = ["--set", "probe.estimator=sigma"]
    code, _, err = run_cli(
        ["validate", "hopper", *sigma, "--set", "probe.max_steps=200000"], capsys
    )
    assert code == 0 and "1 of 15 stage-1 runs of Hopper-v5 (u_sigma)" in err
    for name in ("hopper", "walker", "halfcheetah", "humanoid"):
        for estimator in ([], sigma):
            code, _, err = run_cli(["validate", name, *estimator], capsys)
            assert code == 0 and "stage-1 runs of" not in err, (name, estimator, err)
