"""``posetsearch train``: one structure trained into its run folder (the folder and its lock,
the resume check, the run's header and progress bar around :func:`stage2.train_run`), and
what the command returns and prints."""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from rich.progress import Progress

from posetsearch.errors import PosetsearchError
from posetsearch.planning.choices import resolve_structure
from posetsearch.planning.planner import Plan, make_plan
from posetsearch.running.checkpoints import has_checkpoint
from posetsearch.running.progress import TaskProgress, make_progress
from posetsearch.running.provenance import write_run_header
from posetsearch.running.resume_check import check_resumable
from posetsearch.running.runs import run_folder
from posetsearch.running.summaries import TrainSummary
from posetsearch.spec import Spec
from posetsearch.structure import Structure
from posetsearch.training.stage2 import RESUME_FILE, train_run
from posetsearch.training.warm_start import Stage1Start, read_stage1_start


@dataclass(frozen=True)
class TrainResult:
    out_dir: Path
    structure: Structure
    summary: TrainSummary

    def render(self) -> str:
        s = self.summary
        best = s.best_eval_return
        return "\n".join(
            [
                f"trained {s.structure.description} for {s.steps:,} steps "
                f"({s.episodes} episodes) in {s.wall_seconds:.0f} s "
                f"({s.steps_per_second:.0f} training steps/s)",
                f"  evaluation return: final {s.final_eval_return:.1f}, best "
                + (f"{best:.1f}" if best is not None else "n/a"),
                *([threads_line(s.threads)] if s.threads else []),
                f"  outputs in {self.out_dir}: curve.csv, summary.json, checkpoint.pt (last), "
                "best.pt (best evaluation)",
                f"  play it: posetsearch evaluate {self.out_dir} --checkpoint best",
            ]
        )


def threads_line(record: dict) -> str:
    """What a run's summary says of its torch threads, in one line."""
    chosen = record.get("chosen") or []
    if not record.get("auto"):
        return f"  torch threads: {record.get('cap')} (train.threads)"
    counts = " -> ".join(str(n) for _, n in chosen) or "?"
    return (
        f"  torch threads: {counts} (train.threads: null: at most {record.get('cap')}, fewer "
        "while other processes keep cores busy)"
    )


def run_training(
    spec: Spec,
    structure: str,
    *,
    out: Path | None,
    steps: int | None,
    quiet: bool,
    argv: Sequence[str] | None,
    resume: bool,
    from_stage1: Path | None,
) -> TrainResult:
    """Train ``spec``'s agent with ``structure`` (a name or a file, as ``--structure``) in
    ``out`` (a fresh default folder when None); see :func:`posetsearch.api.train`."""
    if resume and out is None:
        raise PosetsearchError("--resume needs the --out folder of the run", "--resume")
    plan = make_plan(spec, out_dir=out, command="train")
    chosen = resolve_structure(structure, plan)
    start = None
    if from_stage1 is not None:
        start = read_stage1_start(from_stage1, plan.modules, spec.agent.algorithm)
    folder = out if out is not None else plan.out_dir.parent / f"train-{_slug(chosen.label)}"
    with run_folder(folder, fresh=out is None, kind="training run") as out_dir:
        started = (out_dir / "summary.json").exists() or has_checkpoint(out_dir / RESUME_FILE)
        check_resumable(spec, out_dir, resume, started=started, what="training run")
        plan = dataclasses.replace(plan, out_dir=out_dir)
        return _train_locked(spec, plan, chosen, out_dir, steps, quiet, argv, resume, start)


def _train_locked(
    spec: Spec,
    plan: Plan,
    chosen: Structure,
    out_dir: Path,
    steps: int | None,
    quiet: bool,
    argv: Sequence[str] | None,
    resume: bool,
    start: Stage1Start | None,
) -> TrainResult:
    n_steps = steps if steps is not None else spec.train.steps
    if n_steps < 1:
        raise PosetsearchError("must be at least 1", where="--steps")
    if not resume:
        write_run_header(out_dir, spec, argv, kind="training run", structure=chosen.describe())
    with _progress(quiet) as progress:
        bar = TaskProgress(progress, f"train {chosen.label}", n_steps) if progress else None
        summary = train_run(
            spec, plan.modules, chosen, spec.seed, n_steps, out_dir, bar, resume=resume, start=start
        )
    return TrainResult(out_dir, chosen, summary)


@contextlib.contextmanager
def _progress(quiet: bool) -> Iterator[Progress | None]:
    if quiet:
        yield None
        return
    progress = make_progress()
    with progress:
        yield progress


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "-" for c in text).strip("-") or "custom"
