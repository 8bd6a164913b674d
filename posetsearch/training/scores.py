"""How a comparison scores a structure over its seeds: each figure defined once, here.

A training run is evaluated every ``train.eval_every`` training episodes (the *periodic*
evaluations, the paper's "every 50 episodes") and once more when it ends at its step budget
(the *final* evaluation). Seeds end after different numbers of episodes, so the final
evaluation of one seed falls between periodic ones of another: it never enters an episode
grid. The figures:

- ``max_mean_eval_return`` (the paper's Table 2 figure): on the **episodes grid**, the
  training-episode counts at which every seed had a periodic evaluation, take the mean over
  seeds at each count and report the largest. NaN when the seeds share no such count (runs
  shorter than ``eval_every`` episodes).
- ``max_mean_steps_return``: the same maximum on the **steps grid**: each seed's
  evaluations (periodic and final) joined by straight lines in return against steps, the
  mean over seeds taken at every step where any seed was evaluated, between the latest
  first evaluation and the earliest last one (the maximum of the mean of the lines is at one
  of those steps, so no finer grid changes it).
- ``final_mean_eval_return``: the mean over seeds of the final evaluation.
- ``auc_mean``: the mean over seeds of each run's area under return-against-steps (all its
  evaluations) divided by the steps it spans.

Every figure has a 95% percentile bootstrap interval over seeds
(:mod:`posetsearch.training.seed_stats`); for a grid maximum the seeds are resampled and the
maximum taken again.

Legend of array suffixes: ``S`` seeds, ``E`` points of the episodes grid, ``G`` points of
the steps grid.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from posetsearch.running.summaries import TrainSummary
from posetsearch.training.seed_stats import Interval, interval, interval_of

NAN = float("nan")


def episodes_grid(runs: Sequence[TrainSummary]) -> tuple[np.ndarray, np.ndarray]:
    """``(episodes_E, returns_SE)``: the episode counts at which every run had a periodic
    evaluation, and each run's return there (final evaluations left out)."""
    per_seed = [{e.episode: float(e.ret) for e in s.periodic_evaluations} for s in runs]
    common = sorted(set.intersection(*(set(p) for p in per_seed))) if per_seed else []
    returns_SE = np.array([[p[e] for e in common] for p in per_seed], dtype=float)
    return np.array(common, dtype=int), returns_SE.reshape(len(runs), len(common))


def steps_grid(runs: Sequence[TrainSummary]) -> tuple[np.ndarray, np.ndarray]:
    """``(steps_G, returns_SG)``: every run's evaluations (final included) interpolated
    linearly at each step where any run was evaluated, within the span all runs cover."""
    curves = [
        (
            np.array([e.step for e in s.evaluations], dtype=float),
            np.array([e.ret for e in s.evaluations], dtype=float),
        )
        for s in runs
    ]
    if not curves or any(len(x) == 0 for x, _ in curves):
        return np.zeros(0), np.zeros((len(runs), 0))
    lo = max(x[0] for x, _ in curves)
    hi = min(x[-1] for x, _ in curves)
    points = np.unique(np.concatenate([x for x, _ in curves]))
    steps_G = points[(points >= lo) & (points <= hi)]
    returns_SG = np.array([np.interp(steps_G, x, y) for x, y in curves], dtype=float)
    return steps_G, returns_SG.reshape(len(runs), len(steps_G))


def returns_at(runs: Sequence[TrainSummary], step: float) -> np.ndarray:
    """Each run's evaluation return at ``step``, its evaluations joined by straight lines
    (NaN for a run not evaluated on both sides of it)."""
    out = []
    for s in runs:
        x = np.array([e.step for e in s.evaluations], dtype=float)
        y = np.array([e.ret for e in s.evaluations], dtype=float)
        inside = len(x) > 0 and x[0] <= step <= x[-1]
        out.append(float(np.interp(step, x, y)) if inside else NAN)
    return np.array(out, dtype=float)


def area_under_curve(summary: TrainSummary) -> float:
    """A run's mean evaluation return over the steps it was evaluated at: the trapezoid area
    under return-against-steps divided by the steps it spans (a run evaluated once: that
    return). Rewards learning early as well as high, unlike the maximum."""
    steps = np.array([e.step for e in summary.evaluations], dtype=float)
    rets = np.array([e.ret for e in summary.evaluations], dtype=float)
    if len(steps) < 2 or steps[-1] <= steps[0]:
        return float(rets.mean())
    area = np.sum((rets[1:] + rets[:-1]) / 2 * np.diff(steps))  # trapezoids
    return float(area / (steps[-1] - steps[0]))


