"""Double DQN per action module (docs/concepts.md section 3).

For module i: ``y_i = r + gamma (1 - terminated) Q'_i(s', argmax_a Q_i(s', a))`` and
``L = (1/M) sum_i mean_batch (Q_i(s, a_i) - y_i)^2``. Truncation is not termination: a
transition cut by a time limit bootstraps. The modules' inputs at ``s'`` come from the same
network's own forward pass (online for the argmax, target for the value).
"""

from __future__ import annotations

import copy
import math

import numpy as np
import torch

from posetsearch.agent.config import AgentConfig, as_agent_config
from posetsearch.agent.network import BranchingQNetwork
from posetsearch.agent.replay import ReplayBuffer, ReplaySamples
from posetsearch.agent.update import make_update
from posetsearch.errors import TrainingError


class DoubleDQNLearner:
    """Online and target networks, the update (``agent.engine``: autograd or the hand-written
    manual path, see update.py), hard target copies."""

    def __init__(self, online: BranchingQNetwork, agent: AgentConfig, seed: int) -> None:
        agent = as_agent_config(agent)
        self.online = online
        self.target = copy.deepcopy(online)
        self.target.requires_grad_(False)
        self.agent = agent
        self.noisy = agent.algorithm == "noisy-ddqn"
        device = self._device = next(online.parameters()).device
        self._pending = self._fused = False  # begin_step started an update / acting rode in it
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

    def update(self, batch: ReplaySamples) -> torch.Tensor:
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

    def begin_step(
        self, obs: np.ndarray, buffer: ReplayBuffer, updating: bool
    ) -> tuple[torch.Tensor, list[int] | None]:
        """The online Q ``(M, K)`` at ``obs`` to act on (and its argmax per module, when the
        update computed it), and, when ``updating``, the start of the update that follows
        this env step: its batch is drawn before the step's transition is stored, and acting
        rides along in its forward pass, with the same weights a separate acting pass would
        use. Only the very first update (the buffer still empty) cannot start here."""
        self._pending = updating
        self._fused = updating and buffer.holds_transition
        if self._fused:
            acting = self.begin_update(buffer.sample(self.agent.batch_size, act_obs=obs))
            assert acting is not None  # the batch carried act_obs
            return acting
        return self.q_values(obs), None

    @torch.inference_mode()
    def q_values(self, obs: np.ndarray) -> torch.Tensor:
        """Online Q-values ``(M, K)`` at one observation (padding bins are -inf)."""
        x = torch.as_tensor(obs, dtype=torch.float32, device=self._device).unsqueeze(0)
        return self.online(x)[0]

    def end_step(self, buffer: ReplayBuffer) -> torch.Tensor | None:
        """Finish what :meth:`begin_step` started, after the step's transition is stored:
        the update's loss (a 0-dim tensor, not synced), or None when no update was due."""
        if not self._pending:
            return None
        self._pending = False
        if self._fused:
            return self.finish_update()
        return self.update(buffer.sample(self.agent.batch_size))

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
