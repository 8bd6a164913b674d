"""The dead-unit probe: per module, hidden units never active over an episode and weight
sigmas still at their initial value, recorded beside u_sigma."""

from __future__ import annotations

import csv
import json

import pytest
import torch
from conftest import branching_net, run_cli, write_spec

from posetsearch.probing.dead_units import module_hidden_activity


def test_a_module_whose_units_cannot_fire_reads_all_dead():
    torch.manual_seed(0)
    net = branching_net(5, [4, 4, 4], [[0, 1, 2]], trunk=(16,), module_hidden=(8,))
    h = net.first_width
    p = net.order.index(1)  # module 1's columns of the wide first layer
    with torch.no_grad():
        net.first.weight[:, p * h : (p + 1) * h] = 0.0
        net.first.bias[p * h : (p + 1) * h] = -1.0
        net.first.bias[p * h] = 0.5  # but one unit always fires
    obs = torch.randn(200, 5)
    active = module_hidden_activity(net, obs)
    assert [a.numel() for a in active] == [h, h, h]
    assert int(active[1].sum()) == 1
    # the reference: the first layer's units of each module computed from the layers as
    # a reader would write them
    with torch.no_grad():
        trunk = torch.relu(obs @ net.trunk[0].weight + net.trunk[0].bias)
        first = trunk @ net.first.weight + net.first.bias
    for i in range(3):
        q = net.order.index(i)
        expected = (first[:, q * h : (q + 1) * h] > 0).any(dim=0)
        assert torch.equal(active[i], expected)


def test_a_two_level_network_reports_each_module_in_index_order():
    torch.manual_seed(1)
    net = branching_net(4, [3, 3, 3], [[2], [0, 1]], trunk=(8,), module_hidden=(6, 5))
    active = module_hidden_activity(net, torch.randn(50, 4))
    assert [a.numel() for a in active] == [11, 11, 11]  # 6 + 5 hidden units per module


SIGMA_RUN = """
name: dead
env: {id: Hopper-v5}
network: {trunk: [32], module_hidden: [16]}
agent: {learning_starts: 100, buffer_size: 5000, target_update: 200}
train: {threads: 1}
probe: {estimator: sigma, runs: 2, warmup_episodes: 400, score_window: 5, max_steps: 1200}
cluster: {smooth: 3, length: 20, bootstrap: 0, settling: 0}
"""


@pytest.mark.slow  # runs a stage 1
def test_a_sigma_inference_records_dead_units_beside_the_series(tmp_path, capsys):
    spec = write_spec(tmp_path, SIGMA_RUN)
    out = tmp_path / "inf"
    code, _, err = run_cli(["infer", spec, "--out", out, "--workers", "1", "-q"], capsys)
    assert code == 0, err
    names = ["thigh_joint", "leg_joint", "foot_joint"]
    for run in (0, 1):
        folder = out / "traces" / f"run_{run}"
        with (folder / "dead_units.csv").open() as f:
            rows = list(csv.DictReader(f))
        with (folder / "series.csv").open() as f:
            episodes = [r["episode"] for r in csv.DictReader(f)]
        assert [r["episode"] for r in rows] == episodes  # one row per episode of the series
        for row in rows:
            assert all(0.0 <= float(row[f"{n}_dead"]) <= 1.0 for n in names)
        # no update before learning_starts: every sigma is where it started; after hundreds
        # of Adam steps almost every entry has moved
        first, last = rows[0], rows[-1]
        assert int(first["step"]) < 100
        assert all(float(first[f"{n}_sigma_at_init"]) == 1.0 for n in names)
        assert all(float(last[f"{n}_sigma_at_init"]) < 0.5 for n in names)
        summary = json.loads((folder / "summary.json").read_text())
        assert summary["dead_units"] == {n: float(last[f"{n}_dead"]) for n in names}
    stage1 = json.loads((out / "structure.json").read_text())["stage1"]
    assert set(stage1["dead_units"]) == set(names) and set(stage1["sigma_at_init"]) == set(names)


@pytest.mark.slow  # runs a stage 1
def test_a_q_inference_records_dead_units_only(tmp_path, capsys):
    spec = write_spec(tmp_path, SIGMA_RUN.replace("estimator: sigma", "estimator: q"))
    out = tmp_path / "inf"
    code, _, err = run_cli(["infer", spec, "--out", out, "--workers", "1", "-q"], capsys)
    assert code == 0, err
    header = (out / "traces" / "run_0" / "dead_units.csv").read_text().splitlines()[0]
    assert header == "episode,step,thigh_joint_dead,leg_joint_dead,foot_joint_dead"
    stage1 = json.loads((out / "structure.json").read_text())["stage1"]
    assert stage1["dead_units"] and stage1["sigma_at_init"] is None
