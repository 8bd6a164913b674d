"""From per-run uncertainty series to ordered levels (docs/concepts.md sections 5-6, 8).

Shape letters: R runs, M modules, E episodes (differs per run), P smoothed points, L grid
points.

1. smooth every series with a moving mean over full windows (the authors': 100 episodes;
   steps 1-2 are :mod:`posetsearch.clustering.series`);
2. optionally keep one episode range, then line the runs up (a common grid of training
   progress, or the shortest run's episodes) and average them;
3. DTW k-means (tslearn) for c = 1..c_max, pick c with the documented elbow rule;
4. order clusters by mean uncertainty, lowest (most confident) on top, unless the estimator's
   orientation says the highest (u_sigma as the authors' code orders it).
The series are not z-normalised: the ordering uses their level (docs/concepts.md section 6).
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from posetsearch.clustering.numba_cache import enable_tslearn_cache
from posetsearch.clustering.separation import Separation, can_decide, separate
from posetsearch.clustering.series import line_up, window_problem
from posetsearch.errors import PosetsearchError
from posetsearch.spec import ClusterSpec

with warnings.catch_warnings():  # tslearn warns on import of optional packages it lacks (h5py)
    warnings.simplefilter("ignore")
    from tslearn.clustering import TimeSeriesKMeans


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
    inertias: tuple[float, ...]  # for c = 1, 2, ... as fitted
    spread: float  # RMS DTW distance to the common centroid / mean |u|
    per_module: tuple[float, ...]  # mean u of each module over the grid
    per_level: tuple[float, ...]
    rule: str
    candidates: tuple[int, ...] = ()  # the cluster counts the rule could answer
    knee_scores: tuple[float, ...] = ()  # knee: Kneedle's difference curve per fitted c
    clear: bool = True  # False: the rule found no clear knee (the summary says so)
    # with cluster.separation: replicates, what the runs' own test kept of the proposed
    # levels (``proposed``: the elbow's levels before it)
    separation: Separation | None = None
    proposed: tuple[tuple[int, ...], ...] | None = None


def _kmeans(u_NL: np.ndarray, c: int, seed: int):
    enable_tslearn_cache()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = TimeSeriesKMeans(
            n_clusters=c, metric="dtw", max_iter=50, n_init=2, random_state=seed
        )
        labels = model.fit_predict(u_NL[:, :, None])
    return labels, float(model.inertia_)


def candidate_counts(m: int, max_clusters: int, one_per_level: bool = False) -> tuple[int, ...]:
    """The cluster counts an elbow rule may answer: ``1 .. min(max_clusters, m - 1)`` for
    ``m >= 3`` (one module per level, ``c = m``, is the trivial split DTW k-means fits with
    zero inertia, not an inferred structure), ``1 .. m`` when ``one_per_level`` or ``m <= 2``."""
    top = m if one_per_level or m <= 2 else m - 1
    return tuple(range(1, max(1, min(max_clusters, top)) + 1))


def knee_scores(inertias: Sequence[float]) -> tuple[float, ...]:
    """Kneedle's difference curve (Satopaa et al. 2011) of a decreasing inertia curve, one
    value per fitted c: with c and inertia both scaled to 0..1, how far the curve lies below
    the straight line from its first point to its last. The knee is its maximum.

    Written out rather than taken from ``kneed`` (whose ``y_difference`` is the same curve,
    checked in the tests): kneed's knee detection also needs the difference curve to fall
    again after its maximum, so on a 3-point curve (m = 3 modules) it finds no knee at all.
    """
    y = np.asarray(inertias, dtype=np.float64)
    # tslearn reports an infinite inertia when c exceeds the distinct series (empty clusters)
    if len(y) < 3 or not np.isfinite(y).all() or not y.max() > y.min():
        return tuple(0.0 for _ in y)
    x_norm = np.linspace(0.0, 1.0, len(y))
    y_norm = (y - y.min()) / (y.max() - y.min())
    return tuple(float(v) for v in (1.0 - y_norm) - x_norm)


def choose_knee(
    inertias: Sequence[float],
    candidates: Sequence[int],
    spread: float,
    min_spread: float,
    knee_min: float = 0.1,
    split_ratio: float = 0.2,
) -> tuple[int, str, tuple[float, ...], bool]:
    """The default elbow rule (``cluster.elbow: knee``): returns (c, rule text, the knee
    scores of every fitted c, clear).

    1. Alike series (``spread < min_spread``: their RMS DTW distance to one common centroid is
       a small fraction of their level): c = 1.
    2. Else the candidate ``c >= 2`` whose point lies furthest below the chord of the inertia
       curve (Kneedle's difference curve, :func:`knee_scores`; ties: the smaller c). The curve
       is fitted one count past the largest candidate, so every candidate can be its knee.
    3. No candidate lies below the chord (scores <= 0: the curve is straight or bends the
       wrong way, each split removing at least as much as the one before): no clear knee,
       c = 1 (one level), said so.
    4. A knee scoring below ``knee_min`` is kept but reported as no clear knee.
    5. Then, while the next allowed split still removes most of what is left
       (``I(c + 1) <= split_ratio x I(c)``), take it: a first drop that dominates the curve
       hides a second clear split from the chord (three evenly spaced groups give
       I = (18, 1.7, 0.02, ...), whose chord knee is c = 2).
    For m = 3 (inertias I1, I2, ~0) this is: c = 2 when I2 < I1 / 2, else one level.
    """
    # past c = m no split can do better than zero: a short curve (m = 2, or c = m allowed)
    # is extended with zeros so that its largest candidate is not its last point
    inertias = list(inertias) + [0.0] * max(0, max(candidates) + 1 - len(inertias))
    scores = knee_scores(inertias)
    if spread < min_spread or inertias[0] <= 0:
        return 1, f"spread {spread:.4f} < min_spread {min_spread}: one level", scores, True
    many = [c for c in candidates if c >= 2 and c <= len(scores)]
    if not many:
        return 1, "only c = 1 can be answered", scores, True
    c = max(many, key=lambda c: (scores[c - 1], -c))
    if scores[c - 1] <= 0:
        return (
            1,
            f"no clear knee: the inertia curve does not bend below its chord at any c in "
            f"{many[0]}..{many[-1]}; one level",
            scores,
            False,
        )
    explained = 1 - inertias[c - 1] / inertias[0]
    rule = f"knee at c = {c} (score {scores[c - 1]:.2f}), explains {explained:.1%}"
    clear = scores[c - 1] >= knee_min
    if not clear:
        rule += f"; no clear knee (score below knee_min {knee_min:g})"
    while c + 1 in many and inertias[c] <= split_ratio * inertias[c - 1]:
        c += 1
        rule += f"; c = {c} removes {1 - inertias[c - 1] / inertias[c - 2]:.0%} of the rest"
    return c, rule, scores, clear


def choose_clusters(
    inertias: Sequence[float],
    spread: float,
    explained: float,
    min_spread: float,
    split_ratio: float = 0.2,
    n_series: int | None = None,
) -> tuple[int, str]:
    """The explained-dispersion rule (``cluster.elbow: explained``), with c = 1 possible.
    ``inertias`` holds only the counts it may answer.

    1. Alike series (``spread < min_spread``): c = 1.
    2. Else the smallest c whose inertia is at most ``(1 - explained)`` x inertia(1): the
       first c that explains ``explained`` of the dispersion (Thorndike's elbow, automated;
       Kodinariya & Makwana 2013 survey it); the largest allowed c when none does.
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
        rule = f"no c explains {explained:.0%}; taking the largest allowed, c = {c}"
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
    elbow: str = "knee",
    knee_min: float = 0.1,
    one_per_level: bool = False,
    highest_on_top: bool = False,
) -> Clustering:
    """Cluster M averaged series (M, L) and order the clusters: lowest mean u on top, or the
    highest with ``highest_on_top`` (u_sigma in the authors' orientation)."""
    u_ML = np.asarray(u_ML, dtype=np.float64)
    m, length = u_ML.shape
    candidates = candidate_counts(m, max_clusters, one_per_level)
    # the chord must end past the largest candidate: fit one count more where it exists
    fitted = min(candidates[-1] + 1, m) if elbow == "knee" else candidates[-1]
    per_module = u_ML.mean(axis=1)
    results = [_kmeans(u_ML, c, seed) for c in range(1, fitted + 1)]
    # tslearn reports an infinite inertia when c exceeds the distinct series (an empty
    # cluster): such a c fits no better than the count before it
    inertias_c: list[float] = []
    for _, inertia in results:
        ok = np.isfinite(inertia) or not inertias_c
        inertias_c.append(float(inertia) if ok else inertias_c[-1])
    inertias = tuple(inertias_c)
    scale = float(np.mean(np.abs(u_ML))) or 1.0
    spread = float(np.sqrt(inertias[0] / length)) / scale
    scores: tuple[float, ...] = ()
    clear = True
    if elbow == "knee":
        c, rule, scores, clear = choose_knee(
            inertias, candidates, spread, min_spread, knee_min, split_ratio
        )
    else:
        allowed = inertias[: len(candidates)]
        c, rule = choose_clusters(allowed, spread, explained, min_spread, split_ratio, m)
    labels = results[c - 1][0] if c > 1 else np.zeros(m, dtype=int)
    groups = [np.flatnonzero(labels == g) for g in np.unique(labels)]
    sign = -1.0 if highest_on_top else 1.0
    groups.sort(key=lambda idx: (sign * float(per_module[idx].mean()), int(idx[0])))
    levels = tuple(tuple(int(i) for i in idx) for idx in groups)
    per_level = tuple(float(per_module[list(level)].mean()) for level in levels)
    return Clustering(
        levels,
        len(levels),
        inertias,
        spread,
        tuple(float(x) for x in per_module),
        per_level,
        rule,
        candidates,
        scores,
        clear,
    )


