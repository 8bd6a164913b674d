"""Clustering recovers known groups and orders; alike series give one level; seeded."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from posetsearch.clustering.cluster import (
    choose_clusters,
    choose_knee,
    cluster_series,
    knee_scores,
)
from posetsearch.clustering.series import (
    average_runs,
    full_window_mean,
    moving_mean,
    to_progress_grid,
)


def synthetic(levels_of: list[float], length: int = 80, noise: float = 0.02, seed: int = 0):
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, length)
    rows = []
    for i, level in enumerate(levels_of):
        shift = 0.05 * i  # a small time warp per module: DTW should not care
        shape = 1 - 0.3 * np.exp(-((t - 0.3 - shift) ** 2) / 0.02)
        rows.append(level * shape + noise * rng.standard_normal(length))
    return np.array(rows)


def test_known_grouping_and_order_are_recovered():
    # three evenly spaced pairs: modules 1 and 4 most confident (lowest u), then 0 and 3,
    # then 2 and 5 (the shape of Walker2d's body order)
    u = synthetic([-2.0, -3.0, -1.0, -2.05, -2.95, -1.05])
    result = cluster_series(u, max_clusters=6, seed=0)
    assert result.levels == ((1, 4), (0, 3), (2, 5))
    assert list(result.per_level) == sorted(result.per_level)
    assert result.clear and "knee at c = 2" in result.rule and "c = 3 removes" in result.rule


@pytest.mark.parametrize("elbow", ["knee", "explained"])
def test_a_lone_third_group_is_split_off(elbow):
    # modules 1 and 4, then 0, 3, 5, then 2 alone
    u = synthetic([-2.0, -4.0, -0.5, -2.1, -3.9, -1.9])
    result = cluster_series(u, max_clusters=6, seed=0, elbow=elbow)
    assert result.levels == ((1, 4), (0, 3, 5), (2,))


@pytest.mark.parametrize("inertias", [(1.0, 0.3, 0.0), (1.0, 0.36, 0.0), (1.0, 0.45, 0.0)])
def test_the_knee_never_answers_one_module_per_level(inertias):
    c, rule, _, _ = choose_knee(inertias, (1, 2), spread=1.0, min_spread=0.01)
    assert c == 2, rule


def test_explained_rule_no_longer_takes_one_module_per_level():
    # c = 2 explains only 64%: the old rule took c = 3 = m; allowed counts stop at m - 1
    c, rule = choose_clusters((1.0, 0.36), spread=1.0, explained=0.8, min_spread=0.01)
    assert c == 2 and "largest allowed" in rule


def test_a_curve_without_a_knee_gives_one_level_and_says_so():
    c, rule, _, clear = choose_knee((1.0, 0.6, 0.0), (1, 2), spread=1.0, min_spread=0.01)
    assert c == 1 and not clear and "no clear knee" in rule
    c, rule, _, clear = choose_knee((1.0, 0.47, 0.0), (1, 2), spread=1.0, min_spread=0.01)
    assert c == 2 and not clear and "no clear knee" in rule  # a weak knee is flagged


@pytest.mark.parametrize(
    "inertias", [(1.0, 0.3, 0.0), (4.0, 1.0, 0.0, 0.0, 0.0, 0.0), (9.0, 1.7, 0.4, 0.1, 0.05)]
)
def test_knee_scores_are_kneedles_difference_curve(inertias):
    from kneed import KneeLocator

    x = list(range(1, len(inertias) + 1))
    kneedle = KneeLocator(x, list(inertias), curve="convex", direction="decreasing")
    np.testing.assert_allclose(knee_scores(inertias), kneedle.y_difference, atol=1e-12)


def test_sigma_orientation_puts_the_highest_u_on_top():
    u = synthetic([1.0, 3.0, 1.05, 2.95])
    assert cluster_series(u, 4, seed=0).levels == ((0, 2), (1, 3))
    assert cluster_series(u, 4, seed=0, highest_on_top=True).levels == ((1, 3), (0, 2))


def test_full_window_smoothing_keeps_only_full_windows():
    u = np.array([[1.0, 3.0, 5.0, 7.0, 9.0]])
    np.testing.assert_allclose(full_window_mean(u, 2), [[2.0, 4.0, 6.0, 8.0]])
    np.testing.assert_allclose(full_window_mean(u, 5), [[5.0]])
    np.testing.assert_allclose(full_window_mean(u, 50), [[5.0]])  # shorter than the window


def test_truncate_lines_runs_up_by_episode_and_progress_by_fraction():
    # two runs of the same rising signal, one twice as long: by progress their ends meet,
    # cut to the shortest they agree episode by episode
    short = np.array([np.arange(11.0)])
    long = np.array([np.arange(21.0)])
    mean_p, std_p = average_runs([short, long], smooth=1, length=11, align="progress")
    mean_t, std_t = average_runs([short, long], smooth=1, length=11, align="truncate")
    np.testing.assert_allclose(std_t, 0.0)
    np.testing.assert_allclose(mean_t[0], np.arange(11.0))
    assert std_p[0, -1] == pytest.approx(5.0)  # episode 10 against episode 20


def test_an_episode_range_is_cut_from_every_run():
    u = np.array([np.arange(100.0)])
    mean, _ = average_runs([u, u], smooth=1, length=5, align="truncate", episodes=(10, 30))
    np.testing.assert_allclose(mean[0], np.linspace(10, 29, 5))


def test_alike_series_give_a_single_level():
    u = synthetic([-2.0, -2.0, -2.0, -2.0], noise=0.005)
    result = cluster_series(u, max_clusters=4, seed=0)
    assert result.levels == ((0, 1, 2, 3),)
    assert "one level" in result.rule


def test_two_groups():
    result = cluster_series(synthetic([-1.0, -3.0, -1.05, -2.95]), max_clusters=4, seed=0)
    assert result.levels == ((1, 3), (0, 2))


def test_clustering_is_deterministic_for_a_seed():
    u = synthetic([-1.0, -1.5, -2.0, -2.5, -3.0], noise=0.2, seed=3)
    a = cluster_series(u, 5, seed=11)
    b = cluster_series(u, 5, seed=11)
    assert a == b


def test_moving_mean_is_trailing_and_uses_what_exists_at_the_start():
    u = np.array([[1.0, 3.0, 5.0, 7.0]])
    np.testing.assert_allclose(moving_mean(u, 2), [[1.0, 2.0, 4.0, 6.0]])


def test_runs_of_unequal_length_average_on_a_progress_grid():
    short = np.array([np.linspace(0, 1, 11)])
    long = np.array([np.linspace(0, 1, 101)])
    np.testing.assert_allclose(to_progress_grid(short, 5), [[0, 0.25, 0.5, 0.75, 1.0]])
    mean, std = average_runs([short, long], smooth=1, length=21)
    np.testing.assert_allclose(mean, [np.linspace(0, 1, 21)], atol=1e-12)
    np.testing.assert_allclose(std, 0, atol=1e-12)


@pytest.mark.slow  # starts Python processes
def test_tslearn_dtw_is_cached_on_disk_between_processes(tmp_path):
    # a fresh process with an empty cache folder compiles tslearn's DTW and numba writes it
    # there; the next process loads every function instead of compiling any. Most of them
    # are closures over other dispatchers, whose pickled form differs in every process, so
    # without a stable cache key the second process compiled (and saved) them again.
    code = (
        "import numpy as np\n"
        "from posetsearch.clustering.cluster import cluster_series\n"
        "cluster_series(np.array([[1.0, 2.0, 3.0, 4.0], [1.0, 2.0, 3.0, 5.0], [-5.0, -6.0,"
        " -7.0, -8.0]]), max_clusters=2, seed=0)\n"
    )
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path), "NUMBA_DEBUG_CACHE": "1"}

    def run() -> str:
        return subprocess.run(
            [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
        ).stdout

    first = run()
    assert "data saved" in first and "_njit_accumulated_matrix" in first
    assert any(p.suffix == ".nbi" and "_dtw_generic" in p.name for p in tmp_path.rglob("*"))
    second = run()
    saved = [line for line in second.splitlines() if "data saved" in line]
    assert not saved, saved
    assert "_dtw_generic" in second and "data loaded" in second


def test_two_identical_series_and_a_third_give_two_levels():
    # tslearn reports an infinite inertia for c = 3 here (an empty cluster)
    u = synthetic([-1.0, -1.0, -3.0], noise=0.0)
    u[1] = u[0]
    result = cluster_series(u, max_clusters=3, seed=0)
    assert result.levels == ((2,), (0, 1)) and all(np.isfinite(result.inertias))


def test_a_fractional_window_takes_the_same_share_of_runs_of_any_length():
    from posetsearch.clustering.series import line_up

    long_run = np.tile(np.arange(6000.0), (2, 1))  # u = the episode number
    short_run = np.tile(np.arange(600.0), (2, 1))
    grids = line_up([long_run, short_run], smooth=1, length=3, episodes=(0.17, 0.83))
    # points start..end-1, as for episode numbers: 1020..4979 of 6000, 102..497 of 600
    assert grids[0, 0, 0] == 1020 and grids[0, 0, -1] == 4979
    assert grids[1, 0, 0] == 102 and grids[1, 0, -1] == 497
    whole = line_up([short_run], smooth=1, length=3, episodes=(0.0, 1.0))
    assert whole[0, 0, 0] == 0 and whole[0, 0, -1] == 599
    counts = line_up([short_run], smooth=1, length=3, episodes=(0, 1))  # episode numbers
    assert np.all(counts == 0)
