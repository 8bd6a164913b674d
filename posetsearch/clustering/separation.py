"""Whether modules, or two adjacent levels, differ by more than the runs disagree about them:
the ``replicates`` separation rule (``cluster.separation``).

Stage 1's ``n`` runs are repeated measurements. A level boundary is real when every run sees
the gap, not when the averaged series happen to lie apart: a 0.2% gap that all runs show is an
order, a 3% gap that flips from run to run is not. So the test works on each run's own
series, lined up on the grid (not DTW-warped: warping lines a constant offset on a rising
curve up with the curve and hides it):

- each run ``r`` gives each module ``i`` an *offset* ``o_ri``: its mean, over the grid, of
  its u minus the modules' mean u at that point;
- the statistic is how far the groups' run-mean offsets lie apart (the between-group sum of
  squares of ``mean_r o_ri``);
- under "no order", the module labels are exchangeable within each run, so the null
  distribution permutes them within every run independently; ``p`` is the share of
  permutations at least as extreme (observed counted in, seeded Monte Carlo).

A run that appears more than once (a bootstrap resample of the runs draws with
replacement) is one measurement counted more than once: its copies weigh in the statistic
and share one relabelling, so that copies of one run cannot agree with each other as if
they were replicates; the test counts distinct runs.

A gap every run shows survives only the few permutations that map groups onto groups in
every run; a gap that flips is matched by many. The smallest p a test can give is that share,
``(group-preserving relabellings) / (m!)^R``: with 2 runs of 3 modules it is 1/6, so no gap
can be significant at 0.05 and the rule falls back to ``spread`` (and says so).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

PERMUTATIONS = 4999


@dataclass(frozen=True)
class SeparationTest:
    """One permutation test: the statistic, its p-value and the smallest p it could give."""

    statistic: float
    p_value: float
    smallest_p: float
    runs: int

    def text(self) -> str:
        return f"permutation p = {self.p_value:.3f} over {self.runs} runs"


def module_offsets(u_RML: np.ndarray) -> np.ndarray:
    """``o_RM``: per run, each module's mean deviation from the modules' mean over the grid."""
    u_RML = np.asarray(u_RML, dtype=np.float64)
    return (u_RML - u_RML.mean(axis=1, keepdims=True)).mean(axis=2)


def distinct_runs(o_RM: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The distinct rows of ``o_RM`` and how many times each appears: copies of a run (a
    resample drawn with replacement) are one measurement."""
    o_RM = np.asarray(o_RM, dtype=np.float64)
    _, first, counts = np.unique(o_RM, axis=0, return_index=True, return_counts=True)
    keep = np.argsort(first)  # in the runs' own order: distinct runs test as before
    return o_RM[first[keep]], counts[keep].astype(np.float64)


def _between(o_RM: np.ndarray, labels: np.ndarray, weights_R: np.ndarray | None = None) -> float:
    """Between-group sum of squares of the run-mean offsets (``labels``: a group per column;
    ``weights_R``: how many times each run counts)."""
    mean_M = np.average(o_RM, axis=0, weights=weights_R)
    grand = mean_M.mean()
    total = 0.0
    for g in np.unique(labels):
        members = mean_M[labels == g]
        total += len(members) * (members.mean() - grand) ** 2
    return float(total)


def smallest_p(sizes: Sequence[int], runs: int) -> float:
    """The least p a within-run permutation test of this partition can give: relabellings
    that map the groups onto groups (the same in every run) over all ``(m!)^R``."""
    m = sum(sizes)
    same_size = math.prod(math.factorial(k) for k in Counter(sizes).values())
    within = math.prod(math.factorial(s) for s in sizes)
    return same_size * within**runs / math.factorial(m) ** runs


def _decidable(runs: int, modules: int, level: float) -> bool:
    """Whether ``runs`` distinct runs of ``modules`` modules can give a p at ``level``."""
    return runs >= 2 and smallest_p([1] * modules, runs) <= level


def can_decide(u_RML: np.ndarray, level: float) -> bool:
    """Whether the replicates rule can decide on these runs (copies of a run count once), or
    leaves the decision to the spread rule."""
    return _decidable(*distinct_runs(module_offsets(u_RML))[0].shape, level)


