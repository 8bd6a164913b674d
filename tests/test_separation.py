"""The replicates separation rule (``cluster.separation: replicates``): a level boundary is
real when the runs agree on the gap, whatever its size."""

from __future__ import annotations

import numpy as np
import pytest

from posetsearch.clustering.cluster import infer_from_runs
from posetsearch.clustering.separation import group_gap_test, module_offsets, smallest_p
from posetsearch.spec import ClusterSpec

RUNS, EPISODES = 4, 120


def _rising_runs(offsets_R, noise=0.0005, seed=0):
    """Runs of three slowly rising series; module 0 sits at ``offsets_R[r]`` (a fraction of
    the level) from the other two in run r."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, EPISODES)
    runs = []
    for offset in offsets_R:
        base = 1.0 + 0.5 * t
        u = np.stack([base * (1 + offset), base, base]) + rng.normal(0, noise, (3, EPISODES))
        runs.append(u)
    return runs


CLUSTER = dict(smooth=10, length=50, max_clusters=2, bootstrap=0, settling=0)


def _levels(runs, separation):
    spec = ClusterSpec(**CLUSTER, separation=separation)
    return infer_from_runs(runs, spec, seed=0)[0]


def test_a_small_gap_every_run_shows_is_two_levels_which_the_spread_gate_misses():
    runs = _rising_runs([-0.03] * RUNS)  # module 0 3% below the others in every run
    assert _levels(runs, "spread").levels == ((0, 1, 2),)  # warping hides the offset
    result = _levels(runs, "replicates")
    assert result.levels == ((0,), (1, 2)) and "runs agree on L0|L1" in result.rule


def test_a_large_gap_that_flips_between_runs_is_one_level():
    runs = _rising_runs([-0.2, 0.2, -0.2, 0.2])
    result = _levels(runs, "replicates")
    assert result.levels == ((0, 1, 2),)
    assert "no more than the runs disagree" in result.rule


def test_alike_series_are_one_level():
    runs = _rising_runs([0.0] * RUNS, noise=0.001)
    assert _levels(runs, "replicates").levels == ((0, 1, 2),)


def test_with_too_few_runs_the_spread_rule_decides_and_says_so():
    runs = _rising_runs([-0.03] * 2)  # 2 runs of 3 modules: the smallest p is 1/6
    result = _levels(runs, "replicates")
    assert result.levels == ((0, 1, 2),) and "the spread rule decided" in result.rule


def test_copies_of_one_run_are_one_measurement_not_replicates():
    """A bootstrap resample draws runs with replacement: four copies of one run that shows
    a gap are one run, too few to decide, not four runs that agree on it."""
    runs = _rising_runs([-0.03] * RUNS)
    copies = [runs[0]] * RUNS
    result = _levels(copies, "replicates")
    assert "one run" in result.rule and "the spread rule decided" in result.rule
    assert result.levels == _levels([runs[0]], "spread").levels
    # two distinct runs of four, each drawn twice: the test sees 2 runs, whose least p is
    # 1/6, and leaves the decision to the spread rule as it does for 2 runs
    twice = [runs[0], runs[1], runs[0], runs[1]]
    assert "2 runs of 3 modules" in _levels(twice, "replicates").rule


def test_the_smallest_p_a_partition_allows():
    assert smallest_p([1, 1, 1], 3) == pytest.approx(1 / 36)
    assert smallest_p([1, 1, 1], 2) == pytest.approx(1 / 6)
    assert smallest_p([1, 2], 3) == pytest.approx(2**3 / 6**3)


def test_the_offsets_see_a_constant_gap_on_a_rising_curve():
    o_RM = module_offsets(np.stack(_rising_runs([-0.03] * RUNS, noise=0.0)))
    assert np.all(o_RM[:, 0] < 0) and np.allclose(o_RM[:, 1], o_RM[:, 2])
    consistent = group_gap_test(o_RM, [[0], [1, 2]], seed=0)
    assert consistent.p_value <= 2 * consistent.smallest_p + 1e-3


def test_separation_level_outside_0_1_is_refused():
    from pydantic import ValidationError

    for bad in (0.0, 1.0, -0.1, 1.5):
        with pytest.raises(ValidationError):
            ClusterSpec(separation_level=bad)
