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
from .adam import FastAdam, as_views_of_one_tensor
from .grads import HandWrittenUpdate
from .network import BranchingQNetwork
from .replay import ReplaySamples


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
        self._params = list(online.parameters())
        # The fused kernel does Adam in one pass over memory, which matters on CPU where
        # Adam is memory-bound (benchmarks/bench_train.py). Made
        # before the update below caches views of the parameters: FastAdam moves them into
        # one flat tensor.
        self.adam = FastAdam(self._params, agent.lr)
        # the target's parameters laid out the same way, so the update can read a layer's
        # weight and bias as one matrix in both networks (grads.py)
        as_views_of_one_tensor(list(self.target.parameters()))
        self._on_cpu = device.type == "cpu"
        # the loss's gradients by hand, into one flat buffer (see grads.py for why)
        self._hand = HandWrittenUpdate(
            online, self.target, agent.gamma, agent.loss, agent.target_reduction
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
        # the hand-written passes need no autograd: inference mode skips its dispatch work
        with torch.inference_mode():
            acting = self._hand.forward(
                batch.obs_BI, batch.next_obs_BI, batch.act_obs_1I, batch.rows
            )
            self._hand.loss(batch.actions_BM, batch.rewards_B, batch.terminated_B)
        return acting

    def finish_update(self) -> torch.Tensor:
        """The backward pass, clipping and Adam for the batch of :meth:`begin_update`."""
        agent = self.agent
        with torch.inference_mode():
            loss, grads = self._hand.backward()
        if agent.grad_clip is not None:
            self._clip_gradients(self._hand.flat, agent.grad_clip)
        self.adam.step(grads, self._hand.flat)
        self.updates += 1
        return loss

    def _clip_gradients(self, flat: torch.Tensor, max_norm: float) -> None:
        """Global-norm clipping over the flat gradient buffer, skipping the rescale when
        the norm is within bounds (``clip_grad_norm_`` always rescales; the branch is free
        on CPU). The norm comes from one BLAS dot product: half the time of
        ``vector_norm`` at these sizes."""
        if self._on_cpu:
            squared = float(torch.dot(flat, flat))
            norm = math.sqrt(squared) if math.isfinite(squared) else float(flat.norm())
            if norm > max_norm:
                flat.mul_(max_norm / (norm + 1e-6))
        else:  # no host sync on accelerators
            total = torch.linalg.vector_norm(flat)
            flat.mul_(torch.clamp(max_norm / (total + 1e-6), max=1.0))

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
