"""``posetsearch compare``: train several structures for the same budget and seeds, report.

Out folder (``--out``, default ``runs/<spec name>/compare``)::

    report.md                 the table, the structures side by side, the figure, run times
    table.csv                 per structure: the figures of posetsearch.training.scores (the
                              paper's Table 2 maximum on the episodes grid, the same on the
                              steps grid, final evaluation, area under the curve), intervals
    curves.png                training return (smoothed over 20 episodes) and evaluation
                              return, mean and std over seeds, against steps (paper Fig. 5)
    runs/<structure>/seed_<s>/  curve.csv, summary.json, checkpoint.pt of each run
    infer/                    the inference, when ``inferred`` had to be run first

A finished run (its ``summary.json`` exists) is never repeated when the command is re-run
with the same out folder, and an interrupted one (killed, crashed) continues from the
``resume.pt`` it saved at its last evaluation. Re-running with a different spec is refused.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from posetsearch.envs.discretise import ModuleInfo
from posetsearch.inference.pipeline import run_inference
from posetsearch.planning.planner import Plan, derive_seeds, make_plan
from posetsearch.running.executors import executor_kind, make_executor
from posetsearch.running.fingerprint import check_reusable
from posetsearch.running.jobs import Job
from posetsearch.running.progress import ProgressReporter
from posetsearch.running.provenance import write_run_header
from posetsearch.running.records import check_inference_reusable
from posetsearch.running.resume_check import check_resumable
from posetsearch.running.runs import run_folder
from posetsearch.running.summaries import TrainSummary
from posetsearch.spec import Spec
from posetsearch.structure import Structure
from posetsearch.training.compare_report import plot_curves, write_report
from posetsearch.training.compare_structures import (
    DEFAULT,
    FROM_STAGE1,
    check_compare_args,
    resolve_structures,
    stage1_run_folders,
)
from posetsearch.training.ddpg_baseline import ddpg_available, ddpg_run
from posetsearch.training.scores import StructureScores, area_under_curve, score
from posetsearch.training.seed_stats import difference
from posetsearch.training.stage2 import train_run
from posetsearch.training.warm_start import read_stage1_start


def compare_job(
    payload: dict[str, Any], progress: ProgressReporter | None = None
) -> tuple[str, int, TrainSummary]:
    """Executor entry point: one (structure, seed) run into its folder (plain-data
    arguments)."""

    spec = Spec.model_validate(payload["spec"])
    out_dir = Path(payload["out"])
    out_dir.mkdir(parents=True, exist_ok=True)
    if payload["levels"] is None:
        summary = ddpg_run(spec, payload["seed"], payload["steps"], out_dir)
    else:
        start = None
        if payload.get("from_stage1"):
            modules = [ModuleInfo(**m) for m in payload["modules"]]
            start = read_stage1_start(Path(payload["from_stage1"]), modules, spec.agent.algorithm)
        structure = Structure(
            tuple(tuple(level) for level in payload["levels"]),
            payload["independent"],
            payload["label"],
        )
        modules = [ModuleInfo(**m) for m in payload["modules"]]
        summary = train_run(
            spec,
            modules,
            structure,
            payload["seed"],
            payload["steps"],
            out_dir,
            progress=progress,
            threads=payload["threads"],
            resume=True,  # an interrupted run continues from its resume.pt
            start=start,
        )
    return payload["label"], payload["seed"], summary


@dataclass(frozen=True)
class CompareResult:
    out_dir: Path
    table: list[StructureScores]
    ran: int
    reused: int
    differences: list[dict[str, Any]] = ()  # type: ignore[assignment]

    def render(self) -> str:
        lines = [
            f"compared {len(self.table)} structures ({self.ran} runs trained, "
            f"{self.reused} reused) in {self.out_dir}:"
        ]
        lines.append(
            f"  {'structure':<14}{'max mean (episodes)':>20}{'(steps)':>9}{'final':>9}"
            f"{'area':>9}{'steps/s':>9}"
        )
        for row in self.table:
            lines.append(
                f"  {row.structure:<14}{row.max_mean_eval_return:>20.1f}"
                f"{row.max_mean_steps_return:>9.1f}{row.final_mean_eval_return:>9.1f}"
                f"{row.auc_mean:>9.1f}{row.mean_steps_per_second:>9.0f}"
            )
        for d in self.differences:
            lines.append(
                f"  {d['structure']} - {d['reference']}: best {d['best_diff']:+.1f} "
                f"[{d['best_low']:.1f}, {d['best_high']:.1f}] p = {d['best_p']:.3f} "
                f"({d['seeds']} paired seeds)"
            )
        lines.append(f"  report: {self.out_dir / 'report.md'}")
        return "\n".join(lines)


PER_SEED_METRICS = {
    "best": lambda s: float(s.best_eval_return),
    "final": lambda s: float(s.final_eval_return),
    "auc": area_under_curve,
}


def aggregate(
    labels: Sequence[str], summaries: dict[tuple[str, int], TrainSummary]
) -> list[StructureScores]:
    """The comparison table: per structure, the figures of
    :mod:`posetsearch.training.scores` over its seeds."""
    return [
        score(label, [s for (lab, _), s in sorted(summaries.items()) if lab == label])
        for label in labels
    ]


def differences(
    labels: Sequence[str],
    summaries: dict[tuple[str, int], TrainSummary],
    reference: str = "parallel",
) -> list[dict]:
    """Every other structure minus ``reference`` on each per-seed metric (the seed's best
    evaluation, its final one, its area under the curve): the mean difference with its 95%
    bootstrap interval and a two-sided permutation p-value, paired by seed (the runs of one
    seed share their environment and exploration seeds; only the structure differs).
    Empty when ``reference`` is not compared; a structure needs two seeds that both
    finished to be listed."""

    if reference not in labels:
        return []
    ref = {seed: s for (lab, seed), s in summaries.items() if lab == reference}
    rows = []
    for label in labels:
        if label == reference or label == "ddpg":
            continue
        mine = {seed: s for (lab, seed), s in summaries.items() if lab == label}
        seeds = sorted(set(mine) & set(ref))
        if len(seeds) < 2:
            continue
        row: dict[str, Any] = {"structure": label, "reference": reference, "seeds": len(seeds)}
        for name, metric in PER_SEED_METRICS.items():
            d = difference(
                [metric(mine[s]) for s in seeds], [metric(ref[s]) for s in seeds], paired=True
            )
            row[f"{name}_diff"] = d.interval.mean
            row[f"{name}_low"] = d.interval.low
            row[f"{name}_high"] = d.interval.high
            row[f"{name}_p"] = d.p_value
        rows.append(row)
    return rows


def run_compare(
    spec: Spec,
    structures: Sequence[str] | None = None,
    seeds: int = 2,
    steps: int | None = None,
    workers: int | None = None,
    out: Path | None = None,
    structure_file: Path | None = None,
    quiet: bool = False,
    argv: Sequence[str] | None = None,
    from_stage1: Path | None = None,
) -> CompareResult:
    """Train every structure for the same budget and seeds; write the report.

    A structure named ``X+stage1`` trains X from a kept stage-1 run (seed ``k`` of the
    comparison from run ``k mod n``) of ``from_stage1`` (an inference folder made with
    ``--keep-checkpoints``), or of the comparison's own inference, which then keeps them."""

    labels = (
        list(structures)
        if structures
        else [*DEFAULT, *spec.reference_structures, *(["ddpg"] if ddpg_available() else [])]
    )
    n_steps = check_compare_args(spec, labels, seeds, steps)  # before any folder is made
    if from_stage1 is not None:
        stage1_run_folders(from_stage1)  # refused before anything is written
    plan = make_plan(spec, out_dir=out, command="compare")
    with run_folder(plan.out_dir, fresh=False, kind="comparison") as out_dir:
        header = {"kind": "comparison", "structures": labels, "seeds": seeds, "steps": n_steps}
        if (out_dir / "spec.resolved.yaml").exists():  # a re-run resumes: same spec only
            check_resumable(spec, out_dir, resume=True, started=True, what="comparison")
        else:  # a new folder says at once what it is for
            write_run_header(out_dir, spec, argv, **header)
        inferred, own = _inferred_source(
            spec, labels, out_dir, structure_file, from_stage1, workers, quiet, argv
        )
        resolved = resolve_structures(labels, plan, inferred)
        run_seeds = derive_seeds(spec.seed + 7919, seeds)  # a stream apart from stage 1's
        warm = any(label.endswith(FROM_STAGE1) for label in labels)
        stage1_runs = stage1_run_folders(from_stage1 or own) if warm else []
        jobs, summaries, run_dirs = _compare_jobs(
            spec, plan, resolved, run_seeds, n_steps, out_dir, stage1_runs
        )
        reused = len(summaries)
        # every reused piece matched: the header now names this command
        write_run_header(out_dir, spec, argv, **header)

        n_workers = max(1, min(workers or os.cpu_count() or 1, len(jobs) or 1))
        threads = executor_kind(spec.executor).job_threads(spec.train.threads, n_workers)
        for job in jobs:
            job["threads"] = threads
        _run_all(spec, jobs, n_workers, threads, summaries, quiet, out_dir)
        table = aggregate(labels, summaries)
        diffs = differences(labels, summaries)

        plot_curves(labels, run_dirs, summaries, n_steps, out_dir / "curves.png")
        write_report(out_dir, spec, table, diffs, resolved, summaries, n_steps, run_seeds, argv)
    return CompareResult(out_dir, table, len(jobs), reused, diffs)


