"""The branching Q-network: a trunk and action modules grouped by level (docs/concepts.md
section 2).

Shape letters: N rows, M modules, K bins (padded to the largest), I input, H hidden, F softmax
inputs.

A module of a lower level reads the trunk's output and the detached softmax of every module
above. The modules' parameters are stacked over all modules in level order (top first)
rather than kept per level, because most of a module's work does not depend on its level:
- ``first``: every module's first-layer rows for the trunk's output, side by side
  ``(t, M*H)``: one product serves the modules of every level (grouped ``(M, t, H)`` when each
  module has its own trunk);
- ``reads``: per level above the last, the first-layer rows through which every module
  below reads that level's softmax, ``(M_j*K, M_below*H)``; the bias is in ``first``;
- ``layers``: each further layer of every module, grouped ``(M, H_in, H_out)``.
A pass is then one product for the trunk's part of every first layer, and per level one
``baddbmm`` per further layer on its rows (views) and, above the last, one product that adds
its softmax to the first layers of every module below. The hand-written backward pass
(manual_passes.py) runs every layer for all modules at once.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import nn

from posetsearch.agent.config import NetworkConfig

Pair = tuple[torch.Tensor, torch.Tensor]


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
    ``noisy_bias=False`` keeps the bias plain (the authors' noisy layers: weights only).
    """

    def __init__(
        self,
        fan_in: int,
        fan_out: int,
        groups: int = 0,
        noisy: bool = False,
        sigma0: float = 0.4,
        blocks: int = 1,
        noisy_bias: bool = True,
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
            if noisy_bias:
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
        sigma_b = getattr(self, "sigma_bias", None)
        bias = self.bias if sigma_b is None else self.bias + sigma_b * eps_b
        return self.weight + self.sigma_weight * eps_w, bias

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.noisy and self.training:
            w, b = self.effective()
        else:  # the hot path of plain DDQN and of acting greedily: no extra call
            w, b = self.weight, self.bias
        if self.groups:
            return torch.baddbmm(b, x, w)
        return torch.addmm(b, x, w) if x.dim() == 2 else x @ w + b


class SoftmaxRows(nn.Module):
    """The first-layer rows through which every module below a level reads its softmax: a
    weight only (the bias is the ``first`` layer's). ``fan_ins`` gives each reading module's
    whole fan-in, for its initialisation. Noisy, it draws its own input noise and shares the
    reading modules' output noise with ``first``, so each module's first layer is one
    factorised noisy layer over its whole input, as if its rows were one matrix."""

    def __init__(
        self, rows: int, fan_ins: Sequence[int], hidden: int, noisy: bool, sigma0: float
    ) -> None:
        super().__init__()
        m = len(fan_ins)
        self.noisy, self.m = noisy, m
        bounds = torch.tensor([1.0 / math.sqrt(f) for f in fan_ins]).repeat_interleave(hidden)
        weight = (2 * torch.rand(rows, m * hidden) - 1) * bounds
        self.weight = nn.Parameter(weight)
        if noisy:
            self.sigma_weight = nn.Parameter((sigma0 * bounds).expand(rows, -1).clone())
            self.register_buffer("eps_in", torch.zeros(rows, m, 1), persistent=False)

    def reset_noise(self, generator: torch.Generator | None = None) -> None:
        if self.noisy:
            dev = self.weight.device
            self.eps_in.copy_(_scaled_noise(self.eps_in.shape, generator, dev))

    def noise(self, eps_out: torch.Tensor) -> torch.Tensor:
        """The weight's noise given the reading modules' output noise ``(1, M_below, H)``."""
        return (self.eps_in * eps_out).reshape(self.weight.shape)

    def effective(self, eps_out: torch.Tensor, training: bool) -> torch.Tensor:
        if not (self.noisy and training):
            return self.weight
        return self.weight + self.sigma_weight * self.noise(eps_out)


@dataclass
class Weights:
    """Every layer's effective weights (noise applied), and each level's rows of the further
    layers as views."""

    trunk: list[Pair]
    first: Pair
    reads: list[torch.Tensor]  # per level above the last
    layers: list[Pair]  # stacked over every module, level order
    level_layers: list[list[Pair]]  # per level, its rows of each further layer


class TrunkNorm(nn.Module):
    """LayerNorm over a trunk layer's output, with its own gain and shift per module when
    every module has its own trunk (``groups``). An option only the autograd update trains."""

    def __init__(self, width: int, groups: int = 0) -> None:
        super().__init__()
        shape = (groups, 1, width) if groups else (width,)
        self.weight = nn.Parameter(torch.ones(shape))
        self.bias = nn.Parameter(torch.zeros(shape))
        self.width = width

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return torch.addcmul(self.bias, F.layer_norm(h, (self.width,)), self.weight)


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
        network: NetworkConfig = NetworkConfig(),
        *,
        noisy: bool = False,
        independent: bool = False,
    ) -> None:
        """``network`` gives the shape and options; ``noisy`` (the algorithm's noisy layers)
        and ``independent`` (one trunk per module) come from the algorithm and structure."""
        super().__init__()
        self.config = network
        trunk, module_hidden, sigma0 = network.trunk, network.module_hidden, network.noisy_sigma0
        noisy_trunk, noisy_bias = network.noisy_trunk, network.noisy_bias
        layer_norm, dueling, module_bias = network.layer_norm, network.dueling, network.module_bias
        if dueling and not module_hidden:
            raise ValueError("a dueling head needs a hidden layer in each module")
        flat = [i for level in levels for i in level]
        if sorted(flat) != list(range(len(bins))):
            raise ValueError(f"levels {levels} must partition modules 0..{len(bins) - 1}")
        if independent and len(levels) != 1:
            raise ValueError("an independent structure has one level")
        self.bins = list(bins)
        self.levels_idx = [list(level) for level in levels]
        # ``noisy``: the action modules' layers are noisy; the trunk too with ``noisy_trunk``
        self.independent, self.noisy = independent, noisy
        self.noisy_trunk, self.noisy_bias = noisy and noisy_trunk, noisy and noisy_bias
        self.m, self.k = len(bins), max(bins)
        self.order = flat  # module indices in level order: the stacking order
        self.level_sizes = [len(level) for level in levels]
        self.level_offsets = [sum(self.level_sizes[:j]) for j in range(len(levels))]
        groups = self.m if independent else 0
        sizes = [obs_dim, *trunk]
        t = self.trunk_out = sizes[-1]
        nb = self.noisy_bias
        self.trunk = nn.ModuleList(
            Dense(a, b, groups=groups, noisy=self.noisy_trunk, sigma0=sigma0, noisy_bias=nb)
            for a, b in zip(sizes[:-1], sizes[1:], strict=True)
        )
        head = [*module_hidden, self.k]
        self.first_width = h = head[0]
        if independent:
            self.first = Dense(t, h, groups=self.m, noisy=noisy, sigma0=sigma0, noisy_bias=nb)
        else:
            self.first = Dense(
                t, self.m * h, noisy=noisy, sigma0=sigma0, blocks=self.m, noisy_bias=nb
            )
        # each module's whole fan-in: the trunk's output and the padded softmax of every
        # module above
        fan_ins = [t + self.k * off for off, m_j in self._levels() for _ in range(m_j)]
        self.reads = nn.ModuleList(
            SoftmaxRows(m_j * self.k, fan_ins[off + m_j :], h, noisy, sigma0)
            for off, m_j in list(self._levels())[:-1]
        )
        for j, (off, m_j) in enumerate(self._levels()):
            if j == 0:
                continue
            rows = off * self.k
            # the level's columns of `first` are initialised for its modules' whole fan-in
            bound = 1.0 / math.sqrt(t + rows)
            with torch.no_grad():
                cols = slice(off * h, (off + m_j) * h)
                self.first.weight[:, cols].uniform_(-bound, bound)
                self.first.bias[cols].uniform_(-bound, bound)
                if noisy:
                    self.first.sigma_weight[:, cols].fill_(sigma0 / math.sqrt(t + rows))
                if nb:
                    self.first.sigma_bias[cols].fill_(sigma0 / math.sqrt(t + rows))
        self.layers = nn.ModuleList(
            Dense(a, b, groups=self.m, noisy=noisy, sigma0=sigma0, noisy_bias=nb)
            for a, b in zip(head[:-1], head[1:], strict=True)
        )
        mask = torch.zeros(self.m, 1, self.k, dtype=torch.bool)
        for p, i in enumerate(flat):
            mask[p, 0, bins[i] :] = True
        self.register_buffer("pad_mask", mask, persistent=False)  # level order
        self.level_padded = [bool(mask[off : off + m_j].any()) for off, m_j in self._levels()]
        self.identity_order = flat == list(range(self.m))
        # position in level order of each module index, to restore index order in one gather
        self.register_buffer(
            "to_index", torch.tensor([flat.index(i) for i in range(self.m)]), persistent=False
        )
        # registered last, so the other parameters keep their order (and initial values)
        self.layer_norm = layer_norm
        self.trunk_norms = nn.ModuleList(
            TrunkNorm(b, self.m if independent else 0) for b in (trunk if layer_norm else ())
        )
        # a plain (not noisy) value stream per module from its last hidden layer, level order
        self.dueling = dueling
        self.value = Dense(module_hidden[-1], 1, groups=self.m) if dueling else None
        self._noise: torch.Tensor | None = None
        self._noise_flat()
        # the authors' module layers compute x W with no bias: held at zero, no gradient
        # (autograd: requires_grad off; the manual passes zero their slots, manual_passes.py)
        self.module_bias = module_bias
        if not module_bias:
            with torch.no_grad():
                for bias in self.module_biases():
                    bias.zero_()
                    bias.requires_grad_(False)

    def module_biases(self) -> list[nn.Parameter]:
        """The biases of the action modules' own layers (the first module layer and those
        after it; the trunk's and the dueling value stream's are not the modules')."""
        return [self.first.bias, *(layer.bias for layer in self.layers)]

    def _apply(
        self, fn: Callable[[torch.Tensor], torch.Tensor], recurse: bool = True
    ) -> BranchingQNetwork:
        """A move (``.to``, ``.double()``) gives every buffer a tensor of its own: join the
        noise buffers again at once, before anything (NoisyWeights) keeps a reference."""
        out = super()._apply(fn, recurse)
        self._noise = None
        self._noise_flat()
        return out

    def _levels(self) -> Iterator[tuple[int, int]]:
        """(offset, size) of each level in the stacking order."""
        return zip(self.level_offsets, self.level_sizes, strict=True)

    def layer_weights(self) -> Weights:
        """Every layer's (weight, bias), noise applied in training mode."""
        first = self.first.effective()
        training = self.training
        reads = [
            r.effective(self._below_eps_out(j) if self.noisy else None, training)
            for j, r in enumerate(self.reads)
        ]
        layers = [layer.effective() for layer in self.layers]
        return Weights(
            [layer.effective() for layer in self.trunk], first, reads, layers, self.by_level(layers)
        )

    def by_level(self, layers: list[Pair]) -> list[list[Pair]]:
        """Each level's rows of the stacked further layers (views); a level of one module
        with one further layer gets it as a 2-D product, ``(H, K)`` and ``(1, K)``."""
        if len(self.level_sizes) == 1:
            return [layers]
        return [
            [(layers[0][0][off], layers[0][1][off])]
            if m_j == 1 and len(layers) == 1
            else [(w[off : off + m_j], b[off : off + m_j]) for w, b in layers]
            for off, m_j in self._levels()
        ]

    def _below_eps_out(self, j: int) -> torch.Tensor:
        """The first layer's output noise of every module below level ``j``."""
        return self.first.eps_out[:, self.level_offsets[j + 1] :]

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        inplace = not torch.is_grad_enabled()  # acting and evaluation: no autograd to keep
        fp = forward_pass(self, self.layer_weights(), obs, inplace)
        q_mbk = self._duel(fp) if self.dueling else fp.q()
        if not self.identity_order:
            q_mbk = q_mbk.index_select(0, self.to_index)
        return q_mbk.transpose(0, 1)  # (B, M, K)

    def _duel(self, fp: ForwardPass) -> torch.Tensor:
        """Dueling heads: the Q-vectors the pass computed are each module's advantages A;
        Q = V + A - mean(A) over the module's own bins (padding bins stay -inf)."""
        a_MNK = fp.q()
        if len(self.layers) > 1:
            h_MNH = fp.mid(len(self.layers) - 2)
        elif self.independent:
            h_MNH = fp.first_out()
        else:
            first_NF = fp.first_out()
            h_MNH = first_NF.view(first_NF.shape[0], self.m, -1).transpose(0, 1)
        v_MN1 = _linear(h_MNH, *self.value.effective())
        valid_M1K = ~self.pad_mask
        mean_MN1 = a_MNK.masked_fill(self.pad_mask, 0.0).sum(-1, keepdim=True) / valid_M1K.sum(
            -1, keepdim=True
        )
        return v_MN1 + (a_MNK - mean_MN1)

    def reset_noise(self, generator: torch.Generator | None = None) -> None:
        """New factorised noise for every noisy layer, in one draw: every layer's noise
        buffers are views of one flat tensor, so the update pays for one ``randn`` and one
        ``f(x) = sign(x) sqrt(|x|)`` instead of six small kernels per buffer (each layer's own
        ``reset_noise``, which draws the same distribution, stays for a layer used alone)."""
        flat = self._noise_flat()
        if flat is None:
            return
        torch.randn(flat.shape, generator=generator, out=flat)
        sign = torch.sign(flat)
        flat.abs_().sqrt_().mul_(sign)

    def _noise_flat(self) -> torch.Tensor | None:
        """The one tensor behind every noise buffer, made at construction and after a move
        (``_apply``); ``copy.deepcopy`` keeps the buffers views of the copied tensor."""
        if self._noise is not None:
            return self._noise
        slots = [
            (mod, name)
            for mod in self.modules()
            if isinstance(mod, Dense | SoftmaxRows) and mod.noisy
            for name in ("eps_in", "eps_out")
            if name in mod._buffers
        ]
        if not slots:
            return None
        first = slots[0][0]._buffers[slots[0][1]]
        total = sum(mod._buffers[name].numel() for mod, name in slots)
        flat = torch.empty(total, device=first.device, dtype=first.dtype)
        at = 0
        for mod, name in slots:
            old = mod._buffers[name]
            mod._buffers[name] = flat[at : at + old.numel()].view(old.shape).copy_(old)
            at += old.numel()
        self._noise = flat
        return flat

    def module_views(
        self, index: int, of: Callable[[nn.Module], Sequence[torch.Tensor | None]] | None = None
    ) -> list[torch.Tensor]:
        """Module ``index``'s own entries of every head tensor, as views: its columns of the
        first layer's weight and bias and of every upper level's ``reads``, its rows of the
        further layers. ``of(layer)`` picks the tensors of a layer, weight first then bias (default:
        the parameters; e.g. their sigmas or their ``.grad``)."""
        of = of or (lambda layer: (layer.weight, getattr(layer, "bias", None)))
        p = self.order.index(index)
        j = max(j for j, off in enumerate(self.level_offsets) if off <= p)
        h = self.first_width
        views: list[torch.Tensor] = []
        w, b = of(self.first)  # b is None where a noisy layer's bias is plain
        if self.independent:
            views += [w[p]] if b is None else [w[p], b[p]]
        else:
            views.append(w.view(w.shape[0], self.m, h)[:, p])
            views += [] if b is None else [b.view(self.m, h)[p]]
        for u in range(j):  # its rows for the softmax of each level above
            (wr, _) = of(self.reads[u])
            q = p - self.level_offsets[u + 1]
            views.append(wr.view(wr.shape[0], -1, h)[:, q])
        for layer in self.layers:
            w, b = of(layer)
            views += [w[p]] if b is None else [w[p], b[p]]
        return views

    def module_sigmas(self, index: int) -> list[torch.Tensor]:
        """Every sigma entry of module ``index``'s own noisy layers, weights and (when noisy)
        biases: the union u_sigma of docs/concepts.md section 4
        (``probe.sigma_statistic: union``)."""
        return self.module_views(
            index, lambda layer: (layer.sigma_weight, getattr(layer, "sigma_bias", None))
        )

    def module_layer_sigmas(self, index: int) -> list[torch.Tensor]:
        """Module ``index``'s weight sigmas, one flat tensor per layer of the module: its
        first layer (its columns for the trunk's output and its rows for the softmax of each
        level above, one matrix as in the authors' network) and each further layer. The
        authors' u_sigma takes the std of each and weights them by their sizes."""
        p = self.order.index(index)
        j = max(j for j, off in enumerate(self.level_offsets) if off <= p)
        h = self.first_width
        w = self.first.sigma_weight
        first = [w[p] if self.independent else w.view(w.shape[0], self.m, h)[:, p]]
        for u in range(j):
            wr = self.reads[u].sigma_weight
            first.append(wr.view(wr.shape[0], -1, h)[:, p - self.level_offsets[u + 1]])
        layers = [torch.cat([t.reshape(-1) for t in first])]
        return layers + [layer.sigma_weight[p].reshape(-1) for layer in self.layers]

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
    """One pass of the network: per level its Q and what a backward pass reads. Stacked
    tensors (over all modules, level order) are joined only when asked for, unless the pass
    wrote them in place."""

    level_qs: list[torch.Tensor] = field(default_factory=list)  # per level (M_j, N, K)
    trunk_inputs: list[torch.Tensor] = field(default_factory=list)
    trunk_out: torch.Tensor | None = None  # the first layer's input
    # per level, its first layer's output: wide (N, M_j*H) or grouped (M, N, H)
    firsts: list[torch.Tensor] = field(default_factory=list)
    # per further layer after the next one, per level its input (M_j, N, H)
    mids: list[list[torch.Tensor]] = field(default_factory=list)
    softs: list[torch.Tensor] = field(default_factory=list)  # per level above the last
    q_all: torch.Tensor | None = None  # (M, N, K), when written in place
    first_all: torch.Tensor | None = None  # the first layer's output, when written in place

    def q(self) -> torch.Tensor:
        """Every module's Q-vectors ``(M, N, K)``, level order; padding bins -inf."""
        if self.q_all is not None:
            return self.q_all
        return self.level_qs[0] if len(self.level_qs) == 1 else torch.cat(self.level_qs)

    def first_out(self) -> torch.Tensor:
        if self.first_all is not None:
            return self.first_all
        return self.firsts[0] if len(self.firsts) == 1 else torch.cat(self.firsts, dim=-1)

    def mid(self, i: int) -> torch.Tensor:
        parts = self.mids[i]
        return parts[0] if len(parts) == 1 else torch.cat(parts)


