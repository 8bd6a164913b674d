"""The Double DQN loss's gradients written out by hand, into one flat buffer.

Why by hand: at the paper's sizes (batch 64, trunk 512-256) autograd's graph building and
engine work cost about as much per operation as the small matmuls themselves. Written out, the
backward pass is the few products the network needs, because the modules' inputs from the
levels above are detached (METHOD.md 2): the only gradient that crosses levels is the
trunk's. Doing it by hand also lets the online network's passes over ``s`` and ``s'`` share
each matmul (one product over ``2B`` rows; only the ``s`` rows are carried back) and lets
every gradient be written in place into one flat buffer, so that global-norm clipping is one
reduction instead of one per tensor. The forward pass is the network's own
(:func:`~posetsearch.agent.network.forward_pass`, given detached weights), so the two cannot
drift apart. ``tests/test_grads.py`` checks loss and gradients against autograd through the
network: every structure kind, noisy layers, unequal bins, no trunk or no module hidden
layer, both losses and both target reductions.

Shape letters: B batch, N rows (2B for the online pass), M modules, K bins.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from .network import (
    BranchingQNetwork,
    Dense,
    ForwardPass,
    LayerWeights,
    Pair,
    forward_pass,
    pad_bins,
)
from .targets import double_dqn_targets

_threshold_backward = torch.ops.aten.threshold_backward  # ReLU's backward, as autograd's


def _detached(pair: Pair) -> Pair:
    return pair[0].detach(), pair[1].detach()


def _layer_grads(x: torch.Tensor, dz: torch.Tensor, out: Pair) -> None:
    """Weight and bias gradients of ``x @ W + b`` (or its grouped form) into ``out``."""
    gw, gb = out
    if gw.dim() == 3:
        torch.bmm(x.transpose(1, 2), dz, out=gw)
        torch.sum(dz, 1, keepdim=True, out=gb)
    else:
        torch.mm(x.t(), dz, out=gw)
        torch.sum(dz, 0, out=gb)


def _input_grad(dz: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    return torch.bmm(dz, w.transpose(1, 2)) if w.dim() == 3 else dz @ w.t()


class HandWrittenUpdate:
    """``forward`` then ``backward`` give the loss and every gradient of ``online``'s
    parameters, as views into :attr:`flat` in ``online.parameters()`` order; the agent can
    act between the two phases."""

    def __init__(
        self,
        online: BranchingQNetwork,
        target: BranchingQNetwork,
        gamma: float,
        loss: str,
        reduction: str,
    ) -> None:
        self.online, self.target = online, target
        self.gamma, self.huber, self.reduction = gamma, loss == "huber", reduction
        order = [i for level in online.levels_idx for i in level]
        self.level_order = torch.tensor(order, device=online.to_index.device)
        self.identity_order = order == list(range(online.m))
        self.splits = [len(level) for level in online.levels_idx]
        self.has_trunk = len(online.trunk) > 0
        self.layers: list[Dense] = [*online.trunk, *(x for lv in online.levels for x in lv.layers)]
        self.noisy = any(layer.noisy for layer in self.layers)
        params = [
            p
            for layer in self.layers
            for p in (layer.weight, layer.bias)
            + ((layer.sigma_weight, layer.sigma_bias) if layer.noisy else ())
        ]
        if [id(p) for p in params] != [id(p) for p in online.parameters()]:
            raise ValueError("the network's parameters are not in the order this update expects")
        p0 = params[0]
        self.flat = torch.zeros(sum(p.numel() for p in params), device=p0.device, dtype=p0.dtype)
        self.grads: list[torch.Tensor] = []
        offset = 0
        for p in params:
            self.grads.append(self.flat[offset : offset + p.numel()].view(p.shape))
            offset += p.numel()
        # per layer: (weight grad, bias grad) and, for noisy layers, the sigmas' grads
        self._slots: list[tuple[Pair, Pair | None]] = []
        i = 0
        for layer in self.layers:
            mu = (self.grads[i], self.grads[i + 1])
            sigma = (self.grads[i + 2], self.grads[i + 3]) if layer.noisy else None
            self._slots.append((mu, sigma))
            i += 4 if layer.noisy else 2
        self._trunk_slots = self._slots[: len(online.trunk)]
        level_slots, i = [], len(online.trunk)
        for level in online.levels:
            level_slots.append(self._slots[i : i + len(level.layers)])
            i += len(level.layers)
        self._level_slots = level_slots
        self._fixed: dict[int, LayerWeights] = {}
        if not self.noisy:
            self._fixed = {id(net): self._weights(net) for net in (online, target)}

    # -- forward --------------------------------------------------------------------------

    def _weights(self, net: BranchingQNetwork) -> LayerWeights:
        """``net``'s effective weights (noise applied): the trunk's, then per level. Without
        noise they are detached views of the parameters, made once (optimiser steps and
        ``load_state_dict`` write the parameters in place)."""
        cached = self._fixed.get(id(net))
        if cached is not None:
            return cached
        with torch.no_grad():  # the noisy weights, as plain tensors: no autograd records
            trunk, levels = net.layer_weights()
        if self.noisy:
            return trunk, levels
        return [_detached(p) for p in trunk], [[_detached(p) for p in lv] for lv in levels]

    # -- the update -----------------------------------------------------------------------

    def forward(
        self,
        obs_BI: torch.Tensor,
        next_obs_BI: torch.Tensor,
        act_obs_1I: torch.Tensor | None = None,
    ) -> torch.Tensor | None:
        """Phase 1: the online pass over ``s``, ``s'`` (and ``act_obs_1I``, the observation the
        agent is about to act on) and the target pass over ``s'``. Returns the online Q
        ``(M, K)`` at ``act_obs_1I`` in module order: acting rides along as one more row of
        the update's matmuls instead of a forward pass of its own."""
        rows = [obs_BI, next_obs_BI] if act_obs_1I is None else [obs_BI, next_obs_BI, act_obs_1I]
        self._w_on = self._weights(self.online)
        self._b = obs_BI.shape[0]
        self._on = forward_pass(self.online, self._w_on, torch.cat(rows))
        self._q_tg = forward_pass(self.target, self._weights(self.target), next_obs_BI).qs
        if act_obs_1I is None:
            return None
        row = 2 * self._b
        if len(self._on.qs) == 1:
            q_MK = self._on.qs[0][:, row]
        else:
            q_MK = torch.cat([pad_bins(q[:, row], self.online.k) for q in self._on.qs])
        return q_MK if self.identity_order else q_MK.index_select(0, self.online.to_index)

    def backward(
        self, actions_BM: torch.Tensor, rewards_B: torch.Tensor, terminated_B: torch.Tensor
    ) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """Phase 2, after :meth:`forward`: the loss and every gradient (views of ``flat``)."""
        online, b, on, q_tg = self.online, self._b, self._on, self._q_tg
        q_on = on.qs
        # Double DQN value at s' per module, in level order (levels padded to K for the cat)
        if len(q_on) > 1:
            q_next = torch.cat([pad_bins(q[:, b : 2 * b], online.k) for q in q_on])
            q_next_tg = torch.cat([pad_bins(q, online.k) for q in q_tg])
        else:
            q_next, q_next_tg = q_on[0][:, b : 2 * b], q_tg[0]
        y_MB = double_dqn_targets(
            q_next, q_next_tg, rewards_B, terminated_B, self.gamma, self.reduction, module_dim=0
        )
        a_MB1 = actions_BM.t() if self.identity_order else actions_BM.t()[self.level_order]
        a_MB1 = a_MB1.unsqueeze(-1)
        if len(q_on) > 1:
            a_levels = a_MB1.split(self.splits)
            q_sa = torch.cat([q[:, :b].gather(-1, a) for q, a in zip(q_on, a_levels, strict=True)])
        else:
            a_levels, q_sa = (a_MB1,), q_on[0][:, :b].gather(-1, a_MB1)
        y_MB1 = y_MB.unsqueeze(-1)
        diff = q_sa - y_MB1
        if self.huber:
            loss = F.smooth_l1_loss(q_sa, y_MB1)
            d_qsa = diff.clamp_(-1.0, 1.0).mul_(1.0 / diff.numel())
        else:
            loss = F.mse_loss(q_sa, y_MB1)
            d_qsa = diff.mul_(2.0 / diff.numel())
        d_levels = d_qsa.split(self.splits) if len(q_on) > 1 else (d_qsa,)
        w_on = self._w_on
        d_trunk = self._backward_levels(b, w_on[1], on, a_levels, d_levels)
        self._backward_trunk(b, w_on[0], on.trunk_inputs, on.level_inputs[0][0], d_trunk)
        self._sigma_grads()
        self._on = self._q_tg = None  # the activations are not kept between updates
        return loss, self.grads

    def _backward_levels(
        self,
        b: int,
        weights: list[list[Pair]],
        on: ForwardPass,
        a_levels: tuple[torch.Tensor, ...],
        d_levels: tuple[torch.Tensor, ...],
    ) -> torch.Tensor | None:
        """Each level's gradients; returns the gradient at the trunk's output (summed over
        levels: the part of each level's input that is the trunk)."""
        d_trunk, t = None, self.online.trunk_out
        levels = zip(
            self.online.levels,
            weights,
            self._level_slots,
            on.level_inputs,
            on.level_feats,
            on.qs,
            a_levels,
            d_levels,
            strict=True,
        )
        for level, level_weights, slots, inputs, feats, q, a, d in levels:
            dz = torch.zeros((q.shape[0], b, q.shape[2]), device=q.device).scatter_(-1, a, d)
            wide = not level.per_module_input
            for i in range(len(level_weights) - 1, 0, -1):
                h = inputs[i]
                if i == 1 and wide:  # the wide first layer's output (N, M*H)
                    h_wide = h[:b]
                    h = h_wide.view(b, level.m, -1).transpose(0, 1)
                else:
                    h = h[:, :b]
                _layer_grads(h, dz, slots[i][0])
                dh = _input_grad(dz, level_weights[i][0])
                if i == 1 and wide:  # ReLU's backward in the contiguous wide layout
                    dz = _threshold_backward(dh.transpose(0, 1).reshape(b, -1), h_wide, 0)
                else:
                    dz = _threshold_backward(dh, h, 0)
            w0, x = level_weights[0][0], inputs[0]
            if wide:
                if len(level_weights) == 1:
                    dz = dz.transpose(0, 1).reshape(b, -1)
                x, w0 = x[:b], w0[:t]
            else:
                x = x[:, :b]
            (gw, gb), _ = slots[0]
            if feats is not None:  # the first layer's rows for the trunk, then the softmaxes
                _layer_grads(x, dz, (gw[:t], gb))
                torch.mm(feats[:b].t(), dz, out=gw[t:])
            else:
                _layer_grads(x, dz, (gw, gb))
            if self.has_trunk:
                dx = _input_grad(dz, w0)
                d_trunk = dx if d_trunk is None else d_trunk.add_(dx)
        return d_trunk

    def _backward_trunk(
        self,
        b: int,
        weights: list[Pair],
        trunk_inputs: list[torch.Tensor],
        trunk_output: torch.Tensor,
        dh: torch.Tensor | None,
    ) -> None:
        outputs = [*trunk_inputs[1:], trunk_output]
        grouped = self.online.independent
        for i in range(len(trunk_inputs) - 1, -1, -1):
            out, x = outputs[i], trunk_inputs[i]
            out, x = (out[:, :b], x[:, :b]) if grouped else (out[:b], x[:b])
            dz = _threshold_backward(dh, out, 0)
            _layer_grads(x, dz, self._trunk_slots[i][0])
            if i:
                dh = _input_grad(dz, weights[i][0])

    def _sigma_grads(self) -> None:
        """Noisy layers: d(mu + sigma eps)/d sigma = eps."""
        for layer, ((gw, gb), sigma) in zip(self.layers, self._slots, strict=True):
            if sigma is not None:
                eps_w, eps_b = layer.noise()
                torch.mul(gw, eps_w, out=sigma[0])
                torch.mul(gb, eps_b, out=sigma[1])
