"""``posetsearch train`` with every kind of structure on Hopper-v5, tiny budgets."""

from __future__ import annotations

import csv
import json

import pytest
import torch
from conftest import TINY_HOPPER, run_cli, run_cli_once, write_spec

from posetsearch.envs import make_env, resolve_modules
from posetsearch.spec import ActionsSpec, EnvSpec
from posetsearch.structure import build_file, from_levels

pytestmark = pytest.mark.slow  # every test trains on Hopper-v5


def hand_written_structure(tmp_path):
    modules = resolve_modules(make_env(EnvSpec(id="Hopper-v5")), ActionsSpec())
    s = from_levels([["foot_joint"], ["thigh_joint", "leg_joint"]])
    path = tmp_path / "hand.json"
    path.write_text(json.dumps(build_file(s, "Hopper-v5", modules).model_dump(mode="json")))
    return path


@pytest.mark.parametrize("structure", ["parallel", "sequential", "independent", "file", "inverse"])
def test_train_trains_the_structure_it_is_given(structure, tmp_path, capsys, tiny_hopper):
    arg = {
        "file": str(hand_written_structure(tmp_path)),
        "inverse": "inverse:" + str(hand_written_structure(tmp_path)),
    }.get(structure, structure)
    out = tmp_path / "out"
    code, stdout, err = run_cli(
        ["train", tiny_hopper, "--structure", arg, "--out", out, "--seed", "3", "-q"], capsys
    )
    assert code == 0 and "trained" in stdout, err
    summary = json.loads((out / "summary.json").read_text())
    expected = {
        "parallel": [["thigh_joint", "leg_joint", "foot_joint"]],
        "sequential": [["thigh_joint"], ["leg_joint"], ["foot_joint"]],
        "independent": [["thigh_joint", "leg_joint", "foot_joint"]],
        "file": [["foot_joint"], ["thigh_joint", "leg_joint"]],
        "inverse": [["thigh_joint", "leg_joint"], ["foot_joint"]],
    }[structure]
    assert summary["structure"]["levels"] == expected
    assert summary["structure"]["independent"] == (structure == "independent")
    ckpt = torch.load(out / "checkpoint.pt", weights_only=True)
    assert ckpt["structure"] == expected and ckpt["step"] == 400


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """One 400-step training run (seed 3) that the tests below read."""
    root = tmp_path_factory.mktemp("train")
    out = root / "out"
    spec = write_spec(root, TINY_HOPPER, "tiny.yaml")
    code, _, err = run_cli_once(["train", spec, "--out", out, "--seed", "3", "-q"])
    assert code == 0, err
    return out


def test_train_summarises_the_run(trained):
    summary = json.loads((trained / "summary.json").read_text())
    assert summary["steps"] == 400 and summary["seed"] == 3
    assert summary["steps_per_second"] > 0 and summary["final_eval_return"] is not None


def test_train_writes_the_learning_curve_with_its_evaluations(trained):
    rows = list(csv.DictReader((trained / "curve.csv").open()))
    header = {"episode", "step", "return", "length", "eval_return", "evaluation"}
    assert rows and set(rows[0]) == header
    *episodes, final = rows
    assert all(int(r["step"]) < 400 and r["return"] for r in episodes)
    periodic = [r for r in episodes if r["eval_return"]]  # evaluated every 10 episodes
    assert periodic and all(r["evaluation"] == "periodic" for r in periodic)
    assert all(int(r["episode"]) % 10 == 0 for r in periodic)
    # the last row is the final evaluation at the budget, where no episode ended
    assert final["evaluation"] == "final" and int(final["step"]) == 400 and final["return"] == ""
    summary = json.loads((trained / "summary.json").read_text())
    assert float(final["eval_return"]) == pytest.approx(summary["final_eval_return"])
    assert [e["final"] for e in summary["evaluations"]] == [False] * len(periodic) + [True]


def test_train_writes_its_checkpoint_spec_and_provenance(trained):
    ckpt = torch.load(trained / "checkpoint.pt", weights_only=True)
    assert ckpt["step"] == 400 and "online" in ckpt["learner"]
    assert (trained / "spec.resolved.yaml").exists() and (trained / "provenance.json").exists()


def test_same_seed_same_curve(tmp_path, capsys, tiny_hopper):
    curves = []
    for name in ("a", "b"):
        code, _, err = run_cli(["train", tiny_hopper, "--out", tmp_path / name, "-q"], capsys)
        assert code == 0, err
        curves.append((tmp_path / name / "curve.csv").read_text())
    assert curves[0] == curves[1]


def test_structure_file_for_another_env_is_refused(tmp_path, capsys, tiny_hopper):
    path = hand_written_structure(tmp_path)
    data = json.loads(path.read_text())
    data["modules"][0]["bins"] = 9
    path.write_text(json.dumps(data))
    code, _, err = run_cli(["train", tiny_hopper, "--structure", path, "-q"], capsys)
    assert code == 2 and "bins" in err
