"""The manual update's loss and gradients (ManualPasses) equal autograd's on the same network."""

from __future__ import annotations

import copy

import pytest
import torch
from conftest import autograd_loss_and_grads, branching_net

from posetsearch.agent.adam import as_views_of_one_tensor
from posetsearch.agent.manual_passes import ManualPasses
from posetsearch.agent.network import BranchingQNetwork

# levels, bins, independent, noisy, module hidden, trunk
NETWORKS = {
    "parallel": ([[0, 1, 2]], [17, 17, 17], False, False, (32,), (48, 24)),
    "two-levels-unequal-bins": ([[2, 0], [1]], [5, 7, 3], False, False, (16,), (32, 16)),
    "three-levels-noisy-two-hidden": (
        [[1], [2, 0], [3]],
        [5, 7, 3, 4],
        False,
        True,
        (16, 8),
        (32,),
    ),
    "independent": ([[0, 1, 2]], [5, 7, 3], True, False, (16,), (32, 16)),
    "independent-noisy-no-hidden": ([[0, 1, 2]], [5, 5, 5], True, True, (), (32,)),
    "no-trunk-no-hidden-two-levels": ([[1], [0, 2]], [4, 6, 5], False, False, (), ()),
    "independent-no-trunk": ([[0, 1, 2]], [4, 4, 4], True, False, (8,), ()),
    "sequential-noisy": ([[1], [0]], [4, 4], False, True, (8,), (16,)),
    # the authors' noisy network (plain trunk and biases), the default
    "three-levels-noisy-modules-only": (
        [[1], [2, 0], [3]],
        [5, 7, 3, 4],
        False,
        "modules",
        (16,),
        (32,),
    ),
    "independent-noisy-modules-only": ([[0, 1, 2]], [5, 5, 5], True, "modules", (8,), (16,)),
    "three-levels-two-hidden": ([[1], [2, 0], [3]], [5, 7, 3, 4], False, False, (16, 8), (32,)),
    "two-levels-no-hidden": ([[1], [0, 2]], [4, 6, 5], False, False, (), (16, 12)),
}


def network(name: str, **options: bool) -> BranchingQNetwork:
    """``NETWORKS[name]`` over 7 observations, seeded; ``options`` (e.g. ``dueling``) on top."""
    levels, bins, independent, noisy, hidden, trunk = NETWORKS[name]
    torch.manual_seed(0)
    every = noisy is True  # True: every layer and bias noisy; "modules": the authors' layout
    return branching_net(
        7,
        bins,
        levels,
        trunk=trunk,
        module_hidden=hidden,
        noisy=bool(noisy),
        independent=independent,
        noisy_trunk=every,
        noisy_bias=every,
        **options,
    )


@pytest.mark.parametrize("flat", [False, True], ids=["own-tensors", "one-tensor"])
@pytest.mark.parametrize("loss, reduction", [("mse", "module"), ("huber", "mean")])
@pytest.mark.parametrize("name", list(NETWORKS))
def test_manual_gradients_equal_autograd(name, loss, reduction, flat):
    """``one-tensor``: the parameters as views of one tensor, as the learner lays them out,
    where the update folds the first trunk layer's bias into its weight."""
    levels, bins, independent, noisy, hidden, trunk = NETWORKS[name]
    online = network(name)
    target = copy.deepcopy(online)
    with torch.no_grad():
        for p in target.parameters():
            p.add_(0.1 * torch.randn_like(p))  # a target that differs from the online net
    if noisy:
        online.reset_noise()
        target.reset_noise()
    b = 10
    batch = (
        torch.randn(b, 7),
        torch.stack([torch.randint(0, k, (b,)) for k in bins], 1),
        3 * torch.randn(b),
        torch.randn(b, 7),
        (torch.rand(b) < 0.3).float(),
    )
    if flat:
        as_views_of_one_tensor(list(online.parameters()))
        as_views_of_one_tensor(list(target.parameters()))
    update = ManualPasses(online, target, 0.9, loss, reduction)
    # folded: every trunk and first layer's bias rides in its weight, from the parameters'
    # one-tensor layout (plain layers) or from the effective-weight buffers (noisy layers)
    assert update._fold == ((flat or noisy is True) and bool(trunk) and not independent)
    assert len(update.grads) == len(list(online.parameters()))
    assert_equal_to_autograd(update, online, target, batch, loss, reduction)
    # the update keeps reading the live weights after a target sync and an optimiser step
    target.load_state_dict(online.state_dict())
    with torch.no_grad():
        for p in online.parameters():
            p.add_(0.05 * torch.randn_like(p))
    assert_equal_to_autograd(update, online, target, batch, loss, reduction)


