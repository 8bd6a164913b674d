"""The Double DQN loss's gradients written out by hand, into one flat buffer.

Why by hand: at the paper's sizes (batch 64, trunk 512-256) autograd's graph building and
engine work cost about as much per operation as the small matmuls themselves. Written out, the
backward pass is the few products the network needs, because the modules' inputs from the
levels above are detached (docs/concepts.md section 2): no gradient crosses levels except the
trunk's, so
with the network's parameters stacked over all modules (network.py) every layer's backward
runs for the modules of all levels at once, and the number of levels costs the backward pass
only one product per level above the last (the rows through which the modules below read its
softmax). Doing it by hand also lets the online network's passes over ``s`` and ``s'`` share
each matmul (one product over ``2B`` rows; only the ``s`` rows are carried back) and lets every
gradient be written in place into one flat buffer, so that global-norm clipping is one
reduction instead of one per tensor. With the parameters end to end in one tensor (FastAdam
lays them out so) each 2-D layer's bias (trunk and first layer, plain DDQN) rides in its
weight as one more row, against a column of ones after the layer's input: no product spends a
pass over its output adding the bias, and no bias gradient needs a sum of its own. The forward
pass is the network's own (:func:`~posetsearch.agent.network.forward_pass`, given detached
weights); with the biases folded, the passes and the backward run from buffers made once per
row count (fixed_pass.py). ``tests/test_manual_passes.py`` checks loss and gradients against
autograd through the network: every structure kind, noisy layers, unequal bins, no trunk,
none or two module hidden layers, both losses and both target reductions, in both parameter
layouts.

Shape letters: B batch, N rows (2B for the online pass), M modules, K bins, H hidden.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from posetsearch.agent.fixed_pass import FixedBackward, FixedPass, folded
from posetsearch.agent.network import (
    BranchingQNetwork,
    Dense,
    ForwardPass,
    Pair,
    Weights,
    forward_pass,
)
from posetsearch.agent.noisy_weights import NoisyWeights
from posetsearch.agent.targets import targets_at_argmax

_threshold_backward = torch.ops.aten.threshold_backward  # ReLU's backward, as autograd's


def _detached(pair: Pair) -> Pair:
    return pair[0].detach(), pair[1].detach()


def _layer_grads(x: torch.Tensor, dz: torch.Tensor, out: Pair) -> None:
    """Weight and bias gradients of ``x @ W + b`` (or its grouped form) into ``out`` (the
    folded networks' backward is fixed_pass.py's)."""
    gw, gb = out
    if gw.dim() == 3:
        torch.bmm(x.transpose(1, 2), dz, out=gw)
        torch.sum(dz, 1, keepdim=True, out=gb)
    else:
        torch.mm(x.t(), dz, out=gw)
        torch.sum(dz, 0, out=gb)


def _own_parameters(layer: torch.nn.Module) -> list[torch.nn.Parameter]:
    """A layer's parameters in registration order (weight, bias, then the sigmas)."""
    names = ("weight", "bias", "sigma_weight", "sigma_bias")
    return [p for n in names if isinstance(p := getattr(layer, n, None), torch.nn.Parameter)]


