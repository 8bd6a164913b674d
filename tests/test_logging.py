"""TensorBoard logging: event files that TensorBoard's own reader opens, with the named tags."""

from __future__ import annotations

import pytest
from conftest import run_cli, write_spec

pytestmark = pytest.mark.slow  # every test trains on Hopper-v5


def _tags(folder):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(folder))
    acc.Reload()
    return {tag: acc.Scalars(tag) for tag in acc.Tags()["scalars"]}


def test_train_logs_every_named_tag(tmp_path, capsys, tiny_hopper):
    out = tmp_path / "run"
    code, _, err = run_cli(
        ["train", tiny_hopper, "--out", out, "--tensorboard", "--set", "log.every=100", "-q"],
        capsys,
    )
    assert code == 0, err
    tags = _tags(out / "tensorboard")
    names = ["thigh_joint", "leg_joint", "foot_joint"]
    expected = {
        "episode/return",
        "episode/length",
        "eval/return",
        "train/td_loss",
        "train/epsilon",
        "train/steps_per_second",
        *[f"q/mean_max/{n}" for n in names],
    }
    assert expected <= set(tags), sorted(tags)
    assert [e.step for e in tags["train/epsilon"]] == [100, 200, 300, 400]
    rows = (out / "curve.csv").read_text().splitlines()[1:-1]  # the last: the final evaluation
    assert len(tags["episode/return"]) == len(rows)  # one point per training episode
    first = float(rows[0].split(",")[2])
    assert tags["episode/return"][0].value == pytest.approx(first, rel=1e-5)
    assert all(0.0 <= e.value <= 1.0 for e in tags["train/epsilon"])


def test_stage1_logs_each_modules_uncertainty(tmp_path, capsys):
    spec = write_spec(
        tmp_path,
        """
env: {id: Hopper-v5}
actions: {bins: 5}
network: {trunk: [16], module_hidden: [8]}
agent: {buffer_size: 2000, learning_starts: 50, batch_size: 16}
probe: {runs: 1, warmup_episodes: 3, max_steps: 400, score_window: 2}
cluster: {length: 20, smooth: 2, max_clusters: 2, settling: 0, bootstrap: 0}
""",
    )
    out = tmp_path / "infer"
    code, _, err = run_cli(["infer", spec, "--out", out, "--tensorboard", "-q"], capsys)
    assert code == 0, err
    tags = _tags(out / "traces" / "run_0" / "tensorboard")
    series = (out / "traces" / "run_0" / "series.csv").read_text().splitlines()
    for name in ("thigh_joint", "leg_joint", "foot_joint"):
        points = tags[f"uncertainty/{name}"]
        assert 0 < len(points) <= len(series) - 1


def test_without_the_flag_nothing_is_logged(tmp_path, capsys, tiny_hopper):
    out = tmp_path / "run"
    code, _, err = run_cli(["train", tiny_hopper, "--out", out, "--steps", "50", "-q"], capsys)
    assert code == 0, err
    assert not (out / "tensorboard").exists()
