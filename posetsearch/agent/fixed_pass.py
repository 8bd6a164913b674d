"""The update's passes over a fixed number of rows, every buffer and view made once.

Why: the update runs the same passes every step (online over ``2B + 1`` rows, target over ``B``, the
online pass's backward over ``B``), and at the paper's sizes the per-step Python work of a pass
(slicing, allocating its outputs, choosing a branch per level, collecting what the backward pass
reads) is a large part of it (docs/development-record.md and benchmarks/bench_train.py have the
measurements). Made once, a pass is a list of calls on tensors that already exist: the same
products, in the same order, into buffers that stay. What the backward pass reads lives in those
buffers until the next pass overwrites them, so a pass must finish its backward before it runs again
(the update's order).

For weights whose biases ride in their last row (manual_passes.py's fold; a noisy network's
effective weights are such buffers, noisy_weights.py): the input and every trunk
layer's output end in a column of ones. :func:`~posetsearch.agent.network.forward_pass` and
manual_passes.py's general backward are the references: ``tests/test_fixed_pass.py`` checks every
output of a pass equals forward_pass's (to rounding: the folded biases are summed in another
order) and ``tests/test_manual_passes.py`` checks the gradients against autograd.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial as bound  # a step: the call with its arguments bound

import torch

from posetsearch.agent.network import BranchingQNetwork, ForwardPass, Weights


def folded(w: torch.Tensor, b: torch.Tensor) -> torch.Tensor | None:
    """``w`` ``(I, O)`` with ``b`` as one more row, ``(I + 1, O)``, as a view: possible when ``b``
    follows ``w`` in memory (the flat gradient buffer; parameters FastAdam made views of one
    tensor). None otherwise."""
    if w.dim() != 2 or not (w.is_contiguous() and b.is_contiguous()):
        return None
    same = w.untyped_storage().data_ptr() == b.untyped_storage().data_ptr()
    if not same or b.storage_offset() != w.storage_offset() + w.numel():
        return None
    return w.as_strided((w.shape[0] + 1, w.shape[1]), (w.shape[1], 1))


#: A product over at most this many observation inputs (the first trunk layer's, forward and
#: weight gradient) runs on one thread: MKL's two threads ran these thin products slower than
#: one on this project's AMD machine, in the training loop (docs/development-record.md has the
#: A/B); the results are bit-identical, as the threads split rows, not sums.
FEW_INPUTS = 32


def on_one_thread(step: Callable[[], object]) -> Callable[[], object]:
    """``step`` with torch's intra-op threads set to one while it runs."""

    def run() -> None:
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            step()
        finally:
            torch.set_num_threads(threads)

    return run


def _thin(inputs: torch.Tensor) -> bool:
    """Whether a product over ``inputs``'s columns (with the ones column) should run on one
    thread (:data:`FEW_INPUTS`)."""
    return inputs.device.type == "cpu" and inputs.shape[-1] <= FEW_INPUTS