def group_gap_test(
    o_RM: np.ndarray,
    groups: Sequence[Sequence[int]],
    seed: int = 0,
    permutations: int = PERMUTATIONS,
    weights_R: np.ndarray | None = None,
) -> SeparationTest:
    """Do the ``groups`` of modules (columns of ``o_RM``) differ by more than the runs
    disagree? Modules outside every group are left out; ``weights_R``: how many times each
    (distinct) run counts."""
    columns = [i for g in groups for i in g]
    sub_RM = np.asarray(o_RM, dtype=np.float64)[:, columns]
    labels = np.array([j for j, g in enumerate(groups) for _ in g])
    observed = _between(sub_RM, labels, weights_R)
    rng = np.random.default_rng(seed)
    runs, m = sub_RM.shape
    at_least = 0
    for _ in range(permutations):
        order = np.argsort(rng.random((runs, m)), axis=1)  # an independent shuffle per run
        shuffled = np.take_along_axis(sub_RM, order, axis=1)
        at_least += _between(shuffled, labels, weights_R) >= observed * (1 - 1e-12)
    p = (1 + at_least) / (1 + permutations)
    return SeparationTest(observed, float(p), smallest_p([len(g) for g in groups], runs), runs)


@dataclass(frozen=True)
class Separation:
    """The replicates rule's outcome: the levels it kept and what it found, in words."""

    levels: tuple[tuple[int, ...], ...]
    detail: str
    separated: bool  # every boundary kept was significant at the level
    fallback: bool = False  # the runs could not decide: the spread rule stands
    # each kept boundary's permutation p-value, top boundary first (empty: one level, or
    # the runs could not decide)
    p_values: tuple[float, ...] = ()

    @property
    def weakest_p(self) -> float | None:
        """The largest p-value of a kept boundary: how close the answer is to losing one."""
        return max(self.p_values) if self.p_values else None


def separate(
    u_RML: np.ndarray,
    levels: Sequence[Sequence[int]],
    level: float,
    seed: int = 0,
    permutations: int = PERMUTATIONS,
) -> Separation:
    """Keep the boundaries of ``levels`` (top first, module indices) that the runs support.

    1. One run, or too few runs for any test of all modules to reach ``level``: nothing is
       decided here (``fallback``; the spread rule stands), said so.
    2. Every adjacent pair of levels is tested on its own modules (the question the levels
       ask; a test of every module against every other would also ask whether the modules
       of one level differ, and dilute the answer); the least supported
       boundary whose p exceeds ``level`` is merged, and the tests repeat, until every
       boundary left is significant. A boundary too small for its test to reach ``level``
       (two single modules over 3 runs) is kept as the elbow chose it, and said so.
    """
    o_RM, weights_R = distinct_runs(module_offsets(u_RML))
    runs, m = o_RM.shape
    levels = [tuple(int(i) for i in lv) for lv in levels]
    if not _decidable(runs, m, level):
        why = "one run" if runs < 2 else f"{runs} runs of {m} modules"
        floor = 1.0 if runs < 2 else smallest_p([1] * m, runs)
        return Separation(
            tuple(levels),
            f"replicates cannot separate ({why}: smallest p {floor:.3f} > {level:g}); "
            "the spread rule decided",
            separated=len(levels) > 1,
            fallback=True,
        )
    notes: list[str] = []
    while len(levels) > 1:
        tests = []
        for j in range(len(levels) - 1):
            t = group_gap_test(o_RM, [levels[j], levels[j + 1]], seed + j, permutations, weights_R)
            tests.append((j, t))
        weak = [(j, t) for j, t in tests if t.p_value > level and t.smallest_p <= level]
        if not weak:
            untestable = [j for j, t in tests if t.smallest_p > level]
            notes += [f"runs agree on L{j}|L{j + 1}: {t.text()}" for j, t in tests]
            if untestable:
                notes.append(f"boundary {untestable} too small to test, kept")
            return Separation(
                tuple(levels),
                "; ".join(notes),
                separated=not untestable,
                p_values=tuple(t.p_value for _, t in tests),
            )
        j, t = max(weak, key=lambda jt: jt[1].p_value)
        notes.append(
            f"merged L{j} and L{j + 1}: they differ by no more than the runs disagree "
            f"({t.text()} > {level:g})"
        )
        levels[j : j + 2] = [tuple(sorted(levels[j] + levels[j + 1]))]
    return Separation(tuple(levels), "; ".join(notes) + ": one level", separated=False)
