"""Double DQN per action module (METHOD.md section 3).

For module i: ``y_i = r + gamma (1 - terminated) Q'_i(s', argmax_a Q_i(s', a))`` and
``L = (1/M) sum_i mean_batch (Q_i(s, a_i) - y_i)^2``. Truncation is not termination: a
transition cut by a time limit bootstraps. The modules' inputs at ``s'`` come from the same
network's own forward pass (online for the argmax, target for the value).
"""

from __future__ import annotations

import copy
import math

import torch
import torch.nn.functional as F

from ..errors import TrainingError
from ..spec import AgentSpec
from .adam import FastAdam
from .network import BranchingQNetwork
from .replay import ReplaySamples


def double_dqn_targets(
    q_next_online_BMK: torch.Tensor,
    q_next_target_BMK: torch.Tensor,
    rewards_B: torch.Tensor,
    terminated_B: torch.Tensor,
    gamma: float,
    reduction: str = "module",
) -> torch.Tensor:
    """Per-module Double DQN targets ``y_BM`` (``reduction='mean'``: Tianshou's BDQ mean)."""
    best_BM1 = q_next_online_BMK.argmax(dim=-1, keepdim=True)
    value_BM = q_next_target_BMK.gather(-1, best_BM1).squeeze(-1)
    if reduction == "mean":
        value_BM = value_BM.mean(dim=1, keepdim=True).expand_as(value_BM)
    # r + gamma (1 - terminated) value, as one fused op
    return torch.addcmul(
        rewards_B.unsqueeze(1), (1.0 - terminated_B).unsqueeze(1), value_BM, value=gamma
    )


class DoubleDQNLearner:
    """Online and target networks, Adam, hard target copies and the update step."""

    def __init__(self, online: BranchingQNetwork, agent: AgentSpec, seed: int) -> None:
        self.online = online
        self.target = copy.deepcopy(online)
        self.target.requires_grad_(False)
        self.agent = agent
        self.noisy = agent.algorithm == "noisy-ddqn"
        device = next(online.parameters()).device
        self.generator = torch.Generator(device=device)
        self.generator.manual_seed(seed)
        self._params = [p for p in online.parameters() if p.requires_grad]
        # The fused kernel does Adam in one pass over memory: about 8x faster than the
        # per-tensor loop on CPU at the paper's sizes, where Adam is memory-bound.
        self.adam = FastAdam(self._params, agent.lr)
        self._on_cpu = device.type == "cpu"
        self.updates = 0
        self.last_loss = float("nan")
        if self.noisy:
            self.online.reset_noise(self.generator)
            self.target.reset_noise(self.generator)

    def sync_target(self) -> None:
        self.target.load_state_dict(self.online.state_dict())

    def update(self, batch: ReplaySamples, step: int) -> torch.Tensor:
        """One gradient step on ``batch``; returns the loss (a 0-dim tensor, not synced)."""
        agent = self.agent
        if self.noisy:
            self.online.reset_noise(self.generator)
            self.target.reset_noise(self.generator)
        with torch.no_grad():
            y_BM = double_dqn_targets(
                self.online(batch.next_obs_BI),
                self.target(batch.next_obs_BI),
                batch.rewards_B,
                batch.terminated_B,
                agent.gamma,
                agent.target_reduction,
            )
        q_BMK = self.online(batch.obs_BI)
        q_BM = q_BMK.gather(-1, batch.actions_BM.unsqueeze(-1)).squeeze(-1)
        if agent.loss == "huber":
            loss = F.smooth_l1_loss(q_BM, y_BM)
        else:
            loss = F.mse_loss(q_BM, y_BM)
        # Gradients as a list, never stored in .grad: no zeroing, no accumulation.
        grads = list(torch.autograd.grad(loss, self._params))
        if agent.grad_clip is not None:
            self._clip_gradients(grads, agent.grad_clip)
        self.adam.step(grads)
        self.updates += 1
        return loss.detach()

    def _clip_gradients(self, grads: list[torch.Tensor], max_norm: float) -> None:
        """Global-norm clipping that skips the rescale when the norm is within bounds
        (``clip_grad_norm_`` always rescales; the branch is free on CPU)."""
        total = torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads)))
        if self._on_cpu:
            if float(total) > max_norm:
                torch._foreach_mul_(grads, max_norm / (float(total) + 1e-6))
        else:  # no host sync on accelerators
            torch._foreach_mul_(grads, torch.clamp(max_norm / (total + 1e-6), max=1.0))

    def check_finite(self, loss: torch.Tensor, step: int) -> None:
        """Stop with a clear error naming the step if the loss is NaN or infinite."""
        value = float(loss)
        self.last_loss = value
        if not math.isfinite(value):
            raise TrainingError(
                f"the loss became {value} at step {step}: training diverged (try a smaller "
                "agent.lr, agent.loss: huber, or agent.grad_clip)",
                where="training",
            )

    def state_dict(self) -> dict:
        return {
            "online": self.online.state_dict(),
            "target": self.target.state_dict(),
            "optimizer": self.adam.state_dict(),
            "updates": self.updates,
            "generator": self.generator.get_state(),
        }

    def load_state_dict(self, state: dict) -> None:
        self.online.load_state_dict(state["online"])
        self.target.load_state_dict(state["target"])
        self.adam.load_state_dict(state["optimizer"])
        self.updates = int(state["updates"])
        self.generator.set_state(state["generator"])
