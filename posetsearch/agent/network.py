"""The branching Q-network: a trunk and action modules grouped by level (METHOD.md section 2).

Shape letters: B batch, M modules, K bins (padded to the largest), I input, H hidden, G groups.

Every module of one level has the same input (the trunk output and the detached softmax of
every module above), so a level runs as one wide matmul for its first layer (two for a lower
level: the trunk's output and the softmax inputs times their row blocks of the weight) and one
batched matmul (``baddbmm``) per further layer: the cost in Python operations grows with the
number of levels, not of modules.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import nn

Pair = tuple[torch.Tensor, torch.Tensor]
LayerWeights = tuple[list[Pair], list[list[Pair]]]  # the trunk's layers, then per level


def _scaled_noise(shape: Sequence[int], generator: torch.Generator | None, device) -> torch.Tensor:
    # Factorised Gaussian noise f(x) = sign(x) sqrt(|x|) (Fortunato et al. 2017, eq. 11).
    x = torch.randn(*shape, generator=generator, device=device)
    return x.sign() * x.abs().sqrt()


class Dense(nn.Module):
    """A linear layer, optionally grouped and optionally noisy.

    - ``groups=0``: ``x_BI @ W_IO + b_O``. ``blocks`` splits the outputs into that many
      modules for the noise only, so each module of a wide first layer draws its own
      factorised noise, as it would as a layer of its own.
    - ``groups=G``: ``x_GBI @ W_GIO + b_G1O``, G independent layers in one ``baddbmm``.

    Noisy weights are ``mu + sigma * eps`` in training mode and ``mu`` in eval mode.
    """

    def __init__(
        self,
        fan_in: int,
        fan_out: int,
        groups: int = 0,
        noisy: bool = False,
        sigma0: float = 0.5,
        blocks: int = 1,
    ) -> None:
        super().__init__()
        if fan_out % blocks:
            raise ValueError("fan_out must be a multiple of blocks")
        self.fan_in, self.fan_out, self.groups, self.noisy, self.blocks = (
            fan_in,
            fan_out,
            groups,
            noisy,
            blocks,
        )
        w_shape = (groups, fan_in, fan_out) if groups else (fan_in, fan_out)
        b_shape = (groups, 1, fan_out) if groups else (fan_out,)
        bound = 1.0 / math.sqrt(fan_in)
        self.weight = nn.Parameter(torch.empty(w_shape).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(b_shape).uniform_(-bound, bound))
        if noisy:
            self.sigma_weight = nn.Parameter(torch.full(w_shape, sigma0 / math.sqrt(fan_in)))
            self.sigma_bias = nn.Parameter(torch.full(b_shape, sigma0 / math.sqrt(fan_in)))
            if groups:
                in_shape, out_shape = (groups, fan_in, 1), (groups, 1, fan_out)
            else:
                in_shape, out_shape = (fan_in, blocks, 1), (1, blocks, fan_out // blocks)
            self.register_buffer("eps_in", torch.zeros(in_shape), persistent=False)
            self.register_buffer("eps_out", torch.zeros(out_shape), persistent=False)

    def reset_noise(self, generator: torch.Generator | None = None) -> None:
        if self.noisy:
            dev = self.weight.device
            self.eps_in.copy_(_scaled_noise(self.eps_in.shape, generator, dev))
            self.eps_out.copy_(_scaled_noise(self.eps_out.shape, generator, dev))

    def noise(self) -> Pair:
        """The current factorised noise of the weight and the bias, in their shapes."""
        eps_w = (self.eps_in * self.eps_out).reshape(self.weight.shape)
        return eps_w, self.eps_out.reshape(self.bias.shape)

    def effective(self) -> Pair:
        if not (self.noisy and self.training):
            return self.weight, self.bias
        eps_w, eps_b = self.noise()
        return self.weight + self.sigma_weight * eps_w, self.bias + self.sigma_bias * eps_b

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.noisy and self.training:
            w, b = self.effective()
        else:  # the hot path of plain DDQN and of acting greedily: no extra call
            w, b = self.weight, self.bias
        if self.groups:
            return torch.baddbmm(b, x, w)
        return torch.addmm(b, x, w) if x.dim() == 2 else x @ w + b

    def sigma_block(self, block: int) -> list[torch.Tensor]:
        """The sigma entries that belong to module ``block`` of this layer."""
        if self.groups:
            return [self.sigma_weight[block], self.sigma_bias[block]]
        h = self.fan_out // self.blocks
        sw = self.sigma_weight.view(self.fan_in, self.blocks, h)[:, block]
        sb = self.sigma_bias.view(self.blocks, h)[block]
        return [sw, sb]


class Level(nn.Module):
    """The layers and padding mask of one level's modules (the pass is :func:`forward_pass`)."""

    def __init__(
        self,
        fan_in: int,
        bins: Sequence[int],
        hidden: Sequence[int],
        per_module_input: bool,
        noisy: bool,
        sigma0: float,
    ) -> None:
        super().__init__()
        m, k = len(bins), max(bins)
        self.m, self.k, self.per_module_input = m, k, per_module_input
        sizes = [*hidden, k]
        layers = []
        if per_module_input:
            layers.append(Dense(fan_in, sizes[0], groups=m, noisy=noisy, sigma0=sigma0))
        else:
            layers.append(Dense(fan_in, m * sizes[0], noisy=noisy, sigma0=sigma0, blocks=m))
        for a, b in zip(sizes[:-1], sizes[1:], strict=True):
            layers.append(Dense(a, b, groups=m, noisy=noisy, sigma0=sigma0))
        self.layers = nn.ModuleList(layers)
        mask = torch.zeros(m, 1, k, dtype=torch.bool)
        for i, b in enumerate(bins):
            mask[i, 0, b:] = True
        self.register_buffer("pad_mask", mask, persistent=False)
        self.padded = bool(mask.any())


