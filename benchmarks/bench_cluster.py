"""Clustering time for Humanoid-sized inputs: 17 modules, the default 200-point grid.

    python benchmarks/bench_cluster.py

Times ``cluster_series`` (DTW k-means for c = 1..6 plus the elbow rule) on synthetic series,
cold (first call: numba compiles tslearn's DTW) and warm (median of 5).
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from posetsearch.cluster import cluster_series


def series(m: int = 17, length: int = 200, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, length)
    levels = rng.choice([-3.0, -2.0, -1.0], size=m)
    return np.array([lv * (1 + 0.5 * t) + 0.05 * rng.standard_normal(length) for lv in levels])


def main() -> None:
    u = series()
    t0 = time.perf_counter()
    first = cluster_series(u, max_clusters=6, seed=0)
    cold = time.perf_counter() - t0
    warm = []
    for _ in range(5):
        t0 = time.perf_counter()
        cluster_series(u, max_clusters=6, seed=0)
        warm.append(time.perf_counter() - t0)
    print(
        f"17 modules x 200 points, c = 1..6: cold {cold:.2f} s (includes numba compilation), "
        f"warm median {statistics.median(warm):.2f} s; found {first.n_clusters} levels"
    )


if __name__ == "__main__":
    main()
