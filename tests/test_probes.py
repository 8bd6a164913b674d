"""u_q and u_sigma as METHOD.md section 4 defines them; the stop rule of section 5."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from posetsearch.agent.network import BranchingQNetwork
from posetsearch.probes import ScoreStopRule, UncertaintyProbe, q_spread_MK, sigma_spread


def test_u_q_is_minus_the_mean_within_vector_variance_over_the_episode():
    probe = UncertaintyProbe("q", ["a", "b"])
    trainer = SimpleNamespace(valid_MK=None)
    qs = [torch.tensor([[0.0, 2.0], [1.0, 1.0]]), torch.tensor([[0.0, 4.0], [0.0, 2.0]])]
    for q in qs:
        probe.on_step(trainer, SimpleNamespace(q_MK=q))
    probe.on_episode_end(trainer, SimpleNamespace(episode=1, step=2, ret=3.0))
    # variances: a: 1 and 4 -> mean 2.5; b: 0 and 1 -> mean 0.5
    np.testing.assert_allclose(probe.series_ME()[:, 0], [-2.5, -0.5])


def test_q_spread_ignores_padding_bins():
    q = torch.tensor([[1.0, 3.0, float("-inf")], [0.0, 1.0, 2.0]])
    valid = torch.tensor([[True, True, False], [True, True, True]])
    torch.testing.assert_close(q_spread_MK(q, valid), torch.tensor([1.0, 2.0 / 3.0]))


def test_u_sigma_is_the_std_of_the_modules_sigmas():
    net = BranchingQNetwork(3, [4, 4], [[0, 1]], trunk=[5], module_hidden=[6], noisy=True)
    with torch.no_grad():
        for t in net.module_sigmas(1):
            t.fill_(0.25)
    u = sigma_spread(net, 2)
    assert u[1] == pytest.approx(0.0) and u[0] > 0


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
