"""One update interface, two implementations (``agent.engine``).

- :class:`AutogradUpdate`: the network's own forward pass with autograd and
  ``torch.optim.Adam`` (fused where the device has the kernel), global-norm clipping by
  ``clip_grad_norm_``. Every network option works here; it is the reference the manual path
  is tested against (tests/test_update.py).
- :class:`ManualUpdate`: the hand-written forward and backward passes (``manual_passes.py``,
  ``fixed_pass.py``) and the fused Adam kernel called directly (``adam.py``): faster on CPU
  at the paper's sizes (``benchmarks/bench_train.py``), for the networks it covers.

Both take a replay batch in :meth:`begin` (the forward passes and the loss, plus the online
Q-values at the observation the agent is about to act on, so acting rides along the update)
and finish the step in :meth:`finish` (backward, clipping, Adam). ``engine: auto`` takes the
manual path where it supports the network, else autograd (:func:`make_update`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Protocol

import torch
import torch.nn.functional as F

from posetsearch.agent.adam import FastAdam, as_views_of_one_tensor
from posetsearch.agent.config import MANUAL_LACKS, AgentConfig, as_agent_config
from posetsearch.agent.manual_passes import ManualPasses
from posetsearch.agent.network import BranchingQNetwork
from posetsearch.agent.replay import ReplaySamples
from posetsearch.agent.targets import targets_at_argmax
from posetsearch.errors import TrainingError

Acting = tuple[torch.Tensor, list[int]] | None


class Update(Protocol):
    name: str

    def begin(self, batch: ReplaySamples) -> Acting: ...

    def finish(self) -> torch.Tensor: ...

    def optimizer_state(self) -> dict: ...

    def load_optimizer_state(self, state: dict) -> None: ...


def autograd_only_options(net: BranchingQNetwork) -> list[str]:
    """The options of ``net`` that only the autograd update trains (``MANUAL_LACKS``)."""
    return [f"network.{name}" for name in MANUAL_LACKS if getattr(net, name, False)]


def manual_supports(net: BranchingQNetwork) -> str | None:
    """Why the hand-written update cannot train ``net`` (None when it can)."""
    missing = autograd_only_options(net)
    if missing:
        return f"{' and '.join(missing)} has no hand-written derivative"
    return None


def choose_engine(engine: str, compile: str, autograd_only: Sequence[str]) -> str:
    """The one engine rule, for a spec (the run's plan) and for a built network alike: a
    compiled update is autograd's; ``auto`` takes manual unless an option only autograd
    trains is set."""
    if compile != "none":
        return "autograd"
    if engine == "auto":
        return "autograd" if autograd_only else "manual"
    return engine


class _Optimised:
    """What both updates share: their optimiser (``torch.optim.Adam`` or ``FastAdam``, the
    same ``state_dict``) is saved and restored through it."""

    optimizer: Any

    def optimizer_state(self) -> dict:
        return self.optimizer.state_dict()

    def load_optimizer_state(self, state: dict) -> None:
        self.optimizer.load_state_dict(state)


class AutogradUpdate(_Optimised):
    """The update as a user would write it with autograd: the reference implementation."""

    name = "autograd"

    def __init__(
        self, online: BranchingQNetwork, target: BranchingQNetwork, agent: AgentConfig
    ) -> None:
        """The update ``agent`` describes (gamma, loss, target_reduction, lr, grad_clip,
        compile)."""
        agent = as_agent_config(agent)
        compile, lr = agent.compile, agent.lr
        self.online, self.target = online, target
        self.gamma, self.huber = agent.gamma, agent.loss == "huber"
        self.reduction = agent.target_reduction
        self.grad_clip = agent.grad_clip
        self.params = list(online.parameters())
        device = self.params[0].device
        self._passes = self._loss_and_acting
        if compile != "none":
            if compile == "cudagraph" and device.type != "cuda":
                raise TrainingError(
                    f"agent.compile 'cudagraph' needs CUDA; this run is on {device.type}",
                    where="agent.compile",
                )
            mode = "reduce-overhead" if compile == "cudagraph" else None
            self._passes = torch.compile(self._loss_and_acting, mode=mode, dynamic=False)
        self.compiled = compile
        try:  # one kernel over every parameter, where the device has it
            self.optimizer = torch.optim.Adam(self.params, lr=lr, fused=device.type != "mps")
        except (RuntimeError, ValueError):
            self.optimizer = torch.optim.Adam(self.params, lr=lr)
        self._loss: torch.Tensor | None = None

    def begin(self, batch: ReplaySamples) -> Acting:
        rows = batch.rows
        if rows is None:
            parts = [batch.obs_BI, batch.next_obs_BI]
            rows = torch.cat(parts if batch.act_obs_1I is None else [*parts, batch.act_obs_1I])
        acting = batch.act_obs_1I is not None
        self._loss, q_MK, greedy_M = self._passes(
            rows,
            batch.next_obs_BI,
            batch.actions_BM,
            batch.rewards_B,
            batch.terminated_B,
            acting,
        )
        return (q_MK.clone(), greedy_M.tolist()) if acting else None

    def _loss_and_acting(
        self,
        rows: torch.Tensor,
        next_obs_BI: torch.Tensor,
        actions_BM: torch.Tensor,
        rewards_B: torch.Tensor,
        terminated_B: torch.Tensor,
        acting: bool,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The passes and the loss (what ``agent.compile`` compiles); with ``acting``, the
        online Q and its argmax at the last row, the observation about to be acted on."""
        b = next_obs_BI.shape[0]
        # autograd records the pass over s only: the loss reads no other row, and a pass
        # over every row would make the backward's weight products twice as long for rows
        # whose gradient is zero
        q_on = self.online(rows[:b])  # (B, M, K)
        with torch.no_grad():
            q_next = self.online(rows[b:])  # at s' (and acting's row)
            q_tg = self.target(next_obs_BI)
            best = q_next.argmax(dim=-1, keepdim=True)
            y = targets_at_argmax(
                best[:b], q_tg, rewards_B, terminated_B, self.gamma, self.reduction, module_dim=1
            )
        q = q_on.gather(-1, actions_BM.unsqueeze(-1)).squeeze(-1)
        loss = F.smooth_l1_loss(q, y) if self.huber else F.mse_loss(q, y)
        if not acting:
            return loss, q_on.new_empty(0), best.new_empty(0)
        return loss, q_next[b], best[b, :, 0]

    def finish(self) -> torch.Tensor:
        loss, self._loss = self._loss, None
        if loss is None:
            raise RuntimeError("finish() without begin()")
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.grad_clip is not None:
            torch.nn.utils.clip_grad_norm_(self.params, self.grad_clip)
        self.optimizer.step()
        return loss.detach()


class ManualUpdate(_Optimised):
    """The hand-written passes and the fused Adam kernel (see the module docstring)."""

    name = "manual"

    def __init__(
        self, online: BranchingQNetwork, target: BranchingQNetwork, agent: AgentConfig
    ) -> None:

        agent = as_agent_config(agent)
        reason = manual_supports(online)
        if reason is not None:
            raise ValueError(f"agent.engine manual: {reason}; use autograd (or auto)")
        self.grad_clip = agent.grad_clip
        self._on_cpu = next(online.parameters()).device.type == "cpu"
        # made before the passes below cache views of the parameters: FastAdam moves them
        # into one flat tensor
        self.optimizer = FastAdam(list(online.parameters()), agent.lr)
        # the target's parameters laid out the same way, so the update can read a layer's
        # weight and bias as one matrix in both networks (manual_passes.py)
        as_views_of_one_tensor(list(target.parameters()))
        self.passes = ManualPasses(online, target, agent.gamma, agent.loss, agent.target_reduction)

    def begin(self, batch: ReplaySamples) -> Acting:
        # the hand-written passes need no autograd: inference mode skips its dispatch work
        with torch.inference_mode():
            acting = self.passes.forward(
                batch.obs_BI, batch.next_obs_BI, batch.act_obs_1I, batch.rows
            )
            self.passes.loss(batch.actions_BM, batch.rewards_B, batch.terminated_B)
        return acting

    def finish(self) -> torch.Tensor:
        with torch.inference_mode():
            loss, grads = self.passes.backward()
        if self.grad_clip is not None:
            self._clip(self.passes.flat, self.grad_clip)
        self.optimizer.step(grads, self.passes.flat)
        return loss

    def _clip(self, flat: torch.Tensor, max_norm: float) -> None:
        """Global-norm clipping over the flat gradient buffer, skipping the rescale when
        the norm is within bounds (``clip_grad_norm_`` always rescales; the branch is free
        on CPU). The norm comes from one BLAS dot product."""
        if self._on_cpu:
            squared = float(torch.dot(flat, flat))
            norm = math.sqrt(squared) if math.isfinite(squared) else float(flat.norm())
            if norm > max_norm:
                flat.mul_(max_norm / (norm + 1e-6))
        else:  # no host sync on accelerators
            total = torch.linalg.vector_norm(flat)
            flat.mul_(torch.clamp(max_norm / (total + 1e-6), max=1.0))


def make_update(online: BranchingQNetwork, target: BranchingQNetwork, agent: AgentConfig) -> Update:
    """The update ``agent.engine`` names (:func:`choose_engine`); ``agent.compile`` is the
    autograd update's."""
    agent = as_agent_config(agent)
    name = choose_engine(agent.engine, agent.compile, autograd_only_options(online))
    if name == "autograd":
        return AutogradUpdate(online, target, agent)
    return ManualUpdate(online, target, agent)
