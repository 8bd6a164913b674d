"""A noisy network's effective weights (``mu + sigma * eps``) for the manual update, written in
place into buffers made once.

Why: ``Dense.effective`` (the autograd path's) allocates every layer's noise and effective
weight at every update. The manual update needs no autograd record of them, so it refreshes
fixed buffers instead; and because a 2-D layer's buffer holds its bias as one more row (as the
parameters of a plain network do, see manual_passes.py), a noisy network's passes can run from
fixed_pass.py's prepared products like a plain one's. ``tests/test_update.py`` checks the
result against the autograd reference on every noisy network kind.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from posetsearch.agent.fixed_pass import folded
from posetsearch.agent.network import BranchingQNetwork, Dense, Pair, SoftmaxRows, Weights


class NoisyWeights:
    """The effective weights of ``net`` (a noisy network): :meth:`refresh` writes them for the
    current noise; :attr:`plain` holds them as (weight, bias) pairs, :attr:`folded` with each
    2-D layer's bias as its weight's last row (plain layers: views of the parameters, which
    must then lie end to end, as FastAdam lays them out; None where they do not)."""

    def __init__(self, net: BranchingQNetwork) -> None:
        self.net = net
        self._steps: list[Callable[[], object]] = []
        self.eps: dict[int, torch.Tensor] = {}  # id(layer) -> its weight noise, in its shape
        trunk = [self._dense(layer) for layer in net.trunk]
        first = self._dense(net.first)
        reads = [self._reads(j, r) for j, r in enumerate(net.reads)]
        layers = [self._grouped(layer) for layer in net.layers]
        self.plain = Weights([p for p, _ in trunk], first[0], reads, layers, net.by_level(layers))
        folded = [f for _, f in [*trunk, first]]
        self.folded = (
            None
            if any(f is None for f in folded)
            else Weights(
                [(f, None) for f in folded[:-1]],
                (folded[-1], None),
                reads,
                layers,
                net.by_level(layers),
            )
        )

    def refresh(self) -> None:
        """Write every noisy layer's effective weights for its current noise (its mean
        weights, as ``Dense.effective``, when the network is in eval mode)."""
        if not self.net.training:
            for eps in self.eps.values():
                eps.zero_()
            steps = [s for s in self._steps if not getattr(s, "draws_noise", False)]
        else:
            steps = self._steps
        for step in steps:
            step()

    def _noise_into(self, layer: Dense | SoftmaxRows, eps_out: torch.Tensor) -> torch.Tensor:
        """A buffer that each refresh fills with ``layer``'s factorised weight noise."""
        eps = torch.empty_like(layer.eps_in * eps_out)

        def draw() -> None:
            torch.mul(layer.eps_in, eps_out, out=eps)

        draw.draws_noise = True  # type: ignore[attr-defined]
        self._steps.append(draw)
        self.eps[id(layer)] = flat = eps.view(layer.weight.shape)
        return flat

    def _dense(self, layer: Dense) -> tuple[Pair, torch.Tensor | None]:
        """A trunk or first layer: its (weight, bias) and, when 2-D, the same as one folded
        (I + 1, O) tensor."""
        w, b = layer.weight.detach(), layer.bias.detach()
        if layer.groups:  # one trunk per module (independent): stacked, never folded
            return self._grouped(layer), None
        if not layer.noisy:
            return (w, b), folded(w, b)
        buf = torch.empty((w.shape[0] + 1, w.shape[1]), device=w.device, dtype=w.dtype)
        w_eff, b_eff = buf[:-1], buf[-1]
        eps = self._noise_into(layer, layer.eps_out)
        sigma = layer.sigma_weight.detach()
        self._steps.append(lambda: torch.addcmul(w, sigma, eps, out=w_eff))
        sigma_b = getattr(layer, "sigma_bias", None)
        if sigma_b is None:  # the authors' noisy layers: plain biases
            self._steps.append(lambda: b_eff.copy_(b))
        else:
            eps_b, sb = layer.eps_out.view(b.shape), sigma_b.detach()
            self._steps.append(lambda: torch.addcmul(b, sb, eps_b, out=b_eff))
        return (w_eff, b_eff), buf

    def _grouped(self, layer: Dense) -> Pair:
        """A stacked (G, I, O) layer of the modules."""
        w, b = layer.weight.detach(), layer.bias.detach()
        if not layer.noisy:
            return w, b
        w_eff = torch.empty_like(w)
        eps = self._noise_into(layer, layer.eps_out)
        sigma = layer.sigma_weight.detach()
        self._steps.append(lambda: torch.addcmul(w, sigma, eps, out=w_eff))
        sigma_b = getattr(layer, "sigma_bias", None)
        if sigma_b is None:
            return w_eff, b
        b_eff, sb, eps_b = torch.empty_like(b), sigma_b.detach(), layer.eps_out
        self._steps.append(lambda: torch.addcmul(b, sb, eps_b, out=b_eff))
        return w_eff, b_eff

    def _reads(self, j: int, rows: SoftmaxRows) -> torch.Tensor:
        """The rows through which the modules below level ``j`` read its softmax."""
        w = rows.weight.detach()
        if not rows.noisy:
            return w
        w_eff = torch.empty_like(w)
        eps = self._noise_into(rows, self.net.first.eps_out[:, self.net.level_offsets[j + 1] :])
        sigma = rows.sigma_weight.detach()
        self._steps.append(lambda: torch.addcmul(w, sigma, eps, out=w_eff))
        return w_eff
