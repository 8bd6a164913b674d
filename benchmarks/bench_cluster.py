"""Clustering time for Humanoid-sized inputs: 17 modules, the default 200-point grid.

    python benchmarks/bench_cluster.py

Times ``cluster_series`` (DTW k-means for c = 1..6 plus the elbow rule) on synthetic series in
two fresh processes that share an empty numba cache folder (``NUMBA_CACHE_DIR``): the first
compiles tslearn's DTW and fills the cache, the second starts from the cache, as every later
``infer``, tune trial or worker does. Each prints its first call and the median of 5 warm
calls, so the ratio first/warm shows what compilation costs and what the cache saves.
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np


def series(m: int = 17, length: int = 200, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, length)
    levels = rng.choice([-3.0, -2.0, -1.0], size=m)
    return np.array([lv * (1 + 0.5 * t) + 0.05 * rng.standard_normal(length) for lv in levels])


def child() -> None:
    from posetsearch.clustering.cluster import cluster_series

    u = series()
    t0 = time.perf_counter()
    first = cluster_series(u, max_clusters=6, seed=0)
    cold = time.perf_counter() - t0
    warm = []
    for _ in range(5):
        t0 = time.perf_counter()
        cluster_series(u, max_clusters=6, seed=0)
        warm.append(time.perf_counter() - t0)
    w = statistics.median(warm)
    print(
        f"first call {cold:6.2f} s, warm median {w:5.2f} s, first/warm {cold / w:4.1f}x; "
        f"{first.n_clusters} levels"
    )


def main() -> None:
    if "--child" in sys.argv:
        child()
        return
    print("17 modules x 200 points, c = 1..6, each line a fresh process")
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        for label in ("empty cache (compiles)", "from the cache"):
            out = subprocess.run(
                [sys.executable, __file__, "--child"], env=env, capture_output=True, text=True
            )
            print(f"{label:<24}{out.stdout.strip() or out.stderr.strip()[-500:]}")


if __name__ == "__main__":
    main()
