"""Adapter sketch: a posetsearch structure as a drop-in for Tianshou's ``BranchingNet``.

Tianshou's BDQ (``tianshou/algorithm/modelfree/bdqn.py``) takes a model whose
``forward(obs, state=None, info=...)`` returns ``(q, state)`` with ``q`` of shape
(batch, num_branches, action_per_branch), and reads ``model.num_branches`` and
``model.action_per_branch``. This module builds such a model from a structure file with torch
alone; with Tianshou installed you would pass it where ``BranchingNet`` goes:

    net = StructuredBranchingNet.from_file("runs/hopper/infer/structure.json", obs_dim=11)
    # algorithm = BDQN(policy=BDQNPolicy(model=net, action_space=env.action_space), ...)

Two differences from ``BranchingNet`` follow from the paper, and a user should know them:
modules feed each other along the file's edges (BranchingNet's branches are parallel), and
Tianshou forces one bin count for every branch, so the file's modules must share one ``bins``.
Tianshou's BDQ also copies the mean target over branches to every branch, where the paper
uses each module's own target (posetsearch's ``agent.target_reduction: module``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from torch import nn


class StructuredBranchingNet(nn.Module):
    """Trunk + one head per module; a head reads the detached softmax of its parents."""

    def __init__(
        self, obs_dim: int, structure: dict[str, Any], trunk: int = 256, hidden: int = 128
    ) -> None:
        super().__init__()
        modules = sorted(structure["modules"], key=lambda m: m["index"])
        bins = {m["bins"] for m in modules}
        if len(bins) != 1:
            raise ValueError(f"Tianshou needs one bin count for every branch, got {sorted(bins)}")
        self.num_branches = len(modules)
        self.action_per_branch = bins.pop()
        self.names = [m["name"] for m in modules]
        self.parents: dict[str, list[str]] = {n: [] for n in self.names}
        for edge in structure["edges"]:
            self.parents[edge["target"]].append(edge["source"])
        self.order = [n for level in structure["levels"] for n in level]
        k = self.action_per_branch
        self.trunk = nn.Sequential(nn.Linear(obs_dim, trunk), nn.ReLU())
        self.heads = nn.ModuleDict(
            {
                n: nn.Sequential(
                    nn.Linear(trunk + k * len(self.parents[n]), hidden),
                    nn.ReLU(),
                    nn.Linear(hidden, k),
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
        h = self.trunk(torch.as_tensor(obs, dtype=torch.float32))
        q: dict[str, torch.Tensor] = {}
        for n in self.order:  # levels top first: parents are computed before their children
            feats = [torch.softmax(q[p], dim=-1).detach() for p in self.parents[n]]
            q[n] = self.heads[n](torch.cat([h, *feats], dim=-1))
        return torch.stack([q[n] for n in self.names], dim=1), state
