"""The update's fixed pass (buffers made once) equals the network's own forward pass."""

from __future__ import annotations

import pytest
import torch
from conftest import branching_net

from posetsearch.agent.fixed_pass import FixedPass
from posetsearch.agent.network import Weights, forward_pass

# levels, bins, module hidden, trunk
NETWORKS = {
    "parallel": ([[0, 1, 2]], [5, 5, 5], (8,), (16, 12)),
    "three-levels-of-one": ([[2], [0], [1]], [5, 5, 5], (8,), (16, 12)),
    "levels-of-two-unequal-bins": ([[1, 3], [0], [2, 4]], [4, 6, 5, 3, 6], (8,), (12,)),
    "two-hidden-layers": ([[1], [2, 0]], [4, 4, 4], (8, 6), (16,)),
    "no-hidden-layer": ([[0], [1, 2]], [3, 5, 4], (), (10, 6)),
}


def folded(weights: Weights) -> Weights:
    """The same weights with each trunk and first layer's bias as its weight's last row."""
    trunk = [(torch.cat([w, b[None]]), None) for w, b in weights.trunk]
    first = (torch.cat([weights.first[0], weights.first[1][None]]), None)
    return Weights(trunk, first, weights.reads, weights.layers, weights.level_layers)


@pytest.mark.parametrize("name", list(NETWORKS))
def test_fixed_pass_equals_forward_pass_and_refills_its_buffers(name):
    levels, bins, hidden, trunk = NETWORKS[name]
    torch.manual_seed(0)
    net = branching_net(7, bins, levels, trunk=trunk, module_hidden=hidden)
    with torch.no_grad():
        weights = net.layer_weights()
        fixed = FixedPass(net, folded(weights), 9, 7, torch.device("cpu"))
        for _ in range(2):  # a second pass over other rows must not see the first's values
            obs = torch.randn(9, 7)
            got, ref = fixed.run(obs), forward_pass(net, weights, obs, inplace=True)
            close = {"rtol": 1e-5, "atol": 1e-6}
            torch.testing.assert_close(got.q(), ref.q(), **close)
            assert torch.isinf(got.q()).sum() == sum(net.k - k for k in bins) * 9
            torch.testing.assert_close(got.first_out(), ref.first_out(), **close)
            torch.testing.assert_close(got.trunk_out[:, :-1], ref.trunk_out, **close)
            assert (got.trunk_out[:, -1] == 1).all()  # the column of ones survives the ReLU
            for a, b in zip(got.softs, ref.softs, strict=True):
                torch.testing.assert_close(a, b, **close)
            for i in range(len(hidden) - 1):
                torch.testing.assert_close(got.mid(i), ref.mid(i), **close)


@pytest.mark.parametrize("moved", [False, True], ids=["built", "moved"])
@pytest.mark.parametrize("every", [False, True], ids=["modules-noisy", "every-layer-noisy"])
def test_a_noisy_networks_refreshed_weights_pass_as_its_own_forward_pass(every, moved):
    """NoisyWeights' buffers, refreshed after each new draw of the noise, give a fixed pass
    the same Q-values as the network's own pass with the noise applied; also on a moved
    network (``moved``: every tensor replaced by a copy, as ``.to("cuda")`` does), whose
    noise buffers must be joined again before NoisyWeights reads them."""
    from posetsearch.agent.adam import as_views_of_one_tensor
    from posetsearch.agent.noisy_weights import NoisyWeights

    torch.manual_seed(2)
    net = branching_net(
        7,
        [4, 6, 5],
        [[1], [0, 2]],
        trunk=(12,),
        module_hidden=(8,),
        noisy=True,
        noisy_trunk=every,
        noisy_bias=every,
    )
    if moved:
        net._apply(torch.clone)  # what .to(device) does to every parameter and buffer
    as_views_of_one_tensor(list(net.parameters()))  # plain trunk layers fold as views
    noisy = NoisyWeights(net)
    with torch.no_grad():
        fixed = FixedPass(net, noisy.folded, 5, 7, torch.device("cpu"))
        for _ in range(2):
            net.reset_noise()
            noisy.refresh()
            obs = torch.randn(5, 7)
            ref = forward_pass(net, net.layer_weights(), obs, inplace=True).q()
            torch.testing.assert_close(fixed.run(obs).q(), ref, rtol=1e-5, atol=1e-6)


def test_a_pass_on_another_pass_inputs_reads_them_in_place():
    """The target pass reads the online pass's ``s'`` rows: a view, refilled by the online
    pass's run."""
    torch.manual_seed(1)
    net = branching_net(7, [5, 5], [[0], [1]], trunk=(12,), module_hidden=(8,))
    with torch.no_grad():
        weights = net.layer_weights()
        online = FixedPass(net, folded(weights), 6, 7, torch.device("cpu"))
        target = FixedPass(
            net, folded(weights), 3, 7, torch.device("cpu"), inputs=online.inputs[3:]
        )
        obs = torch.randn(6, 7)
        online.run(obs)
        ref = forward_pass(net, weights, obs[3:], inplace=True).q()
        torch.testing.assert_close(target.run().q(), ref, rtol=1e-5, atol=1e-6)


def test_a_fixed_pass_refuses_unfolded_or_unshared_trunks_and_misshaped_inputs():
    net = branching_net(7, [5, 5], [[0, 1]], trunk=(12,), module_hidden=(8,))
    with pytest.raises(ValueError, match="folded"):
        FixedPass(net, net.layer_weights(), 4, 7, torch.device("cpu"))
    own = branching_net(7, [5, 5], [[0, 1]], trunk=(12,), module_hidden=(8,), independent=True)
    with pytest.raises(ValueError, match="shared trunk"):
        FixedPass(own, own.layer_weights(), 4, 7, torch.device("cpu"))
    with pytest.raises(ValueError, match="expected"):
        FixedPass(
            net, folded(net.layer_weights()), 4, 7, torch.device("cpu"), inputs=torch.ones(3, 8)
        )


def test_a_thin_product_runs_on_one_thread_and_leaves_the_count_as_it_was():
    from posetsearch.agent.fixed_pass import on_one_thread

    seen = []
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        on_one_thread(lambda: seen.append(torch.get_num_threads()))()
        assert seen == [1] and torch.get_num_threads() == 2

        def fails():
            raise RuntimeError("inside")

        with pytest.raises(RuntimeError, match="inside"):
            on_one_thread(fails)()
        assert torch.get_num_threads() == 2  # restored on the way out of an error too
    finally:
        torch.set_num_threads(before)


def test_the_first_layer_on_one_thread_gives_the_same_bits(monkeypatch):
    """A pass whose first product runs on one thread (few inputs) equals, bit for bit, the
    same pass on the process's threads: the product's threads split rows, not sums."""
    from posetsearch.agent import fixed_pass

    torch.manual_seed(0)
    obs_dim = 7  # under FEW_INPUTS: its products run on one thread
    net = branching_net(obs_dim, [5, 5, 5], [[0, 1, 2]], trunk=(64, 32), module_hidden=(16,))
    obs = torch.randn(33, obs_dim)
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        with torch.no_grad():
            weights = folded(net.layer_weights())
            q = {}
            for few in (0, fixed_pass.FEW_INPUTS):
                monkeypatch.setattr(fixed_pass, "FEW_INPUTS", few)
                run = FixedPass(net, weights, 33, obs_dim, torch.device("cpu"))
                q[few] = run.run(obs).q().clone()
    finally:
        torch.set_num_threads(before)
    assert torch.equal(q[0], q[fixed_pass.FEW_INPUTS])
