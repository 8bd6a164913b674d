"""Statistics over seeds: how sure a comparison of learning runs can be.

A handful of seeds per structure is what a user can afford, so every number a comparison
reports comes with an interval over seeds, and a difference between two structures with a
p-value. Both come from scipy (``scipy.stats.bootstrap``, ``scipy.stats.permutation_test``),
seeded so that a report is reproducible.

- :func:`interval`: the mean over seeds with a percentile bootstrap interval.
- :func:`difference`: ``a - b`` over seeds with its bootstrap interval and a two-sided
  permutation p-value; paired by seed (a sign-flip test, exact for up to 10 pairs) when the
  seeds of ``a`` and ``b`` are the same runs' seeds, otherwise unpaired (labels shuffled).

With 3-5 seeds a bootstrap interval is narrow for what it knows (it never reaches past the
seeds' own range) and the smallest paired p-value is ``2 / 2**n`` (0.0625 with 5 seeds):
the report says so rather than hide it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats

LEVEL = 0.95
RESAMPLES = 9_999


@dataclass(frozen=True)
class Interval:
    """A mean over seeds and its bootstrap interval at ``level``."""

    mean: float
    low: float
    high: float
    n: int
    level: float = LEVEL

    def text(self, digits: int = 1) -> str:
        return f"{self.mean:.{digits}f} [{self.low:.{digits}f}, {self.high:.{digits}f}]"


@dataclass(frozen=True)
class Difference:
    """``a - b``: the mean difference, its interval and a two-sided p-value (NaN where no
    test can be made: a single pair, or a group of one)."""

    interval: Interval
    p_value: float
    paired: bool

    def text(self, digits: int = 1) -> str:
        how = "paired" if self.paired else "unpaired"
        return f"{self.interval.text(digits)}, p = {self.p_value:.3f} ({how})"


def _values(values: Sequence[float]) -> np.ndarray:
    x = np.asarray([float(v) for v in values], dtype=float)
    if x.ndim != 1 or len(x) == 0 or not np.all(np.isfinite(x)):
        raise ValueError("needs one or more finite values")
    return x


def interval(
    values: Sequence[float], level: float = LEVEL, seed: int = 0, resamples: int = RESAMPLES
) -> Interval:
    """Mean of ``values`` with a percentile bootstrap interval (one value: no spread)."""

    x = _values(values)
    if len(x) == 1 or np.ptp(x) == 0.0:
        m = float(x.mean())
        return Interval(m, m, m, len(x), level)
    res = stats.bootstrap(
        (x,),
        np.mean,
        confidence_level=level,
        n_resamples=resamples,
        method="percentile",  # BCa is undefined for a few identical resamples of 3 seeds
        rng=np.random.default_rng(seed),
    )
    ci = res.confidence_interval
    return Interval(float(x.mean()), float(ci.low), float(ci.high), len(x), level)


def interval_of(
    rows: Sequence[Sequence[float]],
    statistic,
    level: float = LEVEL,
    seed: int = 0,
    resamples: int = RESAMPLES,
) -> Interval:
    """``statistic(rows)`` (rows = one per seed, e.g. a seed's evaluation curve) with a
    percentile bootstrap interval over seeds: the seeds are resampled, not the points, so a
    statistic of the seed-mean curve (its maximum, Table 2's figure) gets an interval too."""

    data = np.asarray(rows, dtype=float)
    value = float(statistic(data))
    if len(data) < 2:
        return Interval(value, value, value, len(data), level)
    res = stats.bootstrap(
        (np.arange(len(data)),),
        lambda idx: float(statistic(data[np.asarray(idx, dtype=int)])),
        vectorized=False,
        confidence_level=level,
        n_resamples=resamples,
        method="percentile",
        rng=np.random.default_rng(seed),
    )
    ci = res.confidence_interval
    low, high = float(ci.low), float(ci.high)
    if not (np.isfinite(low) and np.isfinite(high)):  # every resample alike
        low = high = value
    return Interval(value, min(low, value), max(high, value), len(data), level)


def difference(
    a: Sequence[float],
    b: Sequence[float],
    paired: bool,
    level: float = LEVEL,
    seed: int = 0,
    resamples: int = RESAMPLES,
) -> Difference:
    """``mean(a) - mean(b)`` with its interval and a permutation p-value (two-sided).

    Paired: ``a[i]`` and ``b[i]`` share a seed (the same environment and exploration draws up
    to the structure), the interval is over the per-seed differences and the test flips their
    signs. Unpaired: the interval resamples each group apart and the test shuffles labels.
    """

    x, y = _values(a), _values(b)
    rng = np.random.default_rng(seed)
    if paired:
        if len(x) != len(y):
            raise ValueError("paired values need the same count")
        d = x - y
        ci = interval(d, level, seed, resamples)
        if len(d) < 2:  # no test from one pair
            return Difference(ci, float("nan"), True)
        if np.ptp(d) == 0.0 and d[0] == 0.0:
            return Difference(ci, 1.0, True)
        test = stats.permutation_test(
            (x, y),
            lambda u, v: np.mean(u - v),
            permutation_type="samples",
            alternative="two-sided",
            n_resamples=resamples,
            rng=rng,
        )
        return Difference(ci, float(test.pvalue), True)
    diff = float(x.mean() - y.mean())
    if len(x) < 2 or len(y) < 2:  # a group of one: no resampling, no test
        return Difference(Interval(diff, diff, diff, len(x), level), float("nan"), False)
    res = stats.bootstrap(
        (x, y),
        lambda u, v: np.mean(u) - np.mean(v),
        confidence_level=level,
        n_resamples=resamples,
        method="percentile",
        rng=rng,
    )
    ci = res.confidence_interval
    test = stats.permutation_test(
        (x, y),
        lambda u, v: np.mean(u) - np.mean(v),
        permutation_type="independent",
        alternative="two-sided",
        n_resamples=resamples,
        rng=rng,
    )
    interval_ = Interval(diff, float(ci.low), float(ci.high), len(x), level)
    return Difference(interval_, float(test.pvalue), False)