def _inferred_source(
    spec: Spec,
    labels: Sequence[str],
    out_dir: Path,
    structure_file: Path | None,
    from_stage1: Path | None,
    workers: int | None,
    quiet: bool,
    argv: Sequence[str] | None,
) -> tuple[Path | None, Path]:
    """The structure file ``inferred`` is read from, and the comparison's own inference
    folder, inferred first (keeping its runs for ``+stage1`` structures) when it is needed
    and missing, checked against this spec when it is there."""
    inferred = structure_file
    warm = [label for label in labels if label.endswith(FROM_STAGE1)]
    bases = {label.removesuffix(FROM_STAGE1) for label in labels}
    if inferred is None and {"inferred", "inverse"} & bases:
        # the kept inference's own structure, else the comparison's inference
        source = from_stage1 if from_stage1 is not None else out_dir / "infer"
        inferred = source / "structure.json"
    own = out_dir / "infer"
    needs_own = (inferred is not None and inferred == own / "structure.json") or (
        bool(warm) and from_stage1 is None
    )
    if needs_own and (own / "structure.json").exists():
        check_own_inference(spec, own)
    if needs_own and not (own / "structure.json").exists():
        run_inference(
            spec,
            out=own,
            workers=workers,
            quiet=quiet,
            argv=argv,
            resume=(own / "traces").exists(),
            keep_checkpoints=bool(warm),
        )
    return inferred, own


