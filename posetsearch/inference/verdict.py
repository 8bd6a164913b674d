"""The verdict of an inference: "firm" only when every check passes (runs, bootstrap,
settling, stop, order, series), else "not firm" naming what failed. The order check asks
whether the clustering ordered the modules at all; the spec's ``cluster.separation`` is the
rule that decided how it split them, and the check quotes it."""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from posetsearch.clustering.cluster import Clustering
from posetsearch.inference.confidence import Confidence, SubsetSupport, _describe
from posetsearch.planning.planner import episodes_for_series


@dataclass(frozen=True)
class Check:
    """One signal of the verdict: whether it holds, and what it measured."""

    name: str
    ok: bool
    detail: str


@dataclass(frozen=True)
class Assessment:
    """The verdict on an inferred structure and the six checks behind it."""

    firm: bool
    verdict: str
    checks: tuple[Check, ...]
    subsets: tuple[SubsetSupport, ...]
    runs_for_90: int | None  # smallest subset size at which 90% infer it; None: none below n
    bootstrap: Confidence | None

    def to_json(self, names: Sequence[str]) -> dict[str, Any]:
        def named(levels):
            return [[names[i] for i in level] for level in levels]

        data: dict[str, Any] = (
            self.bootstrap.to_json(names)
            if self.bootstrap is not None
            else {"method": "bootstrap over runs", "resamples": 0}
        )
        data.update(
            {
                "verdict": self.verdict,
                "firm": self.firm,
                "checks": [{"name": c.name, "ok": c.ok, "detail": c.detail} for c in self.checks],
                "subsets": [
                    {
                        "size": s.size,
                        "subsets": s.subsets,
                        "exact": s.exact,
                        "agreement": s.agreement,
                        "alternatives": [
                            {"levels": named(lv), "count": c} for lv, c in s.alternatives
                        ],
                    }
                    for s in self.subsets
                ],
                "runs_for_90": self.runs_for_90,
            }
        )
        return data


@dataclass(frozen=True)
class Evidence:
    """What the verdict reads: the chosen levels and what the runs, the confidence measures
    and the clustering said of them, handed over in one typed value by the pipeline."""

    levels: Sequence[Sequence[int]]
    names: Sequence[str]
    episodes: Sequence[int]  # each run's episode count, one per run clustered
    smooth: int  # cluster.smooth, the window the series check measures against
    bootstrap: Confidence | None = None
    subsets: Sequence[SubsetSupport] = ()
    settled: Sequence[tuple[int, float, Any]] = ()  # the settling curve's points
    runs_at_guard: Sequence[int] = ()  # runs the step guard ended, not the stop rule
    clustering: Clustering | None = None  # its clear-knee flag and rule, for order

    @property
    def n_runs(self) -> int:
        return len(self.episodes)


def assess(evidence: Evidence, *, firm: float = 0.9) -> Assessment:
    """Combine the six signals into one verdict; "firm" needs every check to hold:

    1. runs: every leave-one-out set of runs gives the structure in at least ``firm`` of the
       cases, and at least half the runs alone give it (n >= 2);
    2. bootstrap: at least ``firm`` of the resamples give it (its distinct count is reported);
    3. settling: every point of the last quarter of the settling curve agrees fully;
    4. stop: the stop rule, not the step guard, ended every run;
    5. order: the clustering ordered the modules (more than one level, with a clear
       knee: the clustering's own flag, and its rule in its own words);
    6. series: every run has at least twice ``smooth`` episodes, so its smoothed series'
       first and last points share none.
    """
    e = evidence
    chosen, boot, subsets, names = e.levels, e.bootstrap, e.subsets, e.names
    checks = [
        _runs(subsets, e.n_runs, firm),
        _bootstrap(boot, firm),
        _settling(e.settled),
        _stop(e.runs_at_guard, e.n_runs),
        _order(chosen, len(names), e.clustering),
        _series(e.episodes, e.smooth),
    ]
    runs_for_90 = next((s.size for s in subsets if s.exact >= firm), None)
    is_firm = all(c.ok for c in checks)
    if is_firm:
        verdict = "firm: all six checks hold (runs, bootstrap, settling, stop, order, series)"
    else:
        failed = ", ".join(c.name for c in checks if not c.ok)
        alternatives = _alternatives(chosen, boot, subsets, names)
        verdict = f"not firm (failed: {failed})" + (
            f"; most likely alternatives: {alternatives}" if alternatives else ""
        )
    return Assessment(is_firm, verdict, tuple(checks), tuple(subsets), runs_for_90, boot)