class FixedPass:
    """``net``'s pass with ``weights`` over the rows of :attr:`inputs` ``(N, I + 1)`` (the
    observations, then a column of ones; give ``inputs`` to share another pass's buffer).
    :meth:`run` returns the same :class:`ForwardPass` every time, its tensors refilled."""

    def __init__(
        self,
        net: BranchingQNetwork,
        weights: Weights,
        n: int,
        obs_dim: int,
        device: torch.device,
        dtype: torch.dtype = torch.float32,
        inputs: torch.Tensor | None = None,
    ) -> None:
        if net.independent or not weights.trunk:
            raise ValueError("a fixed pass needs one shared trunk")
        if any(bias is not None for _, bias in [*weights.trunk, weights.first]):
            raise ValueError("a fixed pass needs the biases folded into the weights")

        def ones(rows: int, cols: int) -> torch.Tensor:
            return torch.ones((rows, cols), device=device, dtype=dtype)

        def empty(*shape: int) -> torch.Tensor:
            return torch.empty(shape, device=device, dtype=dtype)

        if inputs is not None and tuple(inputs.shape) != (n, obs_dim + 1):
            raise ValueError(f"inputs of shape {tuple(inputs.shape)}, expected {(n, obs_dim + 1)}")
        self.inputs = ones(n, obs_dim + 1) if inputs is None else inputs
        self._obs = self.inputs[:, :-1]
        steps: list[Callable[[], object]] = []
        out = ForwardPass(mids=[[] for _ in weights.layers[1:]])
        h = self.inputs
        for w, _ in weights.trunk:  # the output keeps its column of ones (relu(1) = 1)
            out.trunk_inputs.append(h)
            buf = ones(n, w.shape[1] + 1)
            product = bound(torch.mm, h, w, out=buf[:, :-1])
            steps += [on_one_thread(product) if h is self.inputs and _thin(h) else product]
            steps.append(buf.relu_)
            h = buf
        out.trunk_out = h
        first = out.first_all = empty(n, weights.first[0].shape[1])
        steps.append(bound(torch.mm, h, weights.first[0], out=first))
        q_all = out.q_all = empty(net.m, n, net.k)
        mids = [empty(net.m, n, w.shape[-1]) for w, _ in weights.layers[:-1]]
        out.mids = [[mid] for mid in mids]
        hidden, width = bool(weights.layers), net.first_width
        n_levels = len(net.level_sizes)
        levels = zip(net.level_offsets, net.level_sizes, weights.level_layers, strict=True)
        for j, (off, m_j, level_layers) in enumerate(levels):
            z = first[:, off * width : (off + m_j) * width]
            if hidden:
                steps.append(z.relu_)
            q = q_all[off : off + m_j]
            if level_layers and level_layers[0][0].dim() == 2:  # one module, one further layer
                (w, bias) = level_layers[0]
                steps.append(bound(torch.addmm, bias, z, w, out=q[0]))
            else:
                x = z.view(n, m_j, -1).transpose(0, 1)
                for i, (w, bias) in enumerate(level_layers):
                    last = i == len(level_layers) - 1
                    y = q if last else mids[i][off : off + m_j]
                    steps.append(bound(torch.baddbmm, bias, x, w, out=y))
                    if not last:
                        steps.append(y.relu_)
                    x = y
                if not level_layers:  # no hidden layer: the Q-vectors are `first`'s
                    steps.append(bound(q.copy_, x))
            if net.level_padded[j]:
                steps.append(bound(q.masked_fill_, net.pad_mask[off : off + m_j], float("-inf")))
            if j < n_levels - 1:  # every level below reads this level's softmax (n, M_j * K)
                soft = empty(n, m_j * net.k)
                if m_j == 1:
                    steps.append(bound(torch.softmax, q[0], -1, out=soft))
                else:
                    probs = empty(m_j, n, net.k)
                    steps.append(bound(torch.softmax, q, -1, out=probs))
                    steps.append(bound(soft.view(n, m_j, net.k).copy_, probs.transpose(0, 1)))
                out.softs.append(soft)
                below = first[:, (off + m_j) * width :]
                steps.append(bound(below.addmm_, soft, weights.reads[j]))
        self.result = out
        self._steps = steps

    def run(self, obs: torch.Tensor | None = None) -> ForwardPass:
        """The pass over ``obs`` ``(N, I)``, copied into :attr:`inputs`; with None, over what
        :attr:`inputs` already holds (a buffer shared with another pass)."""
        if obs is not None:
            self._obs.copy_(obs)
        for step in self._steps:
            step()
        return self.result


_relu_grad_into = torch.ops.aten.threshold_backward.grad_input  # ReLU's backward, out= form


