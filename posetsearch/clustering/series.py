"""Per-run uncertainty series made comparable (steps 1-2 of the clustering): smoothed with a
moving mean over full windows, cut to the ``cluster.episodes`` window, and lined up on one
grid of training progress (or the shortest run's episodes) so that runs of different
lengths average point by point.

Shape letters: R runs, M modules, E episodes (differs per run), P smoothed points, L grid
points.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np


def moving_mean(u_ME: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over up to ``window`` episodes (the first episodes use what exists), one
    point per episode: for training curves, where every episode keeps its place."""
    u_ME = np.asarray(u_ME, dtype=np.float64)
    csum = np.cumsum(u_ME, axis=1)
    e = u_ME.shape[1]
    idx = np.arange(e)
    lo = idx - window
    upper = csum[:, idx]
    lower = np.where(lo >= 0, csum[:, np.clip(lo, 0, None)], 0.0)
    counts = np.minimum(idx + 1, window)
    return (upper - lower) / counts


def full_window_mean(u_ME: np.ndarray, window: int) -> np.ndarray:
    """Mean over every full window of ``window`` episodes: E episodes give ``E - window + 1``
    points, point ``i`` the mean of episodes ``i .. i + window - 1`` (the authors' smoothing;
    the first points are not means over fewer episodes). A series shorter than the window is
    smoothed over its whole length (one point)."""
    u_ME = np.asarray(u_ME, dtype=np.float64)
    w = max(1, min(int(window), u_ME.shape[1]))
    csum = np.concatenate([np.zeros((u_ME.shape[0], 1)), np.cumsum(u_ME, axis=1)], axis=1)
    return (csum[:, w:] - csum[:, :-w]) / w


def to_progress_grid(u_MP: np.ndarray, length: int) -> np.ndarray:
    """Resample onto ``length`` points of training progress 0..1 (runs differ in length)."""
    u_MP = np.asarray(u_MP, dtype=np.float64)
    e = u_MP.shape[1]
    if e == 1:
        return np.repeat(u_MP, length, axis=1)
    src = np.linspace(0.0, 1.0, e)
    dst = np.linspace(0.0, 1.0, length)
    return np.stack([np.interp(dst, src, row) for row in u_MP])


def _window(u_MP: np.ndarray, episodes: tuple[Any, Any]) -> np.ndarray:
    """The part of one run's smoothed points ``episodes`` names: points ``start .. end - 1``,
    or, given as fractions (floats), that share of the run's points (at least one). A run
    with no point past ``start`` keeps its last."""
    points = u_MP.shape[1]
    start, end = episodes
    if isinstance(start, float):
        # 1e-9: 0.83 * 6000 is 4979.999...; its end is point 4980 (exclusive), as for counts
        start = min(int(math.floor(start * points + 1e-9)), points - 1)
        end = max(start + 1, int(math.ceil(end * points - 1e-9)))
    return u_MP[:, start:end] if points > start else u_MP[:, -1:]


MIN_WINDOW_POINTS = 5  # fewer smoothed points than this have no shape for DTW to compare


def window_problem(runs: Sequence[np.ndarray], smooth: int, episodes: Any) -> str | None:
    """Why ``cluster.episodes`` leaves some run too little to cluster, or None: a window that
    starts past a run's end, or keeps fewer than ``MIN_WINDOW_POINTS`` of its smoothed points,
    would cluster a point or two per run and call that a structure."""
    if episodes is None:
        return None
    for r, u in enumerate(runs):
        points = full_window_mean(np.asarray(u)[:1], smooth).shape[1]
        start, end = episodes
        if not isinstance(start, float) and start >= points:
            return (
                f"[{start}, {end}] starts past the end of run {r}, whose series has {points} "
                f"smoothed point(s) ({u.shape[1]} episodes)"
            )
        kept = _window(np.zeros((1, points)), episodes).shape[1]
        if kept < MIN_WINDOW_POINTS:
            return (
                f"[{start}, {end}] keeps {kept} smoothed point(s) of run {r} ({u.shape[1]} "
                f"episodes): a window must keep at least {MIN_WINDOW_POINTS} of every run"
            )
    return None


def line_up(
    runs: Sequence[np.ndarray],
    smooth: int,
    length: int,
    align: str = "progress",
    episodes: tuple[Any, Any] | None = None,
) -> np.ndarray:
    """Every run's smoothed series on one grid, ``(R, M, L)``.

    ``episodes`` keeps the smoothed points ``start .. end - 1`` of every run (a run with fewer
    keeps what it has). ``align``: ``progress`` resamples each run onto ``length`` points of its
    own progress 0..1; ``truncate`` cuts every run to the shortest run's point count first, so
    point ``i`` is the same episode in every run, and then resamples that common range onto
    ``length`` points (a uniform thinning, to keep DTW's cost at ``length``^2).
    """
    if not runs:
        raise ValueError("no runs to average")
    smoothed = [full_window_mean(u, smooth) for u in runs]
    if episodes is not None:
        smoothed = [_window(u, episodes) for u in smoothed]
    if align == "truncate":
        shortest = min(u.shape[1] for u in smoothed)
        smoothed = [u[:, :shortest] for u in smoothed]
    return np.stack([to_progress_grid(u, length) for u in smoothed])


def average_runs(
    runs: Sequence[np.ndarray],
    smooth: int,
    length: int,
    align: str = "progress",
    episodes: tuple[Any, Any] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Smoothed, lined-up series of every run -> (mean over runs, std over runs), each (M, L)."""
    grids_RML = line_up(runs, smooth, length, align, episodes)
    return grids_RML.mean(axis=0), grids_RML.std(axis=0)
