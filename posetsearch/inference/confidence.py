"""How firm an inferred structure is, from six checks that each say something different.

The paper gives no such measure; our own Hopper measurements found the answer
flipping between runs, so every inference reports one.

- **Subsets of runs**: infer from every run alone, from every leave-one-out set, and from
  every subset size in between (sampled when there are many): how often a user with fewer
  runs would get the same structure, and how many runs that takes to reach 90%.
- **Bootstrap**: resample the ``n`` runs with replacement ``B`` times (seeded), re-run the
  averaging, clustering and ordering on each resample, and count for every pair of modules how
  often one is above the other or they share a level. With ``n`` runs there are only
  ``C(2n - 1, n)`` distinct resamples (10 for n = 3): the bootstrap alone cannot say "firm".
- **Settling**: re-infer from the first ``t`` episodes of every run for growing ``t`` and
  record the agreement with the final structure; the last quarter of that curve must agree.
- **Stop rule**: whether the stop rule ended every run, or the step guard cut some short.

- **Separation**: whether the clustering found an order at all. One level (the series
  alike, or no knee) is the fallback when nothing separates the modules, not evidence for a
  flat structure, so it is never "firm"; every seed then "agrees" on it for the same reason.
- **Series**: whether every run is long enough for its smoothed series to be a curve. The
  moving mean over ``cluster.smooth`` episodes (full windows) turns a run of fewer episodes
  into one point, its mean; under twice the window its first and last points still share
  episodes. The clustering then compares means, not curves, and settling over such series
  agrees with itself trivially (HalfCheetah-v5's runs reach S in about 50 episodes).

The verdict is "firm" only when all six hold (:func:`assess`); otherwise it names the
checks that failed and the most likely alternatives.
"""

from __future__ import annotations

import itertools
import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from posetsearch.clustering.cluster import infer_levels
from posetsearch.spec import ClusterSpec


def relation(levels: Sequence[Sequence[int]], a: int, b: int) -> int:
    """-1 if ``a`` is above ``b``, 0 on the same level, +1 below."""
    where = {m: j for j, level in enumerate(levels) for m in level}
    return int(np.sign(where[a] - where[b]))


def agreement(x: Sequence[Sequence[object]], y: Sequence[Sequence[object]]) -> float:
    """Fraction of module pairs whose relation (above, same level, below) is the same in
    both structures; 1.0 is an identical structure. Works on names or indices."""
    lx = {m: j for j, level in enumerate(x) for m in level}
    ly = {m: j for j, level in enumerate(y) for m in level}
    if set(lx) != set(ly):
        raise ValueError("structures over different modules")
    mods = sorted(lx, key=str)
    pairs = [(a, b) for i, a in enumerate(mods) for b in mods[i + 1 :]]
    if not pairs:
        return 1.0
    same = sum(np.sign(lx[a] - lx[b]) == np.sign(ly[a] - ly[b]) for a, b in pairs)
    return float(same) / len(pairs)


@dataclass(frozen=True)
class Confidence:
    """Bootstrap support of a structure (module indices as in the chosen levels)."""

    resamples: int
    exact: float  # fraction of resamples giving exactly the chosen structure
    above_MM: np.ndarray  # above_MM[a, b]: fraction with a above b
    same_MM: np.ndarray  # fraction with a and b on one level
    alternatives: tuple[tuple[tuple[tuple[int, ...], ...], float], ...]  # most frequent first
    verdict: str
    distinct: int = 0  # distinct resamples (multisets of runs) among them

    def to_json(self, names: Sequence[str]) -> dict:
        def named(levels):
            return [[names[i] for i in level] for level in levels]

        return {
            "method": "bootstrap over runs",
            "resamples": self.resamples,
            "distinct_resamples": self.distinct,
            "exact": self.exact,
            "verdict": self.verdict,
            "pairs": [
                {
                    "a": names[a],
                    "b": names[b],
                    "a_above": float(self.above_MM[a, b]),
                    "same_level": float(self.same_MM[a, b]),
                    "b_above": float(self.above_MM[b, a]),
                }
                for a in range(len(names))
                for b in range(a + 1, len(names))
            ],
            "alternatives": [
                {"levels": named(levels), "fraction": frac} for levels, frac in self.alternatives
            ],
        }


def _describe(levels, names) -> str:
    return " > ".join("{" + ", ".join(names[i] for i in level) + "}" for level in levels)