class BranchingQNetwork(nn.Module):
    """Trunk + levels of action modules; ``forward(obs_BI) -> q_BMK`` in module-index order.

    ``levels`` holds module indices, top first. A module of level j reads the trunk output and
    ``softmax(q_k)`` of every module k above (detached: no gradient flows into the modules it
    reads). ``softmax(q - min q)`` in the paper equals ``softmax(q)``: softmax ignores shifts.
    ``independent`` gives each module its own trunk (IDDQN; one level only).
    """

    def __init__(
        self,
        obs_dim: int,
        bins: Sequence[int],
        levels: Sequence[Sequence[int]],
        trunk: Sequence[int] = (512, 256),
        module_hidden: Sequence[int] = (128,),
        noisy: bool = False,
        sigma0: float = 0.5,
        independent: bool = False,
    ) -> None:
        super().__init__()
        flat = [i for level in levels for i in level]
        if sorted(flat) != list(range(len(bins))):
            raise ValueError(f"levels {levels} must partition modules 0..{len(bins) - 1}")
        if independent and len(levels) != 1:
            raise ValueError("an independent structure has one level")
        self.bins = list(bins)
        self.levels_idx = [list(level) for level in levels]
        self.independent = independent
        self.m, self.k = len(bins), max(bins)
        groups = self.m if independent else 0
        sizes = [obs_dim, *trunk]
        self.trunk_out = sizes[-1]
        self.trunk = nn.ModuleList(
            Dense(a, b, groups=groups, noisy=noisy, sigma0=sigma0)
            for a, b in zip(sizes[:-1], sizes[1:], strict=True)
        )
        self.levels = nn.ModuleList()
        fan_in = sizes[-1]
        for level in self.levels_idx:
            level_bins = [bins[i] for i in level]
            self.levels.append(Level(fan_in, level_bins, module_hidden, independent, noisy, sigma0))
            fan_in += len(level) * self.k  # the padded softmax of every module above
        order = [i for level in self.levels_idx for i in level]
        self.identity_order = order == list(range(self.m))
        # position in level order of each module index, to restore index order in one gather
        self.register_buffer(
            "to_index", torch.tensor([order.index(i) for i in range(self.m)]), persistent=False
        )

    def layer_weights(self) -> LayerWeights:
        """Every layer's (weight, bias), noise applied in training mode: the trunk's, then
        per level its layers'."""
        return (
            [layer.effective() for layer in self.trunk],
            [[layer.effective() for layer in level.layers] for level in self.levels],
        )

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        qs = forward_pass(self, self.layer_weights(), obs).qs
        q_mbk = qs[0] if len(qs) == 1 else torch.cat([pad_bins(q, self.k) for q in qs])
        if not self.identity_order:
            q_mbk = q_mbk.index_select(0, self.to_index)
        return q_mbk.transpose(0, 1)  # (B, M, K)

    def reset_noise(self, generator: torch.Generator | None = None) -> None:
        for module in self.modules():
            if isinstance(module, Dense):
                module.reset_noise(generator)

    def module_sigmas(self, index: int) -> list[torch.Tensor]:
        """Every sigma entry of module ``index``'s own noisy layers (for u_sigma)."""
        for j, level_idx in enumerate(self.levels_idx):
            if index in level_idx:
                pos = level_idx.index(index)
                return [t for layer in self.levels[j].layers for t in layer.sigma_block(pos)]
        raise IndexError(index)

    def valid_mask(self) -> torch.Tensor | None:
        """(M, K) True where a bin exists; None when every module has K bins."""
        if all(b == self.k for b in self.bins):
            return None
        mask = torch.zeros(self.m, self.k, dtype=torch.bool)
        for i, b in enumerate(self.bins):
            mask[i, :b] = True
        return mask