def _input_grad(dz: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    return torch.bmm(dz, w.transpose(1, 2)) if w.dim() == 3 else dz @ w.t()


class ManualPasses:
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
        self.level_order = torch.tensor(online.order, device=online.to_index.device)
        self.has_trunk = len(online.trunk) > 0
        self.noisy = online.noisy
        dense: list[Dense] = [*online.trunk, online.first, *online.layers]
        layers = [*online.trunk, online.first, *online.reads, *online.layers]
        params = [p for layer in layers for p in _own_parameters(layer)]
        if [id(p) for p in params] != [id(p) for p in online.parameters()]:
            raise ValueError("the network's parameters are not in the order this update expects")
        p0 = params[0]
        self.flat = torch.zeros(sum(p.numel() for p in params), device=p0.device, dtype=p0.dtype)
        self.grads: list[torch.Tensor] = []
        offset = 0
        for p in params:
            self.grads.append(self.flat[offset : offset + p.numel()].view(p.shape))
            offset += p.numel()
        grads = iter(self.grads)

        def dense_slots(layer: Dense) -> tuple[Pair, tuple | None]:
            mu = (next(grads), next(grads))
            if not layer.noisy:
                return mu, None
            # the sigmas' slots: the weight's, and the bias's where the bias is noisy
            return mu, (next(grads), next(grads) if hasattr(layer, "sigma_bias") else None)

        # per layer: (weight grad, bias grad) and, for noisy layers, the sigmas' grads
        self._trunk_slots = [dense_slots(layer) for layer in online.trunk]
        self._first_slots = dense_slots(online.first)
        self._reads_slots = [(next(grads), next(grads) if r.noisy else None) for r in online.reads]
        self._layer_slots = [dense_slots(layer) for layer in online.layers]
        # bias-free modules (network.module_bias false): their bias gradients are zeroed
        # after every backward pass, before clipping, so the biases stay at zero through Adam
        self._held_at_zero = (
            []
            if online.module_bias
            else [self._first_slots[0][1], *(slots[0][1] for slots in self._layer_slots)]
        )
        # Every 2-D layer's bias as its weight's last row, and a column of ones after each
        # layer's input (the observations, each trunk layer's output, in the fixed passes'
        # buffers, fixed_pass.py): addmm spends a pass over its output putting the bias there
        # first, which with few inputs costs more than the product itself, and the bias
        # gradients come with the weights'.
        # a noisy network's effective weights live in buffers refreshed in place
        self._noisy = {id(net): NoisyWeights(net) for net in (online, target)} if self.noisy else {}
        self._fold = (
            self.has_trunk
            and not online.independent
            and all(nw.folded is not None for nw in self._noisy.values())
            and all(
                layer.noisy or folded(layer.weight, layer.bias) is not None
                for net in (online, target)
                for layer in (*net.trunk, net.first)
            )
        )
        self._passes: dict[int, tuple[FixedPass, FixedPass, FixedBackward]] = {}  # per row count
        self._scales: dict[int, tuple[torch.Tensor, torch.Tensor]] = {}
        self._pending: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None
        if self._fold:  # the weight gradient's view then holds the bias gradient too

            def folded_slot(slot: tuple[Pair, Pair | None]) -> tuple[Pair, Pair | None]:
                return (folded(*slot[0]), None), slot[1]

            self._trunk_slots = [folded_slot(slot) for slot in self._trunk_slots]
            self._first_slots = folded_slot(self._first_slots)
        slots = [*self._trunk_slots, self._first_slots, *self._layer_slots]
        self._dense = list(zip(dense, slots, strict=True))  # the slots as the update uses them
        self._fixed: dict[int, Weights] = {}
        if not self.noisy:
            self._fixed = {id(net): self._weights(net) for net in (online, target)}

    # -- forward --------------------------------------------------------------------------

    def _weights(self, net: BranchingQNetwork) -> Weights:
        """``net``'s effective weights (noise applied). Without noise they are detached views
        of the parameters, made once (optimiser steps and ``load_state_dict`` write the
        parameters in place); with noise, buffers made once and refreshed here for the
        current noise (noisy_weights.py)."""
        cached = self._fixed.get(id(net))
        if cached is not None:
            return cached
        noisy = self._noisy.get(id(net))
        if noisy is not None:
            noisy.refresh()
            return noisy.folded if self._fold else noisy.plain
        with torch.no_grad():  # the noisy weights, as plain tensors: no autograd records
            w = net.layer_weights()
        layers = [_detached(p) for p in w.layers]
        trunk, first = [_detached(p) for p in w.trunk], _detached(w.first)
        if self._fold:
            trunk = [(folded(*p), None) for p in trunk]
            first = (folded(*first), None)
        return Weights(
            trunk,
            first,
            [r.detach() for r in w.reads],
            layers,
            net.by_level(layers),
        )

    # -- the update -----------------------------------------------------------------------

    def forward(
        self,
        obs_BI: torch.Tensor,
        next_obs_BI: torch.Tensor,
        act_obs_1I: torch.Tensor | None = None,
        rows: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, list[int]] | None:
        """Phase 1: the online pass over ``s``, ``s'`` (and ``act_obs_1I``, the observation the
        agent is about to act on) and the target pass over ``s'``. Returns the online Q
        ``(M, K)`` at ``act_obs_1I`` and its argmax per module, in module order: acting rides
        along as one more row of the update's matmuls (and of the argmax the target takes at
        ``s'``) instead of a forward pass of its own. ``rows``, when given, holds those
        observations already stacked (the replay buffer gathers them so)."""
        if rows is None:
            parts = (
                [obs_BI, next_obs_BI] if act_obs_1I is None else [obs_BI, next_obs_BI, act_obs_1I]
            )
            rows = torch.cat(parts)
        self._w_on = self._weights(self.online)
        self._pending = None  # a loss taken before belongs to an earlier batch
        b = self._b = obs_BI.shape[0]
        if self._fold:  # the passes made once per row count (fixed_pass.py); the target's
            # inputs are the online pass's s' rows
            on_pass, tg_pass, _ = self._fixed_passes(rows.shape[0], b)
            if self.noisy:  # the target's noisy weights for its current noise
                self._weights(self.target)
            self._on, tg = on_pass.run(rows), tg_pass.run()
        else:
            self._on = forward_pass(self.online, self._w_on, rows, inplace=True)
            tg = forward_pass(self.target, self._weights(self.target), next_obs_BI, inplace=True)
        q_on, self._q_tg = self._on.q(), tg.q()
        self._q_on = q_on
        best = q_on[:, b:].argmax(dim=-1, keepdim=True)  # online argmax at s' (and acting's)
        self._best_next = best[:, :b]
        if act_obs_1I is None:
            return None
        q_MK, greedy = q_on[:, 2 * b], best[:, b, 0]
        if self.online.identity_order:  # a copy: the pass's buffer is refilled next update
            q_MK = q_MK.clone()
        else:
            q_MK, greedy = q_MK[self.online.to_index], greedy[self.online.to_index]
        return q_MK, greedy.tolist()

    def _mse_scales(self, diff: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``2 / n`` and ``n / 4`` as 0-dim tensors, kept per ``n``: a Python number is
        wrapped into a tensor and converted at every call."""
        n = diff.numel()
        scales = self._scales.get(n)
        if scales is None:
            scales = self._scales[n] = tuple(
                torch.tensor(v, device=diff.device, dtype=diff.dtype) for v in (2.0 / n, n / 4.0)
            )
        return scales

    def _fixed_passes(self, n: int, b: int) -> tuple[FixedPass, FixedPass, FixedBackward]:
        """The online pass over ``n`` rows, the target pass over its ``s'`` rows (``b`` to
        ``2b``, a view of the online pass's inputs) and the online pass's backward, made on
        first use. The passes own their buffers, so neither overwrites what the backward
        reads."""
        passes = self._passes.get(n)
        if passes is None:
            online, target = self.online, self.target
            dev, dtype, obs_dim = self.flat.device, self.flat.dtype, online.trunk[0].fan_in
            on = FixedPass(online, self._w_on, n, obs_dim, dev, dtype)
            tg = FixedPass(
                target, self._weights(target), b, obs_dim, dev, dtype, inputs=on.inputs[b : 2 * b]
            )
            bwd = FixedBackward(
                online,
                self._w_on,
                on.result,
                b,
                [slot[0][0] for slot in self._trunk_slots],
                self._first_slots[0][0],
                [gw for gw, _ in self._reads_slots],
                [slot[0] for slot in self._layer_slots],
            )
            passes = self._passes[n] = (on, tg, bwd)
        return passes

    def loss(
        self, actions_BM: torch.Tensor, rewards_B: torch.Tensor, terminated_B: torch.Tensor
    ) -> torch.Tensor:
        """After :meth:`forward`: the loss and its gradient at the Q-values played, kept for
        :meth:`backward`. The learner takes it in phase 1, beside the passes it reads, before
        the agent acts: its small operations then find their inputs still in the cache."""
        online, b, q_on = self.online, self._b, self._q_on
        y_MB = targets_at_argmax(
            self._best_next,
            self._q_tg,
            rewards_B,
            terminated_B,
            self.gamma,
            self.reduction,
            module_dim=0,
        )
        a_MB1 = actions_BM.t() if online.identity_order else actions_BM.t()[self.level_order]
        a_MB1 = a_MB1.unsqueeze(-1)
        q_sa = q_on[:, :b].gather(-1, a_MB1)
        y_MB1 = y_MB.unsqueeze(-1)
        diff = q_sa - y_MB1
        if self.huber:
            loss = F.smooth_l1_loss(q_sa, y_MB1)
            d_qsa = diff.clamp_(-1.0, 1.0).mul_(1.0 / diff.numel())
        else:
            to_grad, to_loss = self._mse_scales(diff)
            d_qsa = diff.mul_(to_grad)
            flat_d = d_qsa.view(-1)  # mean squared error from it: one dot product
            loss = torch.dot(flat_d, flat_d).mul_(to_loss)
        self._pending = (loss, a_MB1, d_qsa)
        return loss

    def backward(
        self,
        actions_BM: torch.Tensor | None = None,
        rewards_B: torch.Tensor | None = None,
        terminated_B: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """Phase 2, after :meth:`forward` (and :meth:`loss`, or given its arguments): the
        loss and every gradient (views of ``flat``)."""
        if self._pending is None:
            self.loss(actions_BM, rewards_B, terminated_B)
        (loss, a_MB1, d_qsa), self._pending = self._pending, None
        online, b, on, q_on = self.online, self._b, self._on, self._q_on
        if self._fold:  # made once per row count, like the passes (fixed_pass.py)
            self._passes[q_on.shape[1]][2].run(a_MB1, d_qsa)
            self._sigma_grads()
        else:
            dz = torch.zeros((online.m, b, online.k), device=q_on.device)
            dz.scatter_(-1, a_MB1, d_qsa)
            d_trunk = self._backward_head(b, self._w_on, on, dz)
            self._backward_trunk(b, self._w_on.trunk, on.trunk_inputs, on.trunk_out, d_trunk)
            self._sigma_grads()
        self._on = self._q_on = self._q_tg = None  # the activations are not kept between updates
        for grad in self._held_at_zero:
            grad.zero_()
        return loss, self.grads

    def _backward_head(
        self, b: int, weights: Weights, on: ForwardPass, dz: torch.Tensor
    ) -> torch.Tensor | None:
        """Every module's gradients from ``dz`` at its Q-vectors ``(M, B, K)``, all levels at
        once; returns the gradient at the trunk's output."""
        online = self.online
        wide = not online.independent
        first = on.first_out()  # wide (N, M*H) or grouped (M, N, H)
        n_layers = len(weights.layers)
        for i in range(n_layers - 1, -1, -1):
            if i:
                h_MBH = on.mid(i - 1)[:, :b]
            elif wide:
                h_BF = first[:b]
                h_MBH = h_BF.view(b, online.m, -1).transpose(0, 1)
            else:
                h_MBH = first[:, :b]
            _layer_grads(h_MBH, dz, self._layer_slots[i][0])
            dh = _input_grad(dz, weights.layers[i][0])
            if i == 0 and wide:  # ReLU's backward into the contiguous wide layout (B, M*H):
                # its output takes h_BF's layout, so the transpose costs no copy
                h_BMH = h_BF.view(b, online.m, -1)
                dz = _threshold_backward(dh.transpose(0, 1), h_BMH, 0).reshape(b, -1)
            else:
                dz = _threshold_backward(dh, h_MBH, 0)
        if wide and not n_layers:  # no hidden layer: the Q-vectors are the wide first layer
            dz = dz.transpose(0, 1).reshape(b, -1)
        trunk_BH = on.trunk_out[:b] if wide else on.trunk_out[:, :b]
        _layer_grads(trunk_BH, dz, self._first_slots[0])
        width = online.first_width
        below = zip(online.level_offsets[1:], on.softs, self._reads_slots, strict=True)
        for off, soft, (gw, _) in below:  # the rows through which the modules below read
            torch.mm(soft[:b].t(), dz[:, off * width :], out=gw)
        return _input_grad(dz, weights.first[0]) if self.has_trunk else None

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
            out_BH, in_BH = outputs[i], trunk_inputs[i]
            out_BH, in_BH = (out_BH[:, :b], in_BH[:, :b]) if grouped else (out_BH[:b], in_BH[:b])
            dz = _threshold_backward(dh, out_BH, 0)
            _layer_grads(in_BH, dz, self._trunk_slots[i][0])
            if i:
                dh = _input_grad(dz, weights[i][0])

    def _sigma_grads(self) -> None:
        """Noisy layers: d(mu + sigma eps)/d sigma = eps."""
        if not self.noisy:
            return
        eps = self._noisy[id(self.online)].eps  # the noise this update's passes used
        for layer, ((gw, gb), sigma) in self._dense:
            if sigma is None:  # a plain layer of a noisy network (the trunk, by default)
                continue
            if gb is None:  # folded: the bias gradient is the weight gradient's last row
                gw, gb = gw[:-1], gw[-1]
            torch.mul(gw, eps[id(layer)], out=sigma[0])
            if sigma[1] is not None:
                torch.mul(gb, layer.eps_out.view(gb.shape), out=sigma[1])
        for reads, (gw, sigma_w) in zip(self.online.reads, self._reads_slots, strict=True):
            torch.mul(gw, eps[id(reads)], out=sigma_w)
