"""The Double DQN target per action module (docs/concepts.md section 3)."""

from __future__ import annotations

import torch


def double_dqn_targets(
    q_next_online: torch.Tensor,
    q_next_target: torch.Tensor,
    rewards_B: torch.Tensor,
    terminated_B: torch.Tensor,
    gamma: float,
    reduction: str = "module",
    module_dim: int = 1,
) -> torch.Tensor:
    """Per-module Double DQN targets ``y`` (``reduction='mean'``: Tianshou's BDQ mean).

    The Q-values are ``(B, M, K)`` with ``module_dim=1`` (the network's output) or
    ``(M, B, K)`` with ``module_dim=0`` (the update's own layout); ``y`` drops the K.
    """
    best = q_next_online.argmax(dim=-1, keepdim=True)
    return targets_at_argmax(
        best, q_next_target, rewards_B, terminated_B, gamma, reduction, module_dim
    )


def targets_at_argmax(
    best: torch.Tensor,
    q_next_target: torch.Tensor,
    rewards_B: torch.Tensor,
    terminated_B: torch.Tensor,
    gamma: float,
    reduction: str = "module",
    module_dim: int = 1,
) -> torch.Tensor:
    """:func:`double_dqn_targets` given the online argmax at ``s'`` already taken (``best``,
    the Q-values' shape with K = 1): the update takes it in its forward pass, where the
    acting row shares it."""
    value = q_next_target.gather(-1, best).squeeze(-1)
    if reduction == "mean":
        value = value.mean(dim=module_dim, keepdim=True).expand_as(value)
    if module_dim == 1:
        rewards_B, terminated_B = rewards_B.unsqueeze(1), terminated_B.unsqueeze(1)
    # r + gamma (1 - terminated) value, as one fused op
    return torch.addcmul(rewards_B, 1.0 - terminated_B, value, value=gamma)
