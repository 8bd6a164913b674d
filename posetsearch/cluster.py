"""From per-run uncertainty series to ordered levels (METHOD.md sections 5-6).

Shape letters: R runs, M modules, E episodes (differs per run), L grid points.

1. smooth every series with a trailing moving mean (authors: 100 episodes);
2. resample each run onto a common grid of training progress 0..1 and average the runs;
3. DTW k-means (tslearn) for c = 1..c_max, pick c with the documented elbow rule;
4. order clusters by mean uncertainty, lowest (most confident) on top.
The series are not z-normalised: the ordering uses their level (STYLE.md).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


def moving_mean(u_ME: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over up to ``window`` episodes (the first episodes use what exists)."""
    u_ME = np.asarray(u_ME, dtype=np.float64)
    csum = np.cumsum(u_ME, axis=1)
    e = u_ME.shape[1]
    idx = np.arange(e)
    lo = idx - window
    upper = csum[:, idx]
    lower = np.where(lo >= 0, csum[:, np.clip(lo, 0, None)], 0.0)
    counts = np.minimum(idx + 1, window)
    return (upper - lower) / counts


def to_progress_grid(u_ME: np.ndarray, length: int) -> np.ndarray:
    """Resample onto ``length`` points of training progress 0..1 (runs differ in length)."""
    u_ME = np.asarray(u_ME, dtype=np.float64)
    e = u_ME.shape[1]
    if e == 1:
        return np.repeat(u_ME, length, axis=1)
    src = np.linspace(0.0, 1.0, e)
    dst = np.linspace(0.0, 1.0, length)
    return np.stack([np.interp(dst, src, row) for row in u_ME])


def average_runs(
    runs: Sequence[np.ndarray], smooth: int, length: int
) -> tuple[np.ndarray, np.ndarray]:
    """Smoothed, gridded series of every run -> (mean over runs, std over runs), each (M, L)."""
    if not runs:
        raise ValueError("no runs to average")
    grids = np.stack([to_progress_grid(moving_mean(u, smooth), length) for u in runs])  # R,M,L
    return grids.mean(axis=0), grids.std(axis=0)


def relative(u_ML: np.ndarray) -> np.ndarray:
    """Divide every module's value by the mean over modules at each point: removes the trend
    all modules share and keeps their differences (``cluster.normalise: relative``). The sign
    is kept, so "lower = more confident" still holds for the negative u_q."""
    return u_ML / _shared_scale(u_ML)


def _shared_scale(u_ML: np.ndarray) -> np.ndarray:
    scale = np.abs(u_ML.mean(axis=0, keepdims=True))
    return np.where(scale > 0, scale, 1.0)


@dataclass(frozen=True)
class Clustering:
    """The outcome of DTW k-means and the elbow rule."""

    levels: tuple[tuple[int, ...], ...]  # module indices, top (most confident) first
    n_clusters: int
    inertias: tuple[float, ...]  # for c = 1..c_max
    spread: float  # RMS DTW distance to the common centroid / mean |u|
    per_module: tuple[float, ...]  # mean u of each module over the grid
    per_level: tuple[float, ...]
    rule: str


def _kmeans(u_NL: np.ndarray, c: int, seed: int):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from tslearn.clustering import TimeSeriesKMeans

        from .numba_cache import enable_tslearn_cache

        enable_tslearn_cache()
        model = TimeSeriesKMeans(
            n_clusters=c, metric="dtw", max_iter=50, n_init=2, random_state=seed
        )
        labels = model.fit_predict(u_NL[:, :, None])
    return labels, float(model.inertia_)


def choose_clusters(
    inertias: Sequence[float],
    spread: float,
    explained: float,
    min_spread: float,
    split_ratio: float = 0.2,
    n_series: int | None = None,
) -> tuple[int, str]:
    """The elbow rule, with c = 1 (parallel) a possible answer.

    1. Alike series (``spread < min_spread``: their RMS DTW distance to one common centroid
       is a small fraction of their level): c = 1.
    2. Else the smallest c whose inertia is at most ``(1 - explained)`` x inertia(1): the
       first c that explains ``explained`` of the dispersion (Thorndike's elbow, automated;
       Kodinariya & Makwana 2013 survey it).
    3. Then, while the next split still removes most of what is left
       (``inertia(c + 1) <= split_ratio x inertia(c)``), take it. A split into one cluster
       per series has zero inertia by construction, so it is never taken by this step.
    """
    n_series = n_series if n_series is not None else len(inertias)
    if spread < min_spread or inertias[0] <= 0:
        return 1, f"spread {spread:.4f} < min_spread {min_spread}: one level"
    c = next(
        (c for c, i in enumerate(inertias, start=1) if i <= (1.0 - explained) * inertias[0]),
        len(inertias),
    )
    rule = f"c = {c} explains {1 - inertias[c - 1] / inertias[0]:.1%} (>= {explained:.0%})"
    if c == len(inertias) and inertias[c - 1] > (1.0 - explained) * inertias[0]:
        rule = f"no c explains {explained:.0%}; taking the largest tried, c = {c}"
    while c < len(inertias) and c + 1 < n_series and inertias[c] <= split_ratio * inertias[c - 1]:
        c += 1
        rule += f"; c = {c} removes {1 - inertias[c - 1] / inertias[c - 2]:.0%} of the rest"
    return c, rule


def cluster_series(
    u_ML: np.ndarray,
    max_clusters: int,
    seed: int,
    explained: float = 0.8,
    min_spread: float = 0.01,
    split_ratio: float = 0.2,
) -> Clustering:
    """Cluster M averaged series (M, L) and order the clusters, lowest mean u on top."""
    u_ML = np.asarray(u_ML, dtype=np.float64)
    m, length = u_ML.shape
    c_max = max(1, min(max_clusters, m))
    per_module = u_ML.mean(axis=1)
    results = [_kmeans(u_ML, c, seed) for c in range(1, c_max + 1)]
    inertias = tuple(r[1] for r in results)
    scale = float(np.mean(np.abs(u_ML))) or 1.0
    spread = float(np.sqrt(inertias[0] / length)) / scale
    c, rule = choose_clusters(inertias, spread, explained, min_spread, split_ratio, m)
    labels = results[c - 1][0] if c > 1 else np.zeros(m, dtype=int)
    groups = [np.flatnonzero(labels == g) for g in np.unique(labels)]
    groups.sort(key=lambda idx: (float(per_module[idx].mean()), int(idx[0])))
    levels = tuple(tuple(int(i) for i in idx) for idx in groups)
    per_level = tuple(float(per_module[list(level)].mean()) for level in levels)
    return Clustering(
        levels, len(levels), inertias, spread, tuple(float(x) for x in per_module), per_level, rule
    )


def infer_from_runs(runs: Sequence[np.ndarray], cluster, seed: int):
    """The whole of section 6 for a set of runs' series (each (M, E_r)), as the spec's
    ``cluster`` section says: returns (Clustering, mean_ML, std_ML) of what was clustered."""
    mean_ML, std_ML = average_runs(runs, cluster.smooth, cluster.length)
    if cluster.normalise == "relative":
        scale = _shared_scale(mean_ML)
        mean_ML, std_ML = mean_ML / scale, std_ML / scale
    result = cluster_series(
        mean_ML,
        cluster.max_clusters,
        seed=seed,
        explained=cluster.explained,
        min_spread=cluster.min_spread,
        split_ratio=cluster.split_ratio,
    )
    return result, mean_ML, std_ML
