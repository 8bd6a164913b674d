"""Shared test helpers: run the real CLI in-process, write small specs, the autograd
reference of the update."""

from __future__ import annotations

import sys
import textwrap
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F

from posetsearch.agent.config import NetworkConfig
from posetsearch.agent.network import BranchingQNetwork
from posetsearch.agent.targets import double_dqn_targets
from posetsearch.cli import main

# The tests' own small networks run on one thread: on a loaded 2-core machine torch's
# default two threads spin against each other (measured: 127 ms an update of a tiny
# network instead of 1 ms). Runs the tests start set their threads from the spec as users'
# runs do.
torch.set_num_threads(1)

ROOT = Path(__file__).resolve().parents[1]


def branching_net(
    obs_dim: int, bins, levels, *, noisy: bool = False, independent: bool = False, **shape
) -> BranchingQNetwork:
    """A network whose :class:`NetworkConfig` fields (``trunk``, ``module_hidden``,
    ``noisy_trunk``, ...) are given as keywords, the tests' small shapes in one line."""
    config = NetworkConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in shape.items()})
    return BranchingQNetwork(obs_dim, bins, levels, config, noisy=noisy, independent=independent)


def load_benchmark(name: str):
    """A script of ``benchmarks/`` (not a package) imported by its path, to test its functions."""
    import importlib.util

    path = ROOT / "benchmarks" / f"{name}.py"
    module_spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(module_spec)
    # registered first: a dataclass of the script resolves its annotations through it
    sys.modules[name] = module
    module_spec.loader.exec_module(module)
    return module


SPECS = ROOT / "specs"

TOY_SPEC = """
name: toy
env: {id: "posetsearch.envs.toy:ToyOrderEnv"}
actions: {bins: 11}
network: {trunk: [64], module_hidden: [32]}
agent:
  learning_starts: 300
  buffer_size: 20000
  target_update: 250
  lr: 1.0e-3
  epsilon: {decay_steps: 2000}
probe: {runs: 2, warmup_episodes: 20, k: 1.5, score_window: 10, max_steps: 5000}
cluster: {smooth: 10, length: 50, max_clusters: 3}
"""

TINY_HOPPER = """
name: tiny-hopper
env: {id: Hopper-v5}
network: {trunk: [32], module_hidden: [16]}
agent: {learning_starts: 100, buffer_size: 5000, target_update: 200}
train: {steps: 400, eval_every: 10, eval_games: 1}
probe: {runs: 2, warmup_episodes: 5, score_window: 5, max_steps: 600}
cluster: {smooth: 3, length: 20}
"""


def run_cli(args: list[str], capsys) -> tuple[int, str, str]:
    """Run ``posetsearch ARGS`` through the real entry point; return (code, stdout, stderr)."""
    old = sys.argv
    sys.argv = ["posetsearch", *map(str, args)]
    code = 0
    try:
        main()
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    finally:
        sys.argv = old
    out, err = capsys.readouterr()
    return code, out, err


def run_cli_once(args: list[str]) -> tuple[int, str, str]:
    """``run_cli`` without capsys, for a module-scoped fixture that several tests read."""
    import contextlib
    import io

    out, err = io.StringIO(), io.StringIO()
    old = sys.argv
    sys.argv = ["posetsearch", *map(str, args)]
    code = 0
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            main()
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    finally:
        sys.argv = old
    return code, out.getvalue(), err.getvalue()


def write_spec(tmp_path: Path, text: str, name: str = "spec.yaml") -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text).lstrip(), encoding="utf-8")
    return path


@pytest.fixture
def toy_spec(tmp_path: Path) -> Path:
    return write_spec(tmp_path, TOY_SPEC, "toy.yaml")


@pytest.fixture
def tiny_hopper(tmp_path: Path) -> Path:
    return write_spec(tmp_path, TINY_HOPPER, "tiny.yaml")


# --- structure files (shared by test_structure and the bad-input catalogue) ----------------
NAMES = ["thigh_joint", "leg_joint", "foot_joint"]


def hopper_modules(bins: int = 17):
    from posetsearch.envs import make_env, resolve_modules
    from posetsearch.spec import ActionsSpec, EnvSpec

    return resolve_modules(make_env(EnvSpec(id="Hopper-v5")), ActionsSpec(bins=bins))


def good_file() -> dict:
    """A valid Hopper-v5 structure file: {foot} > {thigh, leg}."""
    from posetsearch.structure import build_file, from_levels

    s = from_levels([["foot_joint"], ["thigh_joint", "leg_joint"]])
    return build_file(s, "Hopper-v5", hopper_modules()).model_dump(mode="json")


def write(tmp_path: Path, data, name: str = "s.json") -> Path:
    import json

    path = tmp_path / name
    path.write_text(json.dumps(data) if not isinstance(data, str) else data)
    return path


def autograd_loss_and_grads(online, target, batch, gamma, loss, reduction):
    """The update as a user would write it with autograd (the reference)."""
    obs, actions, rewards, next_obs, terminated = batch
    with torch.no_grad():
        y = double_dqn_targets(
            online(next_obs), target(next_obs), rewards, terminated, gamma, reduction
        )
    q = online(obs).gather(-1, actions.unsqueeze(-1)).squeeze(-1)
    value = F.smooth_l1_loss(q, y) if loss == "huber" else F.mse_loss(q, y)
    return value, torch.autograd.grad(value, list(online.parameters()))
