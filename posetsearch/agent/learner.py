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

from ..errors import TrainingError
from ..spec import AgentSpec
from .network import BranchingQNetwork
from .replay import ReplaySamples
from .update import make_update


class DoubleDQNLearner:
    """Online and target networks, the update (``agent.engine``: autograd or the hand-written
    manual path, see update.py), hard target copies."""

    def __init__(self, online: BranchingQNetwork, agent: AgentSpec, seed: int) -> None:
        self.online = online
        self.target = copy.deepcopy(online)
        self.target.requires_grad_(False)
        self.agent = agent
        self.noisy = agent.algorithm == "noisy-ddqn"
        device = next(online.parameters()).device
        self.generator = torch.Generator(device=device)
        self.generator.manual_seed(seed)
        self.update_impl = make_update(online, self.target, agent)
        self.engine = self.update_impl.name + (
            f"+{agent.compile}" if agent.compile != "none" else ""
        )
        self.updates = 0
        self.last_loss = float("nan")
        if self.noisy:
            self.online.reset_noise(self.generator)
            self.target.reset_noise(self.generator)

    def sync_target(self) -> None:
        self.target.load_state_dict(self.online.state_dict())

    def update(self, batch: ReplaySamples, step: int) -> torch.Tensor:
        """One gradient step on ``batch``; returns the loss (a 0-dim tensor, not synced)."""
        self.begin_update(batch)
        return self.finish_update()

    def begin_update(self, batch: ReplaySamples) -> tuple[torch.Tensor, list[int]] | None:
        """The update's forward passes and its loss; when the batch carries the observation
        to act on (``act_obs_1I``), also the online Q ``(M, K)`` there, with the weights the
        update starts from (what acting would use), and its argmax per module."""
        if self.noisy:
            self.online.reset_noise(self.generator)
            self.target.reset_noise(self.generator)
        return self.update_impl.begin(batch)

    def finish_update(self) -> torch.Tensor:
        """The backward pass, clipping and Adam for the batch of :meth:`begin_update`."""
        loss = self.update_impl.finish()
        self.updates += 1
        return loss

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
            "optimizer": self.update_impl.optimizer_state(),
            "updates": self.updates,
            "generator": self.generator.get_state(),
        }

    def load_state_dict(self, state: dict) -> None:
        self.online.load_state_dict(state["online"])
        self.target.load_state_dict(state["target"])
        self.update_impl.load_optimizer_state(state["optimizer"])
        self.updates = int(state["updates"])
        self.generator.set_state(state["generator"])