def _runs(subsets: Sequence[SubsetSupport], n_runs: int, firm: float) -> Check:
    if n_runs < 2:
        return Check("runs", False, "one run: nothing to compare it with")
    by_size = {s.size: s for s in subsets}
    alone, loo = by_size[1], by_size[n_runs - 1]
    return Check(
        "runs",
        loo.exact >= firm and alone.exact >= 0.5,
        f"each run alone gives it {alone.exact:.0%} ({alone.subsets} runs), "
        f"leave-one-out {loo.exact:.0%} ({loo.subsets} sets)",
    )


def _bootstrap(boot: Confidence | None, firm: float) -> Check:
    if boot is None:
        return Check("bootstrap", False, "not measured (needs n >= 2, bootstrap > 0)")
    return Check(
        "bootstrap",
        boot.exact >= firm,
        f"{boot.exact:.0%} of {boot.resamples} resamples ({boot.distinct} distinct)",
    )


def _settling(settled: Sequence[tuple[int, float, Any]]) -> Check:
    if not settled:
        return Check("settling", False, "not measured (cluster.settling is 0)")
    last_t = settled[-1][0]
    tail = [a for t, a, _ in settled if t >= 0.75 * last_t]
    return Check(
        "settling",
        min(tail) >= 1.0,
        f"agreement over the last quarter of the settling curve: min {min(tail):.2f} "
        f"over {len(tail)} point(s)",
    )


def _stop(runs_at_guard: Sequence[int], n_runs: int) -> Check:
    return Check(
        "stop",
        not runs_at_guard,
        "the stop rule ended every run"
        if not runs_at_guard
        else f"{len(runs_at_guard)} of {n_runs} run(s) ended at the step guard",
    )


def _order(chosen: Sequence[Sequence[int]], m: int, clustering: Clustering | None) -> Check:
    """Read from the clustering's fields; its rule is quoted as it stands, never parsed."""
    rule = clustering.rule if clustering is not None else ""
    how = f" ({rule})" if rule else ""
    if m < 2:
        return Check("order", True, "one module: nothing to order")
    if len(chosen) < 2:
        return Check(
            "order",
            False,
            f"{rule or 'one level'}; nothing separated the modules, so the flat structure is "
            "the fallback, not a finding",
        )
    if clustering is not None and not clustering.clear:
        return Check("order", False, f"{len(chosen)} levels from a weak split{how}")
    return Check("order", True, f"{len(chosen)} levels{how}")


def _series(episodes: Sequence[int], smooth: int) -> Check:
    shortest, window = min(episodes), max(1, smooth)
    if shortest >= episodes_for_series(smooth):
        return Check(
            "series",
            True,
            f"the shortest run has {shortest} episodes, at least twice cluster.smooth "
            f"({window}): its smoothed series runs between windows that share no episode",
        )
    points = max(1, shortest - window + 1)
    what = (
        "one point, the run's mean: the clustering compares means, not curves"
        if points == 1
        else f"{points} points whose first and last windows overlap"
    )
    return Check(
        "series",
        False,
        f"the shortest run has {shortest} episodes, under twice cluster.smooth ({window}): "
        f"its smoothed series is {what} (a smaller cluster.smooth or longer runs)",
    )


def _alternatives(chosen, boot, subsets, names, top: int = 2) -> str:
    """The most frequent other answers, from the bootstrap (or the subsets without it)."""
    chosen_t = tuple(tuple(level) for level in chosen)
    if boot is not None:
        ranked = [(lv, f"{f:.0%} of resamples") for lv, f in boot.alternatives if lv != chosen_t]
    else:
        counts: Counter = Counter()
        for s in subsets:
            for lv, c in s.alternatives:
                counts[lv] += c
        ranked = [(lv, f"{c} subset(s)") for lv, c in counts.most_common()]
    return ", ".join(f"{_describe(lv, names)} ({what})" for lv, what in ranked[:top])