class FixedBackward:
    """The backward pass of a :class:`FixedPass` over its first ``b`` rows (the batch's
    ``s``), made once like the pass: from the gradient at the Q-vectors, which
    :meth:`run` scatters into a buffer, every layer's gradient into the given views of the
    flat gradient buffer, in manual_passes.py's order (its ``_backward_head`` and
    ``_backward_trunk`` are the reference, for every other kind of network).

    ``slots``: per trunk layer and for the first layer the folded weight's gradient, per
    level above the last its ``reads`` gradient, per further layer its (weight, bias)
    gradients."""

    def __init__(
        self,
        net: BranchingQNetwork,
        weights: Weights,
        fwd: ForwardPass,
        b: int,
        trunk_slots: list[torch.Tensor],
        first_slot: torch.Tensor,
        reads_slots: list[torch.Tensor],
        layer_slots: list[tuple[torch.Tensor, torch.Tensor]],
    ) -> None:
        device, dtype = first_slot.device, first_slot.dtype

        def empty(*shape: int) -> torch.Tensor:
            return torch.empty(shape, device=device, dtype=dtype)

        m, k, width = net.m, net.k, net.first_width
        self.dz = dz = empty(m, b, k)  # the gradient at every module's Q-vectors
        steps: list[Callable[[], object]] = []
        first_BF = fwd.first_all[:b]
        first_BMH = first_BF.view(b, m, -1)
        for i in range(len(weights.layers) - 1, -1, -1):
            w = weights.layers[i][0]
            h_MBH = fwd.mid(i - 1)[:, :b] if i else first_BMH.transpose(0, 1)
            gw, gb = layer_slots[i]
            steps.append(bound(torch.bmm, h_MBH.transpose(1, 2), dz, out=gw))
            steps.append(bound(torch.sum, dz, 1, keepdim=True, out=gb))
            dh = empty(m, b, w.shape[1])
            steps.append(bound(torch.bmm, dz, w.transpose(1, 2), out=dh))
            if i:
                dz = empty(m, b, w.shape[1])
                steps.append(bound(_relu_grad_into, dh, h_MBH, 0, grad_input=dz))
            else:  # into the wide layout (B, M*H) the first layer's product takes
                wide = empty(b, m, w.shape[1])
                steps.append(
                    bound(_relu_grad_into, dh.transpose(0, 1), first_BMH, 0, grad_input=wide)
                )
                dz = wide.view(b, -1)
        if not weights.layers:  # no hidden layer: the Q-vectors are the wide first layer
            wide = empty(b, m * k)
            steps.append(bound(wide.view(b, m, k).copy_, dz.transpose(0, 1)))
            dz = wide
        steps.append(bound(torch.mm, fwd.trunk_out[:b].t(), dz, out=first_slot))
        offsets = zip(net.level_offsets[1:], fwd.softs, reads_slots, strict=True)
        for off, soft, gw in offsets:  # the rows through which the modules below read
            steps.append(bound(torch.mm, soft[:b].t(), dz[:, off * width :], out=gw))
        w_first = weights.first[0]
        dh = empty(b, w_first.shape[0] - 1)
        steps.append(bound(torch.mm, dz, w_first[:-1].t(), out=dh))
        outputs = [*fwd.trunk_inputs[1:], fwd.trunk_out]
        for i in range(len(weights.trunk) - 1, -1, -1):
            out = outputs[i][:b, :-1]  # its column of ones is no unit's: no gradient
            dz = empty(*out.shape)
            steps.append(bound(_relu_grad_into, dh, out, 0, grad_input=dz))
            inputs = fwd.trunk_inputs[i][:b]
            product = bound(torch.mm, inputs.t(), dz, out=trunk_slots[i])
            steps.append(on_one_thread(product) if i == 0 and _thin(inputs) else product)
            if i:
                w = weights.trunk[i][0]
                dh = empty(b, w.shape[0] - 1)
                steps.append(bound(torch.mm, dz, w[:-1].t(), out=dh))
        self._steps = steps

    def run(self, a_MB1: torch.Tensor, d_qsa: torch.Tensor) -> None:
        """Every gradient, from ``d_qsa`` ``(M, B, 1)`` at the played bins ``a_MB1``."""
        self.dz.zero_().scatter_(-1, a_MB1, d_qsa)
        for step in self._steps:
            step()
