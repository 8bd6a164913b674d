"""A posetsearch structure as a drop-in for Tianshou's ``BranchingNet`` (Tianshou 2.x).

Tianshou's BDQN (``tianshou/algorithm/modelfree/bdqn.py``) takes a model whose
``forward(obs, state=None, info=...)`` returns ``(q, state)`` with ``q`` of shape
(batch, num_branches, action_per_branch), and reads ``model.num_branches`` and
``model.action_per_branch``. This module builds such a model from a structure file with torch
alone (its sizes from the file's ``network`` section when present), and :func:`train` runs
Tianshou's BDQN with it:

    python examples/tianshou_adapter.py runs/hopper/infer/structure.json --steps 5000

Two differences from ``BranchingNet`` follow from the paper, and a user should know them:
modules feed each other along the file's edges (BranchingNet's branches are parallel), and
Tianshou forces one bin count for every branch, so the file's modules must share one ``bins``.
Tianshou's BDQ also copies the mean target over branches to every branch, where the paper
uses each module's own target (posetsearch's ``agent.target_reduction: module``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import torch
from torch import nn


def _mlp(sizes: list[int]) -> list[nn.Module]:
    layers: list[nn.Module] = []
    for a, b in zip(sizes[:-1], sizes[1:], strict=True):
        layers += [nn.Linear(a, b), nn.ReLU()]
    return layers


class StructuredBranchingNet(nn.Module):
    """Trunk + one head per module; a head reads the detached softmax of its parents.

    ``trunk`` and ``hidden`` (lists of sizes) default to the file's ``network`` section, and
    to ``[256]`` and ``[128]`` for a file without one.
    """

    def __init__(
        self,
        obs_dim: int,
        structure: dict[str, Any],
        trunk: list[int] | None = None,
        hidden: list[int] | None = None,
    ) -> None:
        super().__init__()
        if structure.get("independent"):
            raise ValueError("an independent structure (one trunk per module) is not a BDQ")
        network = structure.get("network") or {}
        trunk = list(trunk or network.get("trunk") or [256])
        hidden = list(hidden or network.get("module_hidden") or [128])
        modules = sorted(structure["modules"], key=lambda m: m["index"])
        bins = {m["bins"] for m in modules}
        if len(bins) != 1:
            raise ValueError(f"Tianshou needs one bin count for every branch, got {sorted(bins)}")
        self.num_branches = len(modules)
        self.action_per_branch = k = bins.pop()
        self.names = [m["name"] for m in modules]
        self.parents: dict[str, list[str]] = {n: [] for n in self.names}
        for edge in structure["edges"]:
            self.parents[edge["target"]].append(edge["source"])
        self.order = [n for level in structure["levels"] for n in level]
        self.trunk = nn.Sequential(*_mlp([obs_dim, *trunk]))
        self.heads = nn.ModuleDict(
            {
                n: nn.Sequential(
                    *_mlp([trunk[-1] + k * len(self.parents[n]), *hidden]), nn.Linear(hidden[-1], k)
                )
                for n in self.names
            }
        )

    @classmethod
    def from_file(cls, path: str | Path, obs_dim: int, **kwargs: Any) -> StructuredBranchingNet:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
        if data.get("format") != "posetsearch.structure" or data.get("version") != 1:
            raise ValueError(f"{path}: not a posetsearch structure file, version 1")
        return cls(obs_dim, data, **kwargs)

    def forward(self, obs: Any, state: Any = None, info: Any = None) -> tuple[torch.Tensor, Any]:
        device = next(self.parameters()).device
        h = self.trunk(torch.as_tensor(obs, dtype=torch.float32, device=device))
        q: dict[str, torch.Tensor] = {}
        for n in self.order:  # levels top first: parents are computed before their children
            feats = [torch.softmax(q[p], dim=-1).detach() for p in self.parents[n]]
            q[n] = self.heads[n](torch.cat([h, *feats], dim=-1))
        return torch.stack([q[n] for n in self.names], dim=1), state


def train(
    path: str | Path,
    steps: int,
    seed: int = 0,
    env_id: str | None = None,
    updates_per_step: float = 0.25,
    **net_kwargs: Any,
) -> dict[str, Any]:
    """Train Tianshou's BDQN with the structure in ``path`` for ``steps`` env steps; returns
    the losses of its updates and the mean return of greedy test episodes."""
    import gymnasium as gym
    import numpy as np
    from tianshou.algorithm import BDQN
    from tianshou.algorithm.modelfree.bdqn import BDQNPolicy
    from tianshou.algorithm.optim import AdamOptimizerFactory
    from tianshou.data import Collector, VectorReplayBuffer
    from tianshou.env import ContinuousToDiscrete, DummyVectorEnv
    from tianshou.utils.torch_utils import policy_within_training_step, torch_train_mode

    data = json.loads(Path(path).read_text(encoding="utf-8"))
    bins = data["modules"][0]["bins"]
    env_spec = data["env"]
    kwargs = dict(env_spec.get("kwargs") or {})
    if env_spec.get("max_episode_steps"):
        kwargs["max_episode_steps"] = env_spec["max_episode_steps"]

    def make() -> gym.Env:
        return ContinuousToDiscrete(gym.make(env_id or env_spec["id"], **kwargs), bins)

    torch.manual_seed(seed)
    np.random.seed(seed)
    probe = make()
    net = StructuredBranchingNet(probe.observation_space.shape[0], data, **net_kwargs)
    policy = BDQNPolicy(model=net, action_space=probe.action_space, eps_training=0.3)
    algorithm = BDQN(policy=policy, optim=AdamOptimizerFactory(lr=1e-3), target_update_freq=100)
    train_envs, test_envs = DummyVectorEnv([make]), DummyVectorEnv([make])
    train_envs.seed(seed)
    test_envs.seed(seed + 1)
    buffer = VectorReplayBuffer(max(steps, 1000), 1)
    collector = Collector(algorithm, train_envs, buffer, exploration_noise=True)
    collector.reset()
    losses: list[float] = []
    chunk = 20
    # what Tianshou's OffPolicyTrainer does per step, by hand so the budget is exact
    with policy_within_training_step(policy), torch_train_mode(policy):
        collector.collect(n_step=min(200, steps))  # eps_training explores from the start
        for _ in range(max(0, steps - 200) // chunk):
            collector.collect(n_step=chunk)
            for _ in range(max(1, int(chunk * updates_per_step))):
                losses.append(float(algorithm.update(buffer, sample_size=32).loss))
    test = Collector(algorithm, test_envs)
    test.reset()
    policy.eval()
    result = test.collect(n_episode=3)
    return {"losses": losses, "test_return": float(result.returns.mean()), "net": net}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("structure", help="a posetsearch structure.json (one bin count)")
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    out = train(args.structure, args.steps, args.seed)
    print(
        f"{len(out['losses'])} BDQN updates, last loss {out['losses'][-1]:.4g}; greedy test "
        f"return {out['test_return']:.1f}"
    )


if __name__ == "__main__":
    main()
