"""Structure confidence: bootstrap support, settling, relative normalisation, agreement."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

from posetsearch.clustering.cluster import infer_from_runs, relative
from posetsearch.inference.confidence import (
    agreement,
    bootstrap,
    infer_levels,
    settling,
    subset_support,
)
from posetsearch.inference.verdict import Evidence, assess
from posetsearch.probing.probes import SettledStopRule
from posetsearch.spec import ClusterSpec

CLUSTER = ClusterSpec(smooth=5, length=40, max_clusters=4)
SMOOTH = 5  # runs_with's 60 episodes are long enough series for this window


def judge(levels, n_runs, boot, subsets, settled, at_guard, names, **given):
    """The verdict on ``n_runs`` runs of runs_with's 60 episodes (``episodes`` to change)."""
    given.setdefault("episodes", [60] * n_runs)
    evidence = Evidence(
        levels,
        names,
        smooth=SMOOTH,
        bootstrap=boot,
        subsets=subsets,
        settled=settled,
        runs_at_guard=at_guard,
        **given,
    )
    return assess(evidence)


def runs_with(levels: list[float], n: int, noise: float, seed: int, episodes: int = 60):
    """n runs of per-module series around the given levels, each run offset by noise."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, episodes)
    out = []
    for _ in range(n):
        offsets = noise * rng.standard_normal(len(levels))
        out.append(
            np.array([(lv + o) * (1 + 0.2 * t) for lv, o in zip(levels, offsets, strict=True)])
            + 0.01 * rng.standard_normal((len(levels), episodes))
        )
    return out


def test_agreement_identical_reversed_merged():
    a = [["x"], ["y"], ["z"]]
    assert agreement(a, a) == 1.0
    assert agreement(a, [["z"], ["y"], ["x"]]) == 0.0
    assert agreement(a, [["x"], ["y", "z"]]) == pytest.approx(2 / 3)
    assert agreement([["x", "y", "z"]], a) == 0.0
    with pytest.raises(ValueError):
        agreement(a, [["x"], ["y"]])


@pytest.mark.slow  # re-clusters or replays real runs
def test_clear_order_is_firm():
    runs = runs_with([-3.0, -1.0, -1.05], n=4, noise=0.02, seed=0)
    chosen = infer_levels(runs, CLUSTER, seed=0)
    assert chosen == ((0,), (1, 2))
    conf = bootstrap(runs, chosen, CLUSTER, seed=0, resamples=20, names=["a", "b", "c"])
    assert conf.exact == 1.0 and "100% of 20 resamples" in conf.verdict
    assert conf.above_MM[0, 1] == 1.0 and conf.above_MM[1, 0] == 0.0
    assert conf.distinct <= 35  # C(7, 4) multisets of 4 runs
    subsets = subset_support(runs, chosen, CLUSTER, seed=0)
    assert [s.size for s in subsets] == [1, 2, 3] and all(s.exact == 1.0 for s in subsets)
    settled = settling(runs, chosen, CLUSTER, seed=0, points=4)
    verdict = judge(chosen, 4, conf, subsets, settled, [], ["a", "b", "c"])
    assert verdict.firm and verdict.verdict.startswith("firm") and verdict.runs_for_90 == 1


@pytest.mark.slow  # clusters bootstrap resamples of runs
@pytest.mark.parametrize(
    ("separation", "decided_by"), [("spread", "min_spread"), ("replicates", "runs disagree")]
)
def test_one_level_from_alike_modules_is_never_firm(separation, decided_by):
    """Alike series give one level in every run, resample and subset, so the four signals
    that compare answers all agree; the verdict must still not be "firm" (u_sigma on
    Hopper): one level is what the clustering answers when it finds no order. Under
    ``replicates`` the bootstrap's resamples repeat runs; copies of a run must not pass for
    replicates that agree on a gap, or resamples would split what the runs do not."""
    cluster = CLUSTER.model_copy(update={"separation": separation})
    runs = runs_with([-2.0, -2.0, -2.0], n=4, noise=0.0, seed=1)
    clustering = infer_from_runs(runs, cluster, seed=0)[0]
    chosen = clustering.levels
    assert chosen == ((0, 1, 2),) and "one level" in clustering.rule
    conf = bootstrap(runs, chosen, cluster, seed=0, resamples=20, names=list("abc"))
    subsets = subset_support(runs, chosen, cluster, seed=0)
    settled = settling(runs, chosen, cluster, seed=0, points=4)
    verdict = judge(chosen, 4, conf, subsets, settled, [], list("abc"), clustering=clustering)
    by_name = {c.name: c for c in verdict.checks}
    assert all(by_name[n].ok for n in ("runs", "bootstrap", "settling", "stop"))
    assert not verdict.firm and "failed: order" in verdict.verdict
    assert decided_by in by_name["order"].detail
    # two levels from a knee below knee_min: a weak split, not firm either
    split = dataclasses.replace(clustering, levels=((0,), (1, 2)), n_clusters=2, clear=False)
    weak = judge(split.levels, 1, None, [], [], [], list("abc"), clustering=split)
    assert "order" in weak.verdict.split("failed:")[1]
    assert "weak split" in {c.name: c for c in weak.checks}["order"].detail


def _three_runs_three_answers():
    """Three runs whose module levels cross: each run alone puts another module on top."""
    return [
        runs_with(levels, n=1, noise=0.0, seed=i)[0]
        for i, levels in enumerate([[-3.0, -1.0, -1.05], [-1.0, -3.0, -1.05], [-3.0, -1.1, -1.0]])
    ]


def test_a_full_bootstrap_is_not_firm_when_single_runs_disagree():
    runs = _three_runs_three_answers()
    chosen = infer_levels(runs, CLUSTER, seed=0)
    subsets = subset_support(runs, chosen, CLUSTER, seed=0)
    alone = subsets[0]
    assert alone.size == 1 and alone.subsets == 3 and alone.exact < 1.0
    # a bootstrap that agreed fully (as one over 3 runs can: 10 distinct resamples) is not
    # enough on its own
    full = bootstrap(runs, chosen, CLUSTER, seed=0, resamples=10, names=list("abc"))
    full = type(full)(10, 1.0, full.above_MM, full.same_MM, ((chosen, 1.0),), "", 10)
    verdict = judge(chosen, 3, full, subsets, [(10, 1.0, chosen)], [], list("abc"))
    assert not verdict.firm and "runs" in verdict.verdict.split("failed:")[1]


def test_settling_that_disagrees_or_runs_at_the_guard_are_not_firm():
    runs = runs_with([-3.0, -1.0, -1.05], n=3, noise=0.02, seed=0)
    chosen = infer_levels(runs, CLUSTER, seed=0)
    subsets = subset_support(runs, chosen, CLUSTER, seed=0)
    conf = bootstrap(runs, chosen, CLUSTER, seed=0, resamples=10, names=list("abc"))
    curve = [(40, 1.0, chosen), (50, 0.0, ((1,), (0, 2))), (60, 1.0, chosen)]
    unsettled = judge(chosen, 3, conf, subsets, curve, [], list("abc"))
    assert not unsettled.firm and "failed: settling" in unsettled.verdict
    at_guard = judge(chosen, 3, conf, subsets, curve[2:], [0, 2], list("abc"))
    assert not at_guard.firm and "failed: stop" in at_guard.verdict
    assert judge(chosen, 3, conf, subsets, curve[2:], [], list("abc")).firm


def test_runs_shorter_than_twice_the_smoothing_window_are_not_firm():
    """A run of fewer episodes than cluster.smooth is smoothed into one point, its mean; under
    twice the window its first and last points still share episodes. Every other check can
    hold on such series (settling agrees with itself trivially), so this one must say so."""
    runs = runs_with([-3.0, -1.0, -1.05], n=3, noise=0.02, seed=0, episodes=9)
    chosen = infer_levels(runs, CLUSTER, seed=0)
    subsets = subset_support(runs, chosen, CLUSTER, seed=0)
    conf = bootstrap(runs, chosen, CLUSTER, seed=0, resamples=10, names=list("abc"))
    settled = settling(runs, chosen, CLUSTER, seed=0, points=4)

    def verdict(episodes):
        return judge(chosen, 3, conf, subsets, settled, [], list("abc"), episodes=episodes)

    short = verdict([9, 30, 12])  # the shortest run gives 5 points over overlapping windows
    by_name = {c.name: c for c in short.checks}
    assert all(by_name[n].ok for n in ("runs", "bootstrap", "settling", "stop", "order"))
    assert not short.firm and "failed: series" in short.verdict
    assert "9 episodes" in by_name["series"].detail and "5 points" in by_name["series"].detail
    mean_only = {c.name: c for c in verdict([4, 30, 30]).checks}["series"]
    assert not mean_only.ok and "one point" in mean_only.detail
    long = verdict([10, 30, 12])
    assert long.firm and "all six checks" in long.verdict


def test_nearly_equal_modules_are_reported_ambiguous():
    cluster = ClusterSpec(smooth=5, length=40, max_clusters=2, min_spread=0.0)
    runs = runs_with([-1.0, -1.0], n=6, noise=0.1, seed=3)
    chosen = infer_levels(runs, cluster, seed=0)
    conf = bootstrap(runs, chosen, cluster, seed=0, resamples=40, names=["hip", "knee"])
    assert conf.exact < 0.9
    assert conf.verdict.startswith("ambiguous between") and "hip" in conf.verdict
    assert 0.0 < conf.above_MM[0, 1] < 1.0


@pytest.mark.slow  # re-clusters or replays real runs
def test_bootstrap_is_deterministic_for_a_seed():
    runs = runs_with([-1.0, -1.1, -2.0], n=5, noise=0.1, seed=1)
    chosen = infer_levels(runs, CLUSTER, seed=0)
    a = bootstrap(runs, chosen, CLUSTER, seed=5, resamples=15, names=list("abc"))
    b = bootstrap(runs, chosen, CLUSTER, seed=5, resamples=15, names=list("abc"))
    assert a.verdict == b.verdict and np.array_equal(a.above_MM, b.above_MM)
    assert a.alternatives == b.alternatives


def test_relative_removes_a_shared_growing_factor():
    t = np.linspace(0, 1, 50)
    growth = 1 + 3 * t  # every module grows alike with the Q-values
    u = np.array([-1.0 * growth, -1.0 * growth * 1.0005, -1.0 * growth * 0.9995])
    flat = relative(u)
    np.testing.assert_allclose(flat, np.round(flat, 2), atol=1e-3)  # constant over time
    assert np.ptp(flat, axis=1).max() < 1e-9
    result, _, _ = infer_from_runs([u], ClusterSpec(normalise="relative", smooth=1), seed=0)
    assert result.levels == ((0, 1, 2),)


def test_relative_keeps_real_differences():
    t = np.linspace(0, 1, 50)
    u = np.array([-3.0 * (1 + t), -1.0 * (1 + t), -1.02 * (1 + t)])
    result, _, _ = infer_from_runs([u], ClusterSpec(normalise="relative", smooth=1), seed=0)
    assert result.levels == ((0,), (1, 2))


def test_settling_reaches_full_agreement_with_the_final_structure():
    runs = runs_with([-3.0, -1.0, -1.05], n=2, noise=0.01, seed=0, episodes=80)
    final = infer_levels(runs, CLUSTER, seed=0)
    points = settling(runs, final, CLUSTER, seed=0, points=5)
    assert [p[0] for p in points] == sorted(p[0] for p in points)
    assert points[-1][1] == 1.0 and points[-1][2] == final


def test_settled_stop_rule_stops_once_the_structure_holds():
    series = runs_with([-3.0, -1.0, -1.05], n=1, noise=0.0, seed=0, episodes=200)[0]
    probe = SimpleNamespace()
    rows = []
    probe.series_ME = lambda: np.array(rows).T
    rule = SettledStopRule(probe, CLUSTER, seed=0, warmup=20, settle_episodes=30, every=10)
    stopped_at = None
    for ep in range(1, 201):
        rows.append(series[:, ep - 1])
        if rule.on_episode_end(None, SimpleNamespace(episode=ep)):
            stopped_at = ep
            break
    assert stopped_at is not None and rule.reached
    assert stopped_at - rule.since >= 30 and stopped_at <= 80
