"""``posetsearch train`` with every kind of structure on Hopper-v5, tiny budgets."""

from __future__ import annotations

import csv
import json

import pytest
import torch
from conftest import run_cli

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
def test_train_writes_curve_summary_and_checkpoint(structure, tmp_path, capsys, tiny_hopper):
    arg = {
        "file": str(hand_written_structure(tmp_path)),
        "inverse": "inverse:" + str(hand_written_structure(tmp_path)),
    }.get(structure, structure)
    out = tmp_path / "out"
    code, stdout, err = run_cli(
        ["train", tiny_hopper, "--structure", arg, "--out", out, "--seed", "3", "-q"], capsys
    )
    assert code == 0, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == 400 and summary["seed"] == 3
    assert summary["steps_per_second"] > 0 and summary["final_eval_return"] is not None
    levels = summary["structure"]["levels"]
    expected = {
        "parallel": [["thigh_joint", "leg_joint", "foot_joint"]],
        "sequential": [["thigh_joint"], ["leg_joint"], ["foot_joint"]],
        "independent": [["thigh_joint", "leg_joint", "foot_joint"]],
        "file": [["foot_joint"], ["thigh_joint", "leg_joint"]],
        "inverse": [["thigh_joint", "leg_joint"], ["foot_joint"]],
    }[structure]
    assert levels == expected
    assert summary["structure"]["independent"] == (structure == "independent")
    rows = list(csv.DictReader((out / "curve.csv").open()))
    assert rows and set(rows[0]) == {"episode", "step", "return", "length", "eval_return"}
    assert int(rows[-1]["step"]) <= 400
    assert any(r["eval_return"] for r in rows)  # evaluated every 10 episodes
    ckpt = torch.load(out / "checkpoint.pt", weights_only=True)
    assert ckpt["step"] == 400 and "online" in ckpt["learner"]
    assert (out / "spec.resolved.yaml").exists() and (out / "provenance.json").exists()
    assert "trained" in stdout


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
