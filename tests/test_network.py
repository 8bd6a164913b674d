"""The level-batched network equals a module-by-module computation, and blocks gradients."""

from __future__ import annotations

import copy

import pytest
import torch
import torch.nn.functional as F
from conftest import branching_net

from posetsearch.agent.network import BranchingQNetwork


def module_by_module(net: BranchingQNetwork, obs: torch.Tensor) -> dict[int, torch.Tensor]:
    """The same weights, computed one module at a time as Eq. 3-4 read: each module's first
    layer over the concatenation of the trunk's output and the softmaxes above."""
    w = net.layer_weights()
    h = obs
    for wt, bt in w.trunk:
        h = F.relu(h @ wt + bt)
    w_first, b_first = w.first
    width = net.first_width
    q, feats = {}, []
    for j, level_idx in enumerate(net.levels_idx):
        x = torch.cat([h, *feats], dim=1)
        for i in level_idx:
            p = net.order.index(i)  # the module's place in the stacked parameters
            cols = slice(p * width, (p + 1) * width)
            rows = [w_first[:, cols]]
            for u in range(j):  # the rows that read each level above
                below = p - sum(net.level_sizes[: u + 1])
                rows.append(w.reads[u][:, below * width : (below + 1) * width])
            z = x @ torch.cat(rows) + b_first[cols]
            for wl, bl in w.layers:
                z = F.relu(z) @ wl[p] + bl[p]
            q[i] = z[:, : net.bins[i]]
        for i in level_idx:
            soft = torch.softmax(q[i] - q[i].min(dim=1, keepdim=True).values, dim=1)
            feats.append(F.pad(soft, (0, net.k - net.bins[i])).detach())
    return q


@pytest.mark.parametrize("module_hidden", [[8, 6], [8], []])
def test_level_batched_equals_module_by_module(module_hidden):
    torch.manual_seed(0)
    net = branching_net(
        7, [5, 5, 3, 4], [[2], [0, 3], [1]], trunk=[16, 12], module_hidden=module_hidden
    )
    obs = torch.randn(9, 7)
    q_BMK = net(obs)
    with torch.no_grad():  # the pass that writes in place, for acting and evaluation
        # same products, but MKL picks its kernel by the output's layout (a view written in
        # place against a new tensor): bit for bit on some CPUs, one rounding apart on others
        torch.testing.assert_close(net(obs), q_BMK, rtol=1e-6, atol=1e-7)
    ref = module_by_module(net, obs)
    for i, b in enumerate(net.bins):
        torch.testing.assert_close(q_BMK[:, i, :b], ref[i], rtol=1e-5, atol=1e-5)
        if b < net.k:
            assert torch.isinf(q_BMK[:, i, b:]).all()


