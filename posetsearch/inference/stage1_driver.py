"""How stage 1's runs are driven through the executor: all at once, each to its own stop rule,
or, under ``probe.stop: joint``, in rounds, with a check of all their series after each
round, until :func:`posetsearch.probing.joint.decide` says the answer is settled.

A round trains every run in play to the round's episode count (each continues from the
checkpoint it paused at; :func:`posetsearch.probing.stage1.probe_run` with ``pause_at``),
through the same executor as the other stop rules. The rounds' state (runs in play, the next
round's episode count, every check so far) is kept in ``joint.json`` in the inference folder
after every check, so ``infer --resume`` continues with the same rounds and decisions: the
runs are deterministic in episodes, and so is every check.
"""

from __future__ import annotations

import csv
import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from posetsearch.errors import RunFolderError
from posetsearch.planning.planner import Plan
from posetsearch.probing.joint import JointCheck, check_runs, decide
from posetsearch.probing.run_files import finished_run, read_series
from posetsearch.probing.stage1 import finish_paused, stage1_job, stage1_payload
from posetsearch.running.jobs import Executor, Job
from posetsearch.running.runs import atomic_write_json
from posetsearch.running.summaries import ProbeRunSummary
from posetsearch.structure.file_model import FileJointCheck

STATE_FILE = "joint.json"


@dataclass
class JointState:
    """Where the rounds stand: ``runs`` in play, the ``episode`` count this round trains them
    to, the checks so far and, once stage 1 is over, why (``ended``)."""

    runs: int
    episode: int
    checks: list[JointCheck] = field(default_factory=list)
    ended: str | None = None

    def save(self, path: Path) -> None:
        atomic_write_json(
            path,
            {
                "runs": self.runs,
                "episode": self.episode,
                "ended": self.ended,
                "checks": [c.to_json() for c in self.checks],
            },
        )

    @classmethod
    def load(cls, path: Path) -> JointState:

        try:
            data = json.loads(Path(path).read_text(encoding="utf-8"))
            return cls(
                runs=int(data["runs"]),
                episode=int(data["episode"]),
                checks=[JointCheck.from_json(c) for c in data["checks"]],
                ended=data.get("ended"),
            )
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise RunFolderError(
                f"is not the state of a joint stage 1 ({type(exc).__name__}: {str(exc)[:120]}); "
                "start a new inference",
                where=str(path),
            ) from None


def steps_at(path: Path, episodes: int) -> int:
    """A run's env steps after its first ``episodes`` episodes (its ``series.csv``)."""
    with Path(path).open(encoding="utf-8", newline="") as fh:
        rows = list(csv.DictReader(fh))
    return int(float(rows[episodes - 1]["step"])) if episodes else 0


def run_stage1(
    plan: Plan,
    out_dir: Path,
    executor: Executor,
    threads: int,
    resume: bool,
    quiet: bool,
    keep: bool = False,
) -> tuple[list[ProbeRunSummary], JointState | None]:
    """Every probe job through the executor (under stop ``joint``, in rounds until the
    answer settles); results in run order, and the rounds' state."""
    if plan.stop.kind == "joint":
        return run_joint_stage1(plan, out_dir, executor, threads, quiet, keep)
    # finished runs are read (and checked) here: re-clustering a finished stage 1 starts no
    # worker, and a damaged record is refused before any run trains
    done = {j.run: finished_run(j, plan.stop, out_dir) if resume else None for j in plan.probe_jobs}
    todo = [j for j in plan.probe_jobs if done[j.run] is None]
    jobs = [
        Job(
            f"run {j.run}",
            stage1_job,
            stage1_payload(plan, j, out_dir, threads, resume, keep=keep),
            plan.stop.max_steps,
        )
        for j in todo
    ]
    ran = dict(zip([j.run for j in todo], executor.run(jobs), strict=True))
    return [done[j.run] or ran[j.run] for j in plan.probe_jobs], None