def bootstrap(
    runs: Sequence[np.ndarray],
    chosen: Sequence[Sequence[int]],
    cluster: ClusterSpec,
    seed: int,
    resamples: int,
    names: Sequence[str],
    firm: float = 0.9,
    highest_on_top: bool = False,
) -> Confidence:
    """Resample the runs with replacement ``resamples`` times and re-infer each time."""
    m = runs[0].shape[0]
    rng = np.random.default_rng(np.random.SeedSequence([seed, 8]))
    counts: Counter = Counter()
    above = np.zeros((m, m))
    same = np.zeros((m, m))
    cache: dict[tuple[int, ...], tuple[tuple[int, ...], ...]] = {}
    for _ in range(resamples):
        pick = tuple(sorted(rng.integers(0, len(runs), size=len(runs)).tolist()))
        if pick not in cache:  # with few runs most resamples repeat: cluster each once
            cache[pick] = infer_levels([runs[i] for i in pick], cluster, seed, highest_on_top)
        levels = cache[pick]
        counts[levels] += 1
        where = {mod: j for j, level in enumerate(levels) for mod in level}
        for a in range(m):
            for b in range(m):
                if a != b:
                    above[a, b] += where[a] < where[b]
                    same[a, b] += where[a] == where[b]
    above /= resamples
    same /= resamples
    chosen_t = tuple(tuple(level) for level in chosen)
    exact = counts[chosen_t] / resamples
    ranked = tuple((levels, n / resamples) for levels, n in counts.most_common())
    possible = math.comb(2 * len(runs) - 1, len(runs))
    if exact >= firm:
        verdict = (
            f"{exact:.0%} of {resamples} resamples ({len(cache)} distinct of {possible} "
            "possible) give this structure"
        )
    else:
        top = [lv for lv, _ in ranked[:2]]
        if len(top) == 1:
            top.append(chosen_t)
        verdict = (
            f"ambiguous between {_describe(top[0], names)} ({counts[top[0]] / resamples:.0%}) "
            f"and {_describe(top[1], names)} ({counts[top[1]] / resamples:.0%})"
        )
    return Confidence(resamples, exact, above, same, ranked, verdict, len(cache))


def settling(
    runs: Sequence[np.ndarray],
    final: Sequence[Sequence[int]],
    cluster: ClusterSpec,
    seed: int,
    points: int = 10,
    highest_on_top: bool = False,
) -> list[tuple[int, float, tuple[tuple[int, ...], ...]]]:
    """Re-infer from the first ``t`` episodes of every run for growing ``t``:
    ``[(t, agreement with final, levels), ...]``."""
    shortest = min(r.shape[1] for r in runs)
    ts = sorted({int(t) for t in np.linspace(max(2, shortest // points), shortest, points)})
    out = []
    for t in ts:
        levels = infer_levels([r[:, :t] for r in runs], cluster, seed, highest_on_top)
        out.append((t, agreement(levels, final), levels))
    return out


@dataclass(frozen=True)
class SubsetSupport:
    """How often subsets of ``size`` runs infer the chosen structure."""

    size: int
    subsets: int  # subsets inferred (all of them, or a seeded sample)
    exact: float  # fraction giving exactly the chosen structure
    agreement: float  # mean pairwise agreement with it
    alternatives: tuple[tuple[tuple[tuple[int, ...], ...], int], ...]  # other answers, counts


def subset_support(
    runs: Sequence[np.ndarray],
    chosen: Sequence[Sequence[int]],
    cluster: ClusterSpec,
    seed: int,
    max_subsets: int = 10,
    highest_on_top: bool = False,
) -> list[SubsetSupport]:
    """Infer from subsets of the runs for every size 1 .. n - 1: each run alone, ..., each
    leave-one-out set. Sizes with more than ``max_subsets`` subsets are sampled (seeded)."""
    n = len(runs)
    chosen_t = tuple(tuple(level) for level in chosen)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 9]))
    out = []
    for size in range(1, n):
        combos = list(itertools.combinations(range(n), size))
        if len(combos) > max_subsets:
            pick = rng.choice(len(combos), size=max_subsets, replace=False)
            combos = [combos[i] for i in sorted(pick)]
        answers = [
            infer_levels([runs[i] for i in combo], cluster, seed, highest_on_top)
            for combo in combos
        ]
        counts = Counter(answers)
        others = tuple((lv, c) for lv, c in counts.most_common() if lv != chosen_t)
        out.append(
            SubsetSupport(
                size,
                len(answers),
                counts[chosen_t] / len(answers),
                float(np.mean([agreement(a, chosen_t) for a in answers])),
                others,
            )
        )
    return out