def test_noisy_network_equals_module_by_module_with_its_noise():
    torch.manual_seed(1)
    net = branching_net(5, [4, 4, 4], [[0, 1], [2]], trunk=[8], module_hidden=[6], noisy=True)
    net.reset_noise()
    obs = torch.randn(3, 5)
    ref = module_by_module(net, obs)
    with torch.no_grad():
        in_place = net(obs)
    for i in range(3):
        torch.testing.assert_close(net(obs)[:, i], ref[i], rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(in_place[:, i], ref[i], rtol=1e-5, atol=1e-5)


def test_no_gradient_reaches_a_module_from_the_modules_that_read_it():
    torch.manual_seed(0)
    net = branching_net(4, [3, 3, 3], [[0], [1], [2]], trunk=[8], module_hidden=[5])
    q = net(torch.randn(6, 4))
    for p in net.parameters():
        p.grad = torch.zeros_like(p)
    q[:, 2].sum().backward()  # only the bottom module's output

    def grads(layer):
        return layer.weight.grad, getattr(getattr(layer, "bias", None), "grad", None)

    for upper in (0, 1):  # their entries of every stacked parameter
        for g in net.module_views(upper, grads):
            assert torch.count_nonzero(g) == 0
    assert all(torch.count_nonzero(g) > 0 for g in net.module_views(2, grads))
    assert all(torch.count_nonzero(p.grad) > 0 for p in net.trunk.parameters())


def test_lower_levels_do_read_the_upper_modules():
    torch.manual_seed(0)
    net = branching_net(4, [3, 3], [[0], [1]], trunk=[8], module_hidden=[5])
    obs = torch.randn(2, 4)
    before = net(obs)[:, 1].clone()
    with torch.no_grad():
        net.layers[-1].bias[net.order.index(0)] += 5 * torch.tensor([1.0, -1.0, 0.0])
    after = net(obs)
    assert not torch.allclose(before, after[:, 1])


def test_independent_modules_have_their_own_trunks():
    torch.manual_seed(0)
    net = branching_net(4, [3, 3], [[0, 1]], trunk=[8], module_hidden=[5], independent=True)
    q = net(torch.randn(5, 4))
    q[:, 0].sum().backward()
    w = net.trunk[0].weight.grad
    assert torch.count_nonzero(w[0]) > 0 and torch.count_nonzero(w[1]) == 0


def test_noisy_layers_use_their_mean_in_eval_mode():
    torch.manual_seed(0)
    net = branching_net(4, [3, 3], [[0, 1]], trunk=[8], module_hidden=[5], noisy=True)
    obs = torch.randn(2, 4)
    net.reset_noise()
    noisy = net(obs)
    net.eval()
    mean1 = net(obs)
    net.reset_noise()
    assert torch.equal(mean1, net(obs)) and not torch.allclose(noisy, mean1)


def test_module_sigmas_cover_every_noisy_layer_of_the_module():
    net = branching_net(
        4, [3, 3], [[0, 1]], trunk=[8], module_hidden=[5], noisy=True, noisy_bias=True
    )
    sizes = sum(t.numel() for t in net.module_sigmas(1))
    assert sizes == 8 * 5 + 5 + 5 * 3 + 3


def test_noise_is_on_the_module_weights_only_by_default():
    """The authors' noisy network: plain trunk, noisy module weights, plain biases."""
    net = branching_net(4, [3, 3], [[0], [1]], trunk=[8], module_hidden=[5], noisy=True)
    names = {n for n, _ in net.named_parameters() if "sigma" in n}
    assert names == {"first.sigma_weight", "reads.0.sigma_weight", "layers.0.sigma_weight"}
    assert float(net.first.sigma_weight.detach().flatten()[0]) == pytest.approx(0.4 / 8**0.5)
    every = branching_net(
        4,
        [3, 3],
        [[0], [1]],
        trunk=(8,),
        module_hidden=(5,),
        noisy=True,
        noisy_trunk=True,
        noisy_bias=True,
    )
    assert {"trunk.0.sigma_weight", "trunk.0.sigma_bias", "first.sigma_bias"} <= {
        n for n, _ in every.named_parameters()
    }
    # the module layers' sigmas still perturb the output; the trunk's output stays plain
    obs = torch.randn(3, 4)
    net.reset_noise()
    h_train = net.trunk[0](obs)
    net.eval()
    assert torch.equal(h_train, net.trunk[0](obs))


def _noise_buffers(net: BranchingQNetwork) -> list[torch.Tensor]:
    return [b for name, b in net.named_buffers() if name.endswith(("eps_in", "eps_out"))]


def test_one_draw_refreshes_every_noisy_layer_reproducibly_after_a_copy_or_a_move():
    """The network draws all its layers' noise at once (one flat tensor behind the buffers):
    every buffer must still get new noise, seeded alike, and a copy (the target network) or
    a moved network (``.to``: its buffers become tensors of their own) must draw its own."""

    def net() -> BranchingQNetwork:
        torch.manual_seed(0)
        return branching_net(
            4,
            [3, 3, 2],
            [[0], [1, 2]],
            trunk=(8,),
            module_hidden=(5,),
            noisy=True,
            noisy_trunk=True,
            noisy_bias=True,
        )

    def drawn(n: BranchingQNetwork, seed: int) -> list[torch.Tensor]:
        n.reset_noise(torch.Generator().manual_seed(seed))
        return [b.clone() for b in _noise_buffers(n)]

    online = net()
    first = drawn(online, 1)
    assert len(first) == 2 * 3 + 1  # trunk, first, further layer; the read rows' eps_in
    assert all(b.abs().sum() > 0 for b in first)
    again = drawn(online, 2)
    assert all(not torch.equal(a, b) for a, b in zip(first, again, strict=True))
    assert all(torch.equal(a, b) for a, b in zip(first, drawn(net(), 1), strict=True))
    # f(x) = sign(x) sqrt(|x|) of a standard normal: E f^2 = E|x| = sqrt(2 / pi)
    big = branching_net(16, [17] * 3, [[0], [1], [2]], noisy=True)
    values = torch.cat([b.flatten() for b in drawn(big, 3)])
    assert values.pow(2).mean().item() == pytest.approx((2 / torch.pi) ** 0.5, rel=0.05)

    target = copy.deepcopy(online)
    before = [b.clone() for b in _noise_buffers(online)]
    copied = drawn(target, 4)
    assert all(torch.equal(a, b) for a, b in zip(before, _noise_buffers(online), strict=True))
    assert all(not torch.equal(a, b) for a, b in zip(before, copied, strict=True))
    moved = drawn(net().double(), 5)
    assert all(b.dtype == torch.float64 and b.abs().sum() > 0 for b in moved)
    assert all(torch.equal(a, b) for a, b in zip(moved, drawn(net().double(), 5), strict=True))