def run_joint_stage1(
    plan: Plan,
    out_dir: Path,
    executor: Executor,
    threads: int,
    quiet: bool,
    keep: bool = False,
) -> tuple[list[ProbeRunSummary], JointState]:
    """Rounds until the answer settles or a run reaches its step guard; every run in play
    then ends (its summary written). Returns the runs' summaries and the final state."""
    path = Path(out_dir) / STATE_FILE
    stop = plan.stop
    state = (
        JointState.load(path)
        if path.exists()
        else JointState(runs=stop.min_runs, episode=stop.first_check)
    )
    with executor.session():  # one pool of workers for every round
        results = _rounds(plan, out_dir, executor, threads, state, keep, quiet)
    summaries = [
        finish_paused(out_dir, r, "joint", keep) if r.stopped_by == "paused" else r for r in results
    ]
    return summaries, state


def _rounds(
    plan: Plan,
    out_dir: Path,
    executor: Executor,
    threads: int,
    state: JointState,
    keep: bool,
    quiet: bool,
) -> list[ProbeRunSummary]:
    """Round after round, a check after each, until ``state.ended``; the last round's
    summaries. The state is saved after every check."""
    spec, stop = plan.spec, plan.stop
    path = Path(out_dir) / STATE_FILE
    runs_dir = Path(out_dir) / "traces"
    while True:
        results = _round(plan, out_dir, executor, threads, state, keep)
        if state.ended is not None:
            return results  # resumed after the last check: the runs only end
        guarded = [r for r in results if r.stopped_by != "paused"]
        cut = min(r.episodes for r in results)
        series = [
            read_series(runs_dir / f"run_{r.run}" / "series.csv", plan.names)[:, :cut]
            for r in results
        ]
        steps = sum(steps_at(runs_dir / f"run_{r.run}" / "series.csv", cut) for r in results)
        check = check_runs(series, spec.cluster, spec.seed, spec.highest_u_on_top, steps)
        state.checks.append(check)
        decision = decide(state.checks, stop.stable_checks, can_add=state.runs < stop.max_runs)
        if not quiet:
            _say(plan, check, decision.stable, stop.stable_checks)
        if decision.settled:
            state.ended = f"settled: {decision.stable} checks in a row gave these levels"
        elif guarded:
            state.ended = (
                f"step guard: run {', '.join(str(r.run) for r in guarded)} reached "
                f"probe.max_steps ({stop.max_steps:,}) before the answer settled"
            )
        else:
            if decision.add_run:
                state.runs += 1
                if not quiet:
                    sys.stderr.write(
                        "  the runs cannot confirm the proposed levels: adding run "
                        f"{state.runs - 1}\n"
                    )
            state.episode += stop.check_every
        state.save(path)
        if state.ended is not None:
            return results


def _round(
    plan: Plan, out_dir: Path, executor: Executor, threads: int, state: JointState, keep: bool
) -> list[ProbeRunSummary]:
    """Every run in play trained to ``state.episode`` episodes (a run already there, or
    finished, returns at once)."""
    jobs = [
        Job(
            f"run {j.run}",
            stage1_job,
            stage1_payload(
                plan, j, out_dir, threads, resume=True, pause_at=state.episode, keep=keep
            ),
            plan.stop.max_steps,
        )
        for j in plan.probe_jobs[: state.runs]
    ]
    return executor.run(jobs)


def _say(plan: Plan, check: JointCheck, stable: int, needed: int) -> None:
    levels = " > ".join("{" + ", ".join(plan.names[i] for i in lv) + "}" for lv in check.levels)
    weakest = "-" if check.weakest_p is None else f"{check.weakest_p:.3f}"
    sys.stderr.write(
        f"  check at episode {check.episodes} ({check.runs} runs, {check.steps:,} steps): "
        f"{levels}; weakest boundary p {weakest}; "
        f"{'decided' if check.decided else 'not decided'}, stable {stable}/{needed}\n"
    )


def file_checks(checks: Sequence[JointCheck], names: Sequence[str]) -> list[FileJointCheck]:
    """The checks as the structure file records them (module names, not indices)."""
    return [
        FileJointCheck(
            episodes=c.episodes,
            steps=c.steps,
            runs=c.runs,
            levels=[[names[i] for i in level] for level in c.levels],
            p_values=[round(p, 6) for p in c.p_values],
            decided=c.decided,
        )
        for c in checks
    ]
