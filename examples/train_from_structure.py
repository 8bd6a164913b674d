"""Train a branching Double DQN from a posetsearch structure file, without posetsearch.

    python examples/train_from_structure.py runs/hopper/infer/structure.json --steps 20000

Only the file, torch, numpy and gymnasium are used: this is what another trainer needs to
read to honour an inferred structure. From the file it takes the modules (action index,
bins, bounds), the levels (top first) and the edges: a module reads the trunk output and
softmax(q) of every module it has an edge from, detached.
"""

from __future__ import annotations

import argparse
import copy
import json
import random

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn


def mlp(sizes: list[int]) -> list[nn.Module]:
    layers: list[nn.Module] = []
    for a, b in zip(sizes[:-1], sizes[1:], strict=True):
        layers += [nn.Linear(a, b), nn.ReLU()]
    return layers


class StructuredQ(nn.Module):
    """The file's network: a trunk (one per module when ``independent``) and one head per
    module, sized by the file's ``network`` section ([256] and [128] for a file without one)."""

    def __init__(self, obs_dim: int, structure: dict):
        super().__init__()
        network = structure.get("network") or {}
        trunk, hidden = network.get("trunk") or [256], network.get("module_hidden") or [128]
        self.modules_ = sorted(structure["modules"], key=lambda m: m["index"])
        self.names = [m["name"] for m in self.modules_]
        self.bins = {m["name"]: m["bins"] for m in self.modules_}
        self.parents = {n: [] for n in self.names}
        for edge in structure["edges"]:
            self.parents[edge["target"]].append(edge["source"])
        self.order = [n for level in structure["levels"] for n in level]  # parents come first
        self.independent = bool(structure.get("independent"))
        self.sizes = (list(trunk), list(hidden))
        trunks = self.names if self.independent else ["shared"]
        self.trunks = nn.ModuleDict({t: nn.Sequential(*mlp([obs_dim, *trunk])) for t in trunks})
        self.heads = nn.ModuleDict(
            {
                n: nn.Sequential(
                    *mlp([trunk[-1] + sum(self.bins[p] for p in self.parents[n]), *hidden]),
                    nn.Linear(hidden[-1], self.bins[n]),
                )
                for n in self.names
            }
        )

    def forward(self, obs: torch.Tensor) -> dict[str, torch.Tensor]:
        shared = None if self.independent else self.trunks["shared"](obs)
        q: dict[str, torch.Tensor] = {}
        for n in self.order:
            h = self.trunks[n](obs) if self.independent else shared
            inputs = [h] + [torch.softmax(q[p], dim=-1).detach() for p in self.parents[n]]
            q[n] = self.heads[n](torch.cat(inputs, dim=-1))
        return q


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("structure", help="a posetsearch structure.json")
    parser.add_argument("--env", default=None, help="gymnasium id (default: the file's env.id)")
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    with open(args.structure, encoding="utf-8") as f:
        structure = json.load(f)
    if structure.get("format") != "posetsearch.structure" or structure.get("version") != 1:
        raise SystemExit(f"{args.structure}: not a posetsearch structure file, version 1")
    env_spec = structure["env"]
    kwargs = dict(env_spec.get("kwargs") or {})
    if env_spec.get("max_episode_steps"):
        kwargs["max_episode_steps"] = env_spec["max_episode_steps"]
    env = gym.make(args.env or env_spec["id"], **kwargs)
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)

    q = StructuredQ(env.observation_space.shape[0], structure)
    print(
        f"network: trunk {q.sizes[0]}, module hidden {q.sizes[1]}, "
        + ("one trunk per module" if q.independent else "one shared trunk")
    )
    q_target = copy.deepcopy(q)
    opt = torch.optim.Adam(q.parameters(), lr=1e-3)
    values = {
        m["name"]: np.linspace(m["low"], m["high"], m["bins"]) for m in q.modules_
    }  # bin -> action value, both bounds included
    obs_buf, act_buf, rew_buf, next_buf, term_buf = [], [], [], [], []
    obs, _ = env.reset(seed=args.seed)
    ret, returns = 0.0, []
    for step in range(args.steps):
        eps = max(0.05, 1.0 - step / (0.5 * args.steps))
        with torch.no_grad():
            qs = q(torch.as_tensor(obs, dtype=torch.float32)[None])
        bins = [
            random.randrange(q.bins[n]) if random.random() < eps else int(qs[n].argmax())
            for n in q.names
        ]
        action = np.array([values[n][b] for n, b in zip(q.names, bins, strict=True)])
        next_obs, reward, terminated, truncated, _ = env.step(action.astype(np.float32))
        for buf, x in zip(
            (obs_buf, act_buf, rew_buf, next_buf, term_buf),
            (obs, bins, reward, next_obs, terminated),
            strict=True,
        ):
            buf.append(x)
        obs, ret = next_obs, ret + reward
        if terminated or truncated:
            returns.append(ret)
            obs, ret = env.reset()[0], 0.0
        if step >= 500:
            idx = np.random.randint(0, len(obs_buf), 64)
            o = torch.as_tensor(np.array([obs_buf[i] for i in idx]), dtype=torch.float32)
            a = torch.as_tensor(np.array([act_buf[i] for i in idx]))
            r = torch.as_tensor(np.array([rew_buf[i] for i in idx]), dtype=torch.float32)
            o2 = torch.as_tensor(np.array([next_buf[i] for i in idx]), dtype=torch.float32)
            d = torch.as_tensor(np.array([term_buf[i] for i in idx]), dtype=torch.float32)
            qo, qn = q(o), q(o2)
            with torch.no_grad():
                qt = q_target(o2)
            loss = 0.0
            for i, n in enumerate(q.names):  # per-module Double DQN target (the paper's)
                best = qn[n].detach().argmax(-1, keepdim=True)
                y = r + 0.99 * (1 - d) * qt[n].gather(-1, best).squeeze(-1)
                loss = loss + F.mse_loss(qo[n].gather(-1, a[:, i : i + 1]).squeeze(-1), y)
            opt.zero_grad()
            (loss / len(q.names)).backward()
            opt.step()
        if step % 1000 == 0:
            q_target.load_state_dict(q.state_dict())
    recent = returns[-10:] or [ret]
    print(
        f"levels {structure['levels']}: mean return of the last {len(recent)} episodes "
        f"{np.mean(recent):.1f} after {args.steps} steps"
    )


if __name__ == "__main__":
    main()