def _grid_max(returns_SX: np.ndarray) -> Interval:
    """The maximum over grid points of the seed mean, with its interval over seeds (NaN on
    an empty grid)."""
    if returns_SX.shape[1] == 0:
        return Interval(NAN, NAN, NAN, len(returns_SX))
    return interval_of(returns_SX, lambda g: g.mean(axis=0).max())


@dataclass(frozen=True)
class StructureScores:
    """One structure's row of the comparison table (``table.csv``): every figure of the
    module docstring with its interval, where on its grid the maximum lies, and the run
    times."""

    structure: str
    description: str
    seeds: int
    max_mean_eval_return: float
    std_at_max: float  # std over seeds at that episode count
    max_mean_low: float
    max_mean_high: float
    max_at_episode: int | None  # where on the episodes grid the maximum lies
    grid_episodes: int  # how many episode counts every seed was evaluated at
    max_mean_steps_return: float
    max_mean_steps_low: float
    max_mean_steps_high: float
    max_at_step: int | None
    final_mean_eval_return: float
    final_low: float
    final_high: float
    auc_mean: float
    auc_low: float
    auc_high: float
    mean_steps_per_second: float
    mean_wall_seconds: float

    def row(self) -> dict[str, object]:
        """The row as ``table.csv`` writes it."""
        return asdict(self)

    def cells(self) -> list[str]:
        """The figures as the markdown tables show them (:data:`TABLE_COLUMNS`)."""
        at = "n/a" if self.max_at_episode is None else f"{self.max_at_episode:,}"
        return [
            figure(self.max_mean_eval_return, self.max_mean_low, self.max_mean_high),
            at,
            figure(self.max_mean_steps_return, self.max_mean_steps_low, self.max_mean_steps_high),
            figure(self.final_mean_eval_return, self.final_low, self.final_high),
            figure(self.auc_mean, self.auc_low, self.auc_high),
        ]


TABLE_COLUMNS = (
    "max mean (episodes)",
    "at episode",
    "max mean (steps)",
    "final eval",
    "area under curve",
)


def score(label: str, runs: Sequence[TrainSummary]) -> StructureScores:
    """The figures of ``runs`` (one finished run per seed of one structure)."""
    episodes_E, returns_SE = episodes_grid(runs)
    steps_G, returns_SG = steps_grid(runs)
    by_episode, by_steps = _grid_max(returns_SE), _grid_max(returns_SG)
    k = int(np.argmax(returns_SE.mean(axis=0))) if len(episodes_E) else None
    g = int(np.argmax(returns_SG.mean(axis=0))) if len(steps_G) else None
    final = interval([s.final_eval_return for s in runs])
    auc = interval([area_under_curve(s) for s in runs])
    return StructureScores(
        structure=label,
        description=runs[0].structure.description,
        seeds=len(runs),
        max_mean_eval_return=by_episode.mean,
        std_at_max=float(returns_SE[:, k].std()) if k is not None else NAN,
        max_mean_low=by_episode.low,
        max_mean_high=by_episode.high,
        max_at_episode=int(episodes_E[k]) if k is not None else None,
        grid_episodes=len(episodes_E),
        max_mean_steps_return=by_steps.mean,
        max_mean_steps_low=by_steps.low,
        max_mean_steps_high=by_steps.high,
        max_at_step=int(steps_G[g]) if g is not None else None,
        final_mean_eval_return=final.mean,
        final_low=final.low,
        final_high=final.high,
        auc_mean=auc.mean,
        auc_low=auc.low,
        auc_high=auc.high,
        mean_steps_per_second=float(np.mean([s.steps_per_second for s in runs])),
        mean_wall_seconds=float(np.mean([s.wall_seconds for s in runs])),
    )


def figure(value: float, low: float, high: float, digits: int = 1) -> str:
    """``mean [low, high]``, or ``n/a`` for a figure the runs cannot give (NaN)."""
    if math.isnan(value):
        return "n/a"
    return f"{value:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


DEFINITIONS = (
    "*max mean (episodes)*, the paper's Table 2 figure: the largest mean over seeds of the "
    "evaluations every `eval_every` training episodes, at the episode counts every seed "
    "reached (the final evaluation at the step budget is left out: seeds end after "
    "different episode counts); *max mean (steps)*: the same on return against steps, each "
    "seed's evaluations (the final one included) joined by straight lines; *final*: the "
    "evaluation at the step budget; *area*: the mean evaluation return over the run (area "
    "under return against steps divided by the steps it spans). Each as mean [95% bootstrap "
    "interval over seeds]."
)
