"""Intervals and differences over seeds (``posetsearch.training.seed_stats``): what a
comparison of a few seeds may claim."""

from __future__ import annotations

import numpy as np
import pytest

from posetsearch.training.seed_stats import difference, interval, interval_of


def test_the_interval_holds_the_mean_and_stays_inside_the_seeds_range():
    values = [310.0, 420.0, 515.0, 380.0, 455.0]
    ci = interval(values)
    assert ci.low < ci.mean < ci.high and ci.mean == pytest.approx(np.mean(values))
    assert min(values) <= ci.low and ci.high <= max(values)
    assert interval(values) == ci  # seeded: the same report twice


def test_one_seed_or_equal_seeds_have_no_spread():
    assert interval([7.0]).low == interval([7.0]).high == 7.0
    same = interval([3.0, 3.0, 3.0])
    assert same.low == same.high == 3.0


def test_a_gap_every_seed_shows_is_as_sure_as_five_paired_seeds_can_be():
    parallel = np.array([300.0, 520.0, 410.0, 280.0, 610.0])
    inferred = parallel + np.array([40.0, 55.0, 35.0, 60.0, 45.0])  # better in every seed
    d = difference(inferred, parallel, paired=True)
    assert d.interval.low > 0 and d.interval.mean == pytest.approx(47.0)
    assert d.p_value == pytest.approx(2 / 2**5)  # exact sign-flip test: its smallest p
    # unpaired, the seeds' own spread (280-610) drowns the same gap
    assert difference(inferred, parallel, paired=False).p_value > 0.3


def test_a_gap_that_flips_between_seeds_is_not_significant():
    a = np.array([100.0, 200.0, 150.0, 120.0, 180.0])
    b = a + np.array([30.0, -30.0, 25.0, -25.0, 5.0])
    d = difference(a, b, paired=True)
    assert d.interval.low < 0 < d.interval.high and d.p_value > 0.5


def test_unpaired_groups_far_apart_differ_with_a_small_p():
    d = difference([900.0, 950.0, 1000.0, 980.0], [100.0, 120.0, 90.0, 130.0], paired=False)
    assert d.interval.low > 700 and d.p_value < 0.05


def test_a_statistic_of_the_seed_mean_curve_gets_an_interval_over_seeds():
    curves = np.array([[0.0, 50.0, 40.0], [10.0, 70.0, 90.0], [5.0, 30.0, 20.0]])
    best = interval_of(curves, lambda g: g.mean(axis=0).max())
    assert best.mean == pytest.approx(curves.mean(0).max())
    assert best.low <= best.mean <= best.high and best.high <= curves.max()


def test_bad_values_are_refused():
    with pytest.raises(ValueError):
        interval([])
    with pytest.raises(ValueError):
        interval([1.0, float("nan")])
    with pytest.raises(ValueError):
        difference([1.0, 2.0], [1.0], paired=True)


def test_one_pair_or_a_group_of_one_has_no_test():
    assert np.isnan(difference([5.0], [3.0], paired=True).p_value)
    one = difference([5.0], [3.0, 4.0], paired=False)
    assert np.isnan(one.p_value) and one.interval.mean == pytest.approx(1.5)