@dataclass
class ForwardPass:
    """One pass of the network: per-level Q and what a backward pass reads."""

    qs: list[torch.Tensor]  # per level (M_j, N, K_j), padding bins -inf, in level order
    trunk_inputs: list[torch.Tensor]
    # per level, its layers' inputs: the trunk's output, the first layer's output kept wide
    # (N, M*H) when the level's modules share their input, then the later layers' inputs
    level_inputs: list[list[torch.Tensor]] = field(default_factory=list)
    # per level, the softmax of the levels above that it read (None for the top level)
    level_feats: list[torch.Tensor | None] = field(default_factory=lambda: [None])


def _linear(x: torch.Tensor, w: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return torch.baddbmm(b, x, w) if w.dim() == 3 else torch.addmm(b, x, w)


def pad_bins(q: torch.Tensor, k: int) -> torch.Tensor:
    """Pad a level's Q-vectors with -inf to ``k`` bins."""
    if q.shape[-1] == k:
        return q
    return F.pad(q, (0, k - q.shape[-1]), value=float("-inf"))


def forward_pass(net: BranchingQNetwork, weights: LayerWeights, obs: torch.Tensor) -> ForwardPass:
    """``net``'s pass over ``obs`` (N rows) with the given weights (the parameters, or detached
    views for the hand-written update). Each level is one matmul for its first layer and one
    ``baddbmm`` per further layer; a lower level's first layer multiplies the trunk's output
    and the softmax inputs by their own row blocks of its weight, with no concatenation (the
    concatenation costs a copy, and MKL is slower on an odd fan-in such as 256 + 17). ReLUs
    run in place on matmul outputs, which autograd does not keep."""
    n = obs.shape[0]
    h = obs.unsqueeze(0).expand(net.m, *obs.shape) if net.independent else obs
    out = ForwardPass([], [])
    for w, bias in weights[0]:
        out.trunk_inputs.append(h)
        h = _linear(h, w, bias).relu_()
    t = net.trunk_out
    feats: list[torch.Tensor] = []  # per level above: softmax of its Q-vectors (N, M_i*K)
    last = len(net.levels) - 1
    for j, (level, level_weights) in enumerate(zip(net.levels, weights[1], strict=True)):
        (w0, b0), *rest = level_weights
        inputs = [h]
        if j:
            f = feats[0] if j == 1 else torch.cat(feats, dim=1)
            z = torch.addmm(b0, h, w0[:t]).addmm_(f, w0[t:])
            out.level_feats.append(f)
        else:
            z = _linear(h, w0, b0)
        if rest:
            z = z.relu_()
        if not level.per_module_input:
            inputs.append(z)
            z = z.view(n, level.m, -1).transpose(0, 1)
        for i, (w, bias) in enumerate(rest):
            if i or level.per_module_input:
                inputs.append(z)
            z = torch.baddbmm(bias, z, w)
            if i < len(rest) - 1:
                z = z.relu_()
        if level.padded:
            z = z.masked_fill(level.pad_mask, float("-inf"))
        out.qs.append(z)
        out.level_inputs.append(inputs)
        if j < last:
            # lower levels read the detached softmax of this level's Q-vectors
            soft = torch.softmax(pad_bins(z.detach(), net.k), dim=-1)
            feats.append(soft.transpose(0, 1).reshape(n, -1))
    return out