def assert_equal_to_autograd(update, online, target, batch, loss, reduction):
    expected_loss, expected = autograd_loss_and_grads(online, target, batch, 0.9, loss, reduction)
    obs, actions, rewards, next_obs, terminated = batch
    update.forward(obs, next_obs)
    got_loss, got = update.backward(actions, rewards, terminated)
    assert len(got) == len(expected)
    assert torch.allclose(got_loss, expected_loss, rtol=1e-5, atol=1e-6)
    for g, e, p in zip(got, expected, online.parameters(), strict=True):
        assert g.shape == p.shape
        assert torch.allclose(g, e, rtol=1e-4, atol=1e-6), p.shape
    # every gradient is a view of the one flat buffer that clipping reads
    assert sum(g.numel() for g in got) == update.flat.numel()
    assert torch.equal(torch.cat([g.reshape(-1) for g in got]), update.flat)
    assert any(g.abs().sum() > 0 for g in got)


def test_a_network_whose_parameters_are_in_another_order_is_refused():
    online = branching_net(3, [3, 3], [[0, 1]], trunk=(8,), module_hidden=(4,))
    online.extra = torch.nn.Linear(2, 2)  # parameters the update does not know
    with pytest.raises(ValueError, match="order"):
        ManualPasses(online, copy.deepcopy(online), 0.9, "mse", "module")


def test_a_double_precision_network_folds_and_matches_autograd():
    """The update's buffers take the network's dtype (here float64), not float32."""
    torch.manual_seed(3)
    online = branching_net(7, [5, 5, 5], [[1], [0, 2]], trunk=(16, 12), module_hidden=(8,)).double()
    target = copy.deepcopy(online)
    for net in (online, target):
        as_views_of_one_tensor(list(net.parameters()))
    b = 6
    batch = (
        torch.randn(b, 7, dtype=torch.float64),
        torch.randint(0, 5, (b, 3)),
        torch.randn(b, dtype=torch.float64),
        torch.randn(b, 7, dtype=torch.float64),
        (torch.rand(b) < 0.3).double(),
    )
    update = ManualPasses(online, target, 0.9, "mse", "module")
    assert update._fold
    assert_equal_to_autograd(update, online, target, batch, "mse", "module")
    assert update.flat.dtype == torch.float64


def test_a_loss_taken_for_an_earlier_batch_is_not_carried_back():
    """``loss`` in phase 1 (the learner's order) belongs to its own batch: a later
    ``forward`` drops it, and ``backward`` given the new batch carries the new loss."""
    torch.manual_seed(4)
    online = branching_net(7, [5, 5], [[0], [1]], trunk=(12,), module_hidden=(8,))
    target = copy.deepcopy(online)
    for net in (online, target):
        as_views_of_one_tensor(list(net.parameters()))
    update = ManualPasses(online, target, 0.9, "mse", "module")

    def batch(b):
        return (
            torch.randn(b, 7),
            torch.randint(0, 5, (b, 2)),
            torch.randn(b),
            torch.randn(b, 7),
            (torch.rand(b) < 0.3).float(),
        )

    first = batch(6)
    update.forward(first[0], first[3])
    update.loss(first[1], first[2], first[4])
    assert_equal_to_autograd(update, online, target, batch(6), "mse", "module")