def _compare_jobs(
    spec: Spec,
    plan: Plan,
    resolved: dict[str, Any],
    run_seeds: Sequence[int],
    n_steps: int,
    out_dir: Path,
    stage1_runs: Sequence[Path] = (),
) -> tuple[list[dict[str, Any]], dict[tuple[str, int], TrainSummary], dict[tuple[str, int], Path]]:
    """The runs still to train (plain-data jobs), the summaries of those already finished,
    and every run's folder. Seed-major: an interrupted comparison holds whole seeds, which
    pair by seed. A ``+stage1`` structure's run of the k-th seed starts from stage-1 run
    ``k mod n``."""
    jobs, summaries, run_dirs = [], {}, {}
    for k, seed in enumerate(run_seeds):
        for label, s in resolved.items():
            run_dir = out_dir / "runs" / label / f"seed_{seed}"
            run_dirs[(label, seed)] = run_dir
            done = run_dir / "summary.json"
            if done.exists():
                summary = TrainSummary.read(done)
                check_reusable(
                    run_fingerprint(n_steps, seed, s),
                    run_fingerprint(summary.steps, summary.seed, summary.structure),
                    f"the finished run {label} seed {seed}",
                    where=str(run_dir),
                    hint="give the same --steps and --structures as before, or a new --out",
                )
                summaries[(label, seed)] = summary
                continue
            jobs.append(
                {
                    "spec": spec.model_dump(mode="json"),
                    "modules": [m.__dict__ for m in plan.modules],
                    "levels": None if s is None else [list(level) for level in s.levels],
                    "independent": False if s is None else s.independent,
                    "label": label,
                    "seed": seed,
                    "steps": n_steps,
                    "out": str(run_dir),
                    "from_stage1": str(stage1_runs[k % len(stage1_runs)])
                    if label.endswith(FROM_STAGE1)
                    else None,
                }
            )
    return jobs, summaries, run_dirs


def run_fingerprint(steps: int, seed: int, structure: Any) -> dict[str, Any]:
    """What decides a comparison run beside the spec (the folder's spec is checked on its
    own): its step budget, seed and structure."""
    if structure is None:  # ddpg
        return {"steps": steps, "seed": seed, "structure": "ddpg"}
    levels = [list(level) for level in structure.levels]
    return {"steps": steps, "seed": seed, "structure": levels or "ddpg"}


def check_own_inference(spec: Spec, infer_dir: Path) -> None:
    """The comparison's own finished inference is reused only when it was made from this
    spec (its seed and the sections that decide an inference)."""
    check_inference_reusable(
        spec,
        infer_dir,
        what="the inference in this comparison's infer/",
        hint="give the spec it was made with, or a new --out",
    )


def _run_all(
    spec: Spec,
    jobs: list[dict],
    workers: int,
    threads: int,
    summaries: dict,
    quiet: bool,
    out_dir: Path,
) -> None:

    def report(_job: Job, result: tuple[str, int, TrainSummary]) -> None:
        label, seed, s = result
        summaries[(label, seed)] = s
        if not quiet:
            sys.stderr.write(
                f"  done {label} seed {seed}: best eval {s.best_eval_return:.1f}, "
                f"{s.steps_per_second:.0f} steps/s, {s.wall_seconds:.0f} s "
                f"({len(summaries)} runs finished)\n"
            )

    if not jobs:
        return
    where = executor_kind(spec.executor).where(workers)
    if not quiet:
        sys.stderr.write(f"posetsearch compare: {len(jobs)} runs {where}\n")
    executor = make_executor(
        spec.executor,
        workers,
        quiet=quiet,  # a bar per run, and a line as each run finishes
        address=spec.ray_address,
        threads=threads,
        device=spec.device,
        where=f"--out {out_dir}",
    )
    executor.run(
        [Job(f"{j['label']} seed {j['seed']}", compare_job, j, j["steps"]) for j in jobs],
        on_done=report,
    )
