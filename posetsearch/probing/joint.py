"""``probe.stop: joint``: stage 1 stops when its answer is settled across the runs.

Algorithm 1 stops each run at a score target fixed before it began (``S = k x IS``), so a
stage 1 ends when its runs have learned a set amount, whether or not the order of the
modules is clear by then: on some robots long after (the answer was already the same at a
quarter of the episodes), on others too early (one level). The joint rule asks the answer
itself:

1. The ``n`` runs advance together, in rounds of ``probe.check_every`` episodes each (a round
   is deterministic in episodes, so an interrupted stage 1 resumes to the same answer).
2. After every round the levels are inferred from all runs' series so far, by the same
   clustering as the final inference (:func:`posetsearch.clustering.cluster.infer_from_runs`):
   a *check*.
3. A check is *decided* when it has at least two levels, the runs could test them
   (``cluster.separation: replicates``, not its fallback) and every boundary's permutation
   p-value is at most ``cluster.separation_level``.
4. Stage 1 stops once the last ``probe.stable_checks`` checks were decided with the same
   levels; the step guard ``probe.max_steps`` still bounds every run.
5. With ``probe.runs: auto`` it starts with ``probe.min_runs`` runs and adds one (up to
   ``probe.max_runs``) when the elbow has proposed the same levels of at least two for
   ``probe.stable_checks`` checks but the runs cannot confirm a boundary: more replicates,
   not more episodes, is what that answer needs. A run added catches up with the others
   before the next check.

One level is never a settled answer: a stage 1 that never separates its modules runs to its
guard and says so, as the score rule's runs that reached S with one level should have.

:func:`decide` is a pure function of the checks so far: the live stage 1, its resume and
the replay of recorded runs (``benchmarks/replay_stage1.py``) take the same decisions.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from posetsearch.clustering.cluster import infer_from_runs
from posetsearch.spec import ClusterSpec

Levels = tuple[tuple[int, ...], ...]


@dataclass(frozen=True)
class JointCheck:
    """One check: the levels of all runs' series after ``episodes`` episodes each."""

    episodes: int  # per run, at this check
    steps: int  # env steps of all runs together so far
    runs: int
    levels: Levels
    proposed: Levels  # the elbow's levels, before the replicates test merged any
    p_values: tuple[float, ...]  # each kept boundary's, top first
    decided: bool

    @property
    def weakest_p(self) -> float | None:
        return max(self.p_values) if self.p_values else None

    def to_json(self) -> dict[str, Any]:
        data = asdict(self)
        data["levels"] = [list(level) for level in self.levels]
        data["proposed"] = [list(level) for level in self.proposed]
        data["p_values"] = list(self.p_values)
        return data

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> JointCheck:
        return cls(
            episodes=int(data["episodes"]),
            steps=int(data["steps"]),
            runs=int(data["runs"]),
            levels=tuple(tuple(int(i) for i in level) for level in data["levels"]),
            proposed=tuple(tuple(int(i) for i in level) for level in data["proposed"]),
            p_values=tuple(float(p) for p in data["p_values"]),
            decided=bool(data["decided"]),
        )


def check_runs(
    series: Sequence[np.ndarray],
    cluster: ClusterSpec,
    seed: int,
    highest_on_top: bool,
    steps: int,
) -> JointCheck:
    """Infer the levels from every run's series so far (each ``(M, E)``, all of one length)."""
    episodes = {u_ME.shape[1] for u_ME in series}
    if len(episodes) != 1:
        raise ValueError(f"the runs of one check have one episode count, not {sorted(episodes)}")
    clustering = infer_from_runs(list(series), cluster, seed, highest_on_top)[0]
    sep = clustering.separation
    levels = clustering.levels
    decided = (
        len(levels) > 1
        and sep is not None
        and not sep.fallback
        and sep.separated
        and all(p <= cluster.separation_level for p in sep.p_values)
    )
    return JointCheck(
        episodes=episodes.pop(),
        steps=int(steps),
        runs=len(series),
        levels=levels,
        proposed=clustering.proposed or levels,
        p_values=sep.p_values if sep is not None else (),
        decided=bool(decided),
    )


@dataclass(frozen=True)
class JointDecision:
    """What the checks so far decide: stop (``settled``), add a run, or go on."""

    settled: bool
    add_run: bool
    stable: int  # the last checks in a row that were decided with the current levels


def decide(checks: Sequence[JointCheck], stable_checks: int, can_add: bool) -> JointDecision:
    """Steps 4-5 of the module docstring, on the checks so far (oldest first)."""
    stable = 0
    for c in reversed(checks):
        if not (c.decided and c.levels == checks[-1].levels):
            break
        stable += 1
    settled = stable >= stable_checks
    add_run = False
    if not settled and can_add and len(checks) >= stable_checks:
        recent = checks[-stable_checks:]
        same_runs = len({c.runs for c in recent}) == 1  # no run added within them
        proposal = recent[-1].proposed
        add_run = (
            same_runs
            and len(proposal) > 1
            and all(c.proposed == proposal and not c.decided for c in recent)
        )
    return JointDecision(settled=settled, add_run=add_run, stable=stable)