def _linear(x: torch.Tensor, w: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return torch.baddbmm(b, x, w) if w.dim() == 3 else torch.addmm(b, x, w)


def forward_pass(
    net: BranchingQNetwork, weights: Weights, obs: torch.Tensor, inplace: bool = False
) -> ForwardPass:
    """``net``'s pass over ``obs`` (N rows) with the given weights (the parameters, or detached
    views for the hand-written update). The trunk's part of every module's first layer is one
    product; each level above the last adds its softmax's product to the first layers of
    every module below (no concatenation of the trunk's output and the softmaxes: a copy,
    and MKL is slower on an odd fan-in such as 256 + 17). ``inplace`` (no autograd) writes
    those products and the Q-vectors into shared tensors instead of joining them at the end.
    ReLUs run in place on matmul outputs, which autograd does not keep. The update's passes
    run the same products from buffers made once (fixed_pass.py)."""
    # suffixes: N rows, H a layer's width, M modules, F = M x W first-layer units (W each),
    # K bins; with ``independent`` the trunk's h_NH is (M, N, H), one trunk per module
    n = obs.shape[0]
    h_NH = obs.unsqueeze(0).expand(net.m, *obs.shape) if net.independent else obs
    out = ForwardPass(mids=[[] for _ in weights.layers[1:]])
    for i, (w, bias) in enumerate(weights.trunk):
        out.trunk_inputs.append(h_NH)
        h_NH = _linear(h_NH, w, bias).relu_()
        if net.layer_norm:
            h_NH = net.trunk_norms[i](h_NH)
    out.trunk_out = h_NH
    first_NF = _linear(h_NH, *weights.first)
    hidden = bool(weights.layers)
    n_levels = len(net.level_sizes)
    stacked = inplace and n_levels > 1
    if stacked:
        out.first_all = first_NF
        out.q_all = q_MNK = torch.empty((net.m, n, net.k), device=obs.device, dtype=obs.dtype)
    width = net.first_width
    pre_NF = first_NF  # the first layers of this level and every level below, so far
    levels = zip(net.level_offsets, net.level_sizes, weights.level_layers, strict=True)
    for j, (off, m_j, level_layers) in enumerate(levels):
        first_NW = pre_NF if n_levels == 1 else pre_NF[:, : m_j * width]
        if hidden:
            first_NW = first_NW.relu_()
        out.firsts.append(first_NW)
        if level_layers and level_layers[0][0].dim() == 2:  # one module, one further layer
            (w, bias), target = level_layers[0], q_MNK[off] if stacked else None
            q_NK = torch.addmm(bias, first_NW, w, out=target)
            if net.level_padded[j]:
                q_NK = q_NK.masked_fill_(net.pad_mask[off], float("-inf"))
            out.level_qs.append(q_NK if stacked else q_NK.unsqueeze(0))
            if j < n_levels - 1:  # its softmax has the (N, K) layout the levels below read
                soft_NK = torch.softmax(q_NK if stacked else q_NK.detach(), dim=-1)
                out.softs.append(soft_NK)
                below_NF = pre_NF[:, width:]
                pre_NF = (
                    below_NF.addmm_(soft_NK, weights.reads[j])
                    if stacked
                    else torch.addmm(below_NF, soft_NK, weights.reads[j])
                )
            continue
        x_MNH = first_NW if net.independent else first_NW.view(n, m_j, -1).transpose(0, 1)
        for i, (w, bias) in enumerate(level_layers):
            if i:
                out.mids[i - 1].append(x_MNH)
            if stacked and i == len(level_layers) - 1:
                x_MNH = torch.baddbmm(bias, x_MNH, w, out=q_MNK[off : off + m_j])
            else:
                x_MNH = torch.baddbmm(bias, x_MNH, w)
            if i < len(level_layers) - 1:
                x_MNH = x_MNH.relu_()
        if stacked and not level_layers:  # no hidden layer: the Q-vectors are `first`'s
            x_MNH = q_MNK[off : off + m_j].copy_(x_MNH)
        if net.level_padded[j]:
            x_MNH = x_MNH.masked_fill_(net.pad_mask[off : off + m_j], float("-inf"))
        out.level_qs.append(x_MNH)
        if j < n_levels - 1:
            # every level below reads the detached softmax of this level's Q-vectors, as
            # (N, J x K) for this level's J modules
            soft_NJK = torch.softmax(x_MNH.detach(), dim=-1).transpose(0, 1).reshape(n, -1)
            out.softs.append(soft_NJK)
            below_NF = pre_NF[:, m_j * width :]
            if stacked:
                pre_NF = below_NF.addmm_(soft_NJK, weights.reads[j])
            else:
                pre_NF = torch.addmm(below_NF, soft_NJK, weights.reads[j])
    return out
