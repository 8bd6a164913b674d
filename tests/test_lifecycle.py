"""A trained agent's lifecycle: best.pt beside checkpoint.pt, `evaluate`, `export`."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import torch
from conftest import run_cli

pytestmark = pytest.mark.slow  # every test trains on Hopper-v5


@pytest.fixture
def trained(tmp_path, capsys, tiny_hopper):
    out = tmp_path / "run"
    code, stdout, err = run_cli(
        ["train", tiny_hopper, "--structure", "sequential", "--out", out, "--seed", "5", "-q"],
        capsys,
    )
    assert code == 0, err
    assert "posetsearch evaluate" in stdout
    return out


def test_best_checkpoint_holds_the_best_evaluation(trained):
    summary = json.loads((trained / "summary.json").read_text())
    best = torch.load(trained / "best.pt", weights_only=True)
    last = torch.load(trained / "checkpoint.pt", weights_only=True)
    assert best["eval_return"] == pytest.approx(summary["best_eval_return"])
    at = [e["step"] for e in summary["evaluations"] if e["return"] == summary["best_eval_return"]]
    assert best["step"] == at[0] and last["step"] == summary["steps"]


def test_evaluate_plays_the_checkpoint_it_is_asked_for(trained, capsys):
    code, out, err = run_cli(
        ["evaluate", trained, "--episodes", "3", "--checkpoint", "last", "--json"], capsys
    )
    assert code == 0, err
    data = json.loads(out)
    assert len(data["returns"]) == 3 and data["checkpoint"].endswith("checkpoint.pt")
    assert data["mean"] == pytest.approx(sum(data["returns"]) / 3)
    # the same seed plays the same episodes; the best weights are another policy's
    code, again, _ = run_cli(
        ["evaluate", trained, "--episodes", "3", "--checkpoint", "last", "--json"], capsys
    )
    assert json.loads(again)["returns"] == data["returns"]
    code, text, err = run_cli(["evaluate", trained, "-n", "2"], capsys)
    assert code == 0 and "best.pt" in text and "mean return" in text


def test_a_noisy_run_is_rebuilt_as_the_network_it_trained(tmp_path, capsys, tiny_hopper):
    out = tmp_path / "noisy"
    args = ["train", tiny_hopper, "--structure", "parallel", "--out", out, "--seed", "2", "-q"]
    code, _, err = run_cli([*args, "--set", "agent.algorithm=noisy-ddqn"], capsys)
    assert code == 0, err
    assert torch.load(out / "checkpoint.pt", weights_only=True)["algorithm"] == "noisy-ddqn"
    from posetsearch.training.evaluation import load_policy

    policy = load_policy(out, "last")
    assert any("sigma" in name for name in policy.net.state_dict())  # not a plain network
    code, text, err = run_cli(["evaluate", out, "-n", "1", "--checkpoint", "last"], capsys)
    assert code == 0 and "mean return" in text, err


def test_evaluate_refuses_a_folder_that_is_not_a_run(tmp_path, capsys):
    code, _, err = run_cli(["evaluate", tmp_path], capsys)
    assert code == 2 and "not a training run folder" in err and "Traceback" not in err


def test_exported_policy_runs_with_torch_alone(trained, tmp_path, capsys):
    path = tmp_path / "policy.pt"
    code, out, err = run_cli(["export", trained, "--out", path], capsys)
    assert code == 0 and path.exists(), err
    code, _, err = run_cli(["export", trained, "--out", path], capsys)
    assert code == 2 and "exists already" in err
    # a fresh process without posetsearch: load, act, and the action steps Hopper
    script = f"""
import sys, torch
sys.modules["posetsearch"] = None  # importing posetsearch would fail here
policy = torch.jit.load({str(path)!r})
import gymnasium as gym
env = gym.make("Hopper-v5")
obs, _ = env.reset(seed=0)
total = 0.0
for _ in range(50):
    action = policy(torch.as_tensor(obs, dtype=torch.float32)).numpy()
    assert action.shape == (3,) and (abs(action) <= 1.0).all()
    obs, reward, terminated, truncated, _ = env.step(action)
    total += reward
    if terminated or truncated:
        break
print("ok", round(total, 3))
"""
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("ok ")
    # the file acts as posetsearch's own greedy policy does
    from posetsearch.training.evaluation import load_policy

    policy = load_policy(trained, "best")
    scripted = torch.jit.load(str(path))
    obs = torch.randn(11)
    bins = policy.act(obs.numpy())
    expected = torch.as_tensor(policy.table_MK[range(3), bins]).float()
    assert torch.equal(scripted(obs), expected)


def test_export_as_an_exported_program(trained, tmp_path, capsys):
    path = tmp_path / "policy.pt2"
    code, out, err = run_cli(["export", trained, "--out", path, "--format", "pt2"], capsys)
    assert code == 0, err
    assert "torch.export.load" in out
    policy = torch.export.load(str(path)).module()
    scripted_out = tmp_path / "policy.pt"
    assert run_cli(["export", trained, "--out", scripted_out], capsys)[0] == 0
    obs = torch.randn(11)
    assert torch.equal(policy(obs), torch.jit.load(str(scripted_out))(obs))


def test_evaluate_records_a_video_per_episode(trained, tmp_path, capsys):
    videos = tmp_path / "videos"
    code, out, err = run_cli(["evaluate", trained, "-n", "2", "--video", videos], capsys)
    assert code == 0, err
    files = sorted(videos.glob("*.mp4"))
    assert len(files) == 2 and all(f.stat().st_size > 1000 for f in files)
    assert f"videos in {videos}" in out


@pytest.mark.parametrize("fmt", ["torchscript", "pt2"])
def test_export_a_batched_policy(trained, tmp_path, capsys, fmt):
    path = tmp_path / f"batch.{fmt}"
    code, out, err = run_cli(
        ["export", trained, "--out", path, "--format", fmt, "--batch", "-q"], capsys
    )
    assert code == 0, err
    assert "one per row" in out
    single_out = tmp_path / "single.pt"
    assert run_cli(["export", trained, "--out", single_out, "-q"], capsys)[0] == 0
    single = torch.jit.load(str(single_out))
    batched = torch.jit.load(str(path)) if fmt == "torchscript" else None
    if batched is None:
        batched = torch.export.load(str(path)).module()
    for rows in (1, 4, 33):  # any batch size, each row the action of the one-observation file
        obs_BI = torch.randn(rows, 11)
        actions = batched(obs_BI)
        assert actions.shape == (rows, 3)
        assert torch.equal(actions, torch.stack([single(o) for o in obs_BI]))
