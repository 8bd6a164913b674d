"""u_q and u_sigma as docs/concepts.md section 4 defines them; the stop rule of section 5."""

from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from conftest import branching_net

from posetsearch.probing.probes import (
    EpisodesStopRule,
    ScoreStopRule,
    StageCheckpointer,
    UncertaintyProbe,
    q_spread_MK,
    sigma_spread,
)


def test_u_q_is_minus_the_mean_within_vector_variance_over_the_episode():
    probe = UncertaintyProbe("q", ["a", "b"], q_statistic="variance")
    trainer = SimpleNamespace(valid_MK=None)
    qs = [torch.tensor([[0.0, 2.0], [1.0, 1.0]]), torch.tensor([[0.0, 4.0], [0.0, 2.0]])]
    for q in qs:
        probe.on_step(trainer, SimpleNamespace(q_MK=q))
    probe.on_episode_end(trainer, SimpleNamespace(episode=1, step=2, ret=3.0))
    # variances: a: 1 and 4 -> mean 2.5; b: 0 and 1 -> mean 0.5
    np.testing.assert_allclose(probe.series_ME()[:, 0], [-2.5, -0.5])


def test_u_q_with_the_std_is_minus_the_mean_std_over_the_episode():
    probe = UncertaintyProbe("q", ["a", "b"], q_statistic="std")
    trainer = SimpleNamespace(valid_MK=None)
    qs = [torch.tensor([[0.0, 2.0], [1.0, 1.0]]), torch.tensor([[0.0, 4.0], [0.0, 2.0]])]
    for q in qs:
        probe.on_step(trainer, SimpleNamespace(q_MK=q))
    probe.on_episode_end(trainer, SimpleNamespace(episode=1, step=2, ret=3.0))
    # stds: a: 1 and 2 -> mean 1.5; b: 0 and 1 -> mean 0.5 (the variances' means: 2.5, 0.5)
    np.testing.assert_allclose(probe.series_ME()[:, 0], [-1.5, -0.5])


def test_q_spread_ignores_padding_bins():
    q = torch.tensor([[1.0, 3.0, float("-inf")], [0.0, 1.0, 2.0]])
    valid = torch.tensor([[True, True, False], [True, True, True]])
    torch.testing.assert_close(q_spread_MK(q, valid), torch.tensor([1.0, 2.0 / 3.0]))


def test_union_u_sigma_is_the_std_of_all_the_modules_sigmas():
    net = branching_net(
        3, [4, 4], [[0, 1]], trunk=[5], module_hidden=[6], noisy=True, noisy_bias=True
    )
    with torch.no_grad():
        for t in net.module_sigmas(1):
            t.fill_(0.25)
    u = sigma_spread(net, 2, "union")
    assert u[1] == pytest.approx(0.0) and u[0] > 0


def test_authors_u_sigma_weights_each_layers_std_by_its_weight_count():
    # module hidden 6, 4 bins, trunk output 5: layers of 5 x 6 = 30 and 6 x 4 = 24 weights
    net = branching_net(3, [4, 4], [[0, 1]], trunk=[5], module_hidden=[6], noisy=True)
    first, out = net.module_layer_sigmas(0)
    assert (first.numel(), out.numel()) == (30, 24)
    with torch.no_grad():
        net.first.sigma_weight.view(5, 2, 6)[:, 0] = torch.tensor([0.0, 2.0]).repeat(15).view(5, 6)
        net.layers[0].sigma_weight[0] = torch.tensor([1.0, 3.0, 1.0, 3.0] * 6).view(6, 4)
        net.layers[0].sigma_weight[1].fill_(0.5)  # module 1's output layer: std 0
    u = sigma_spread(net, 2, "layers")
    assert u[0] == pytest.approx((30 * 1.0 + 24 * 1.0) / 54)  # both layers have std 1
    net.first.sigma_weight.data.view(5, 2, 6)[:, 0] *= 3  # first layer's std 3
    u = sigma_spread(net, 2, "layers")
    assert u[0] == pytest.approx((30 * 3.0 + 24 * 1.0) / 54)
    # the union of both layers of a module whose layers are each constant is not 0
    assert sigma_spread(net, 2, "union")[1] > 0 and u[1] == pytest.approx(
        30 / 54 * float(net.module_layer_sigmas(1)[0].detach().std(correction=0))
    )


def test_episodes_stop_rule_stops_at_its_count():
    rule = EpisodesStopRule(3)
    stops = [rule.on_episode_end(None, SimpleNamespace(episode=i, ret=0.0)) for i in (1, 2, 3)]
    assert stops == [False, False, True] and rule.reached


