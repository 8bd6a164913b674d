"""Clustering recovers known groups and orders; alike series give one level; seeded."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np

from posetsearch.cluster import average_runs, cluster_series, moving_mean, to_progress_grid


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
    # modules 1 and 4 most confident (lowest u), then 0, 3, 5, then 2
    u = synthetic([-2.0, -4.0, -0.5, -2.1, -3.9, -1.9])
    result = cluster_series(u, max_clusters=6, seed=0)
    assert result.levels == ((1, 4), (0, 3, 5), (2,))
    assert list(result.per_level) == sorted(result.per_level)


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


def test_tslearn_dtw_is_cached_on_disk_between_processes(tmp_path):
    # a fresh process with an empty cache folder: after clustering, numba has written
    # tslearn's compiled DTW there, so the next process loads instead of compiling
    code = (
        "import numpy as np\n"
        "from posetsearch.cluster import cluster_series\n"
        "cluster_series(np.array([[1.0, 2.0, 3.0, 4.0], [1.0, 2.0, 3.0, 5.0], [-5.0, -6.0,"
        " -7.0, -8.0]]), max_clusters=2, seed=0)\n"
        "from tslearn.metrics import _dtw\n"
        "print(type(_dtw._njit_accumulated_matrix._cache).__name__)\n"
    )
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip().endswith("FunctionCache")
    assert any(
        p.suffix == ".nbi" and "_njit_accumulated_matrix" in p.name for p in tmp_path.rglob("*")
    )