def infer_from_runs(runs: Sequence[np.ndarray], cluster, seed: int, highest_on_top: bool = False):
    """The whole of section 6 for a set of runs' series (each (M, E_r)), as the spec's
    ``cluster`` section says: returns (Clustering, mean_ML, std_ML) of what was clustered.
    ``highest_on_top``: see :attr:`posetsearch.spec.Spec.highest_u_on_top`.

    ``cluster.separation: replicates`` replaces the spread gate by the runs themselves
    (:mod:`posetsearch.clustering.separation`): the elbow rule proposes levels from the averaged
    series, and a boundary stays only where the runs' own lined-up series support it at
    ``cluster.separation_level``; with too few runs to test, the spread rule decides."""
    if (problem := window_problem(runs, cluster.smooth, cluster.episodes)) is not None:
        raise PosetsearchError(
            f"{problem}; the runs are kept: change it and re-cluster them",
            where="cluster.episodes",
        )
    grids_RML = line_up(runs, cluster.smooth, cluster.length, cluster.align, cluster.episodes)
    if cluster.normalise == "relative":
        grids_RML = grids_RML / _shared_scale(grids_RML.mean(axis=0))
    mean_ML, std_ML = grids_RML.mean(axis=0), grids_RML.std(axis=0)
    replicates = getattr(cluster, "separation", "spread") == "replicates"
    testable = replicates and can_decide(grids_RML, cluster.separation_level)
    result = cluster_series(
        mean_ML,
        cluster.max_clusters,
        seed=seed,
        explained=cluster.explained,
        min_spread=0.0 if testable else cluster.min_spread,
        split_ratio=cluster.split_ratio,
        elbow=cluster.elbow,
        knee_min=cluster.knee_min,
        one_per_level=cluster.one_per_level,
        highest_on_top=highest_on_top,
    )
    if replicates:
        result = _apply_separation(result, grids_RML, cluster.separation_level, seed)
    return result, mean_ML, std_ML


def infer_levels(
    runs: Sequence[np.ndarray], cluster: ClusterSpec, seed: int, highest_on_top: bool = False
) -> tuple[tuple[int, ...], ...]:
    """Averaging, clustering and ordering of a set of runs' series (M, E_r) -> levels."""
    return infer_from_runs(runs, cluster, seed, highest_on_top)[0].levels


def _apply_separation(result: Clustering, grids_RML: np.ndarray, level: float, seed: int):
    """The clustering with the levels the replicates support (merged where they do not)."""

    sep = separate(grids_RML, result.levels, level, seed=seed)
    per_module = np.asarray(result.per_module)
    per_level = tuple(float(per_module[list(lv)].mean()) for lv in sep.levels)
    return dataclasses.replace(
        result,
        levels=sep.levels,
        n_clusters=len(sep.levels),
        per_level=per_level,
        rule=f"{result.rule}; {sep.detail}",
        clear=result.clear and (sep.separated or sep.fallback or len(sep.levels) == 1),
        separation=sep,
        proposed=result.levels,
    )