def test_a_stage1_runs_clock_counts_from_when_the_run_began_and_before_a_resume(tmp_path):
    # the run starts before its trainer is built; a resume adds the checkpoint's time
    began = time.monotonic() - 5.0
    saver = StageCheckpointer(
        tmp_path / "checkpoint.pt", None, {}, 10, 5.0, {"wall_seconds": 7.0}, started=began
    )
    assert 12.0 <= saver.wall_seconds() < 13.0


def test_probe_appends_every_episode_to_disk_as_it_goes(tmp_path):
    path = tmp_path / "run" / "series.csv"
    probe = UncertaintyProbe("q", ["a"], path)
    trainer = SimpleNamespace(valid_MK=None)
    for ep in (1, 2):
        probe.on_step(trainer, SimpleNamespace(q_MK=torch.tensor([[0.0, 2.0 * ep]])))
        probe.on_episode_end(trainer, SimpleNamespace(episode=ep, step=ep, ret=0.5))
        assert len(path.read_text().splitlines()) == 1 + ep  # written before the run ends
    probe.close()


def _feed(rule, returns):
    stops = []
    for i, r in enumerate(returns, start=1):
        stops.append(rule.on_episode_end(None, SimpleNamespace(episode=i, ret=r)))
    return stops


def test_stop_rule_positive_initial_score():
    rule = ScoreStopRule(warmup=3, k=1.5, window=2)
    stops = _feed(rule, [10, 10, 10, 12, 14, 16])
    assert rule.initial_score == 10 and rule.target == 15
    assert stops == [False, False, False, False, False, True] and rule.reached


def test_stop_rule_non_positive_initial_score_uses_the_absolute_value():
    rule = ScoreStopRule(warmup=2, k=1.5, window=2)
    stops = _feed(rule, [-10, -10, -8, -5, -4])
    assert rule.target == pytest.approx(-5.0) and "<= 0" in rule.note
    assert stops[-1] and not any(stops[:-1])


def test_an_estimator_is_one_registered_class(tmp_path):
    """The contributors' recipe for a new estimator (docs/contributing.md), followed once: a
    class with ``on_step`` and ``episode_values`` registered in ``ESTIMATORS`` is recorded by
    the probe like u_q and u_sigma, into the same series file."""
    from posetsearch.probing import probes

    class GreedyGap:
        """u: minus the mean gap between each module's best and second-best Q-value."""

        def __init__(self, modules: int, **_) -> None:
            self.gaps: list[torch.Tensor] = []

        def on_step(self, trainer, info) -> None:
            top2 = info.q_MK.topk(2, dim=-1).values
            self.gaps.append(top2[:, 0] - top2[:, 1])

        def episode_values(self, trainer) -> np.ndarray:
            u = -torch.stack(self.gaps).mean(dim=0).numpy()
            self.gaps = []
            return u

    probes.ESTIMATORS["greedy-gap"] = GreedyGap
    try:
        path = tmp_path / "series.csv"
        probe = UncertaintyProbe("greedy-gap", ["a", "b"], path)
        trainer = SimpleNamespace(valid_MK=None)
        for q in (torch.tensor([[0.0, 2.0, 1.0], [1.0, 1.0, 0.0]]),):
            probe.on_step(trainer, SimpleNamespace(q_MK=q))
        probe.on_episode_end(trainer, SimpleNamespace(episode=1, step=1, ret=0.5))
        probe.close()
    finally:
        del probes.ESTIMATORS["greedy-gap"]
    np.testing.assert_allclose(probe.series_ME()[:, 0], [-1.0, -0.0])
    assert path.read_text().splitlines() == ["episode,step,return,a,b", "1,1,0.5,-1.0,-0.0"]


def test_the_episode_a_stop_rule_ends_the_run_at_is_not_checkpointed(tmp_path):
    """A checkpoint of the stopping episode, then a kill before the run's summary, resumed
    past that episode with its rule already reached: one episode more than the run it
    replays (seen once under Ray). The saver skips that episode, touching no trainer state."""
    from posetsearch.agent.trainer import EpisodeInfo
    from posetsearch.probing.probes import EpisodesStopRule, StageCheckpointer

    rule = EpisodesStopRule(3)
    saver = StageCheckpointer(tmp_path / "checkpoint.pt", None, {"episodes": rule}, 1, 60.0)
    last = EpisodeInfo(3, 300, 0.0, 100)
    assert rule.on_episode_end(None, last) is True
    assert saver.on_episode_end(None, last) is False
    assert not (tmp_path / "checkpoint.pt").exists()
