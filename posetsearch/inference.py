"""``posetsearch infer``: n stage-1 runs in worker processes, then clustering and the file.

Run folder (``--out``, default ``runs/<spec name>/infer``)::

    structure.json          the portable structure file
    spec.resolved.yaml      the spec as validated, overrides applied
    provenance.json         version, command line, seed, packages, machine, time
    series_mean.csv         averaged series on the progress grid (mean and std per module)
    uncertainty.png         per-module series, mean and spread over runs (paper Fig. 3)
    elbow.png               inertia against the cluster count, the chosen c marked
    confidence.png          bootstrap: how often each module is above / level with another
    settling.png            agreement with the final structure, inferred from the first t episodes
    structure.png           modules by level with their edges (paper Fig. 4)
    traces/run_<i>/series.csv    episode, step, return, u per module (appended live)
    traces/run_<i>/summary.json  seed, steps, wall time, IS, S, whether S was reached
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import json
import multiprocessing as mp
import os
import queue as queue_mod
import time
import warnings
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .envs.make import ModuleInfo
from .errors import PosetsearchError
from .planner import Plan, ProbeJob, make_plan
from .spec import Spec
from .structure import Structure, StructureFile, build_file, parallel


class _QueueProgress:
    """Sends a worker's progress to the parent, which draws the bars."""

    def __init__(self, q: Any, run: int) -> None:
        self.q, self.run = q, run

    def update(self, step: int, episode: Any) -> None:
        self.q.put((self.run, step, None if episode is None else float(episode.ret)))


def probe_run(
    spec: Spec,
    modules: Sequence[ModuleInfo],
    job: ProbeJob,
    out_dir: Path,
    threads: int | None,
    progress: Any = None,
    resume: bool = False,
) -> dict[str, Any]:
    """One stage-1 run on the parallel structure; series go to ``traces/run_<i>/``.

    With ``resume``, a finished run (its ``summary.json`` exists) is returned as it is, and an
    unfinished one continues from its last intact checkpoint.
    """
    from .agent.trainer import Trainer
    from .probes import (
        EpisodesStopRule,
        ScoreStopRule,
        SettledStopRule,
        StageCheckpointer,
        UncertaintyProbe,
    )
    from .runs import atomic_write_json, has_checkpoint, load_checkpoint

    names = [m.name for m in modules]
    run_dir = Path(out_dir) / "traces" / f"run_{job.run}"
    summary_path = run_dir / "summary.json"
    ckpt_path = run_dir / "checkpoint.pt"
    if resume and summary_path.exists():
        return json.loads(summary_path.read_text(encoding="utf-8"))
    run_dir.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    trainer = Trainer(
        spec, modules, parallel(names), seed=job.seed, agent=spec.probe_agent(), threads=threads
    )
    state = None
    notes: list[str] = []
    if resume and has_checkpoint(ckpt_path):
        state, notes = load_checkpoint(ckpt_path)
        trainer.restore(state, str(ckpt_path))
        if not isinstance(state.get("stage1"), dict) or "episodes" not in state["stage1"]:
            raise PosetsearchError(
                "is not a stage-1 checkpoint (no 'stage1' record); start a new inference",
                where=str(ckpt_path),
            )
    probe = UncertaintyProbe(
        spec.probe.estimator,
        names,
        run_dir / "series.csv",
        resume_episodes=state["stage1"]["episodes"] if state else None,
        q_statistic=spec.probe.q_statistic,
        sigma_statistic=spec.probe.sigma_statistic,
    )
    score = ScoreStopRule(spec.probe.warmup_episodes, spec.probe.k, spec.probe.score_window)
    rules: dict[str, Any] = {"score": score}
    if spec.probe.stop == "settled":
        # the score rule still measures IS and S (reported), but only settling stops the run
        score.stops = False
        rules["settled"] = SettledStopRule(
            probe,
            spec.cluster,
            job.seed,
            spec.probe.warmup_episodes,
            spec.probe.settle_episodes,
            spec.probe.settle_every,
            spec.highest_u_on_top,
        )
    elif spec.probe.stop == "episodes":
        score.stops = False  # IS and S are still measured and reported
        rules["episodes"] = EpisodesStopRule(spec.probe.episodes)
    if state:
        for name, rule in rules.items():
            rule.load_state_dict(state["stage1"][name])
    checkpointer = StageCheckpointer(
        ckpt_path, probe, rules, spec.probe.checkpoint_every, spec.probe.checkpoint_minutes
    )
    from .tensorboard_log import tensorboard_callbacks

    loggers = tensorboard_callbacks(spec, run_dir, names, probe)
    try:
        stats = trainer.run(
            spec.probe.max_steps - trainer.step,
            [probe, *loggers, *rules.values(), checkpointer],
            progress=progress,
        )
    finally:
        probe.close()
        for logger in loggers:
            logger.close()
    stop_rule = rules.get(spec.probe.stop, score)
    stopped_by = spec.probe.stop if stop_rule.reached else "budget"
    summary = {
        "run": job.run,
        "seed": job.seed,
        "steps": stats.steps,
        "episodes": stats.episodes,
        "wall_seconds": round(time.perf_counter() - started, 3),
        "steps_per_second": round(stats.steps_per_second, 1),
        "initial_score": score.initial_score,
        "target_score": score.target,
        "final_score": score.score,
        "reached_target": score.reached,
        "stop_rule": spec.probe.stop,
        "stopped_by": stopped_by,
        "hit_budget": stopped_by == "budget",
        "resumed_from_step": int(state["step"]) if state else None,
        "note": "; ".join([score.note, *notes]).strip("; "),
    }
    atomic_write_json(summary_path, summary)
    # a finished run is never resumed: its checkpoints (replay included) only cost disk
    for leftover in run_dir.glob("checkpoint.pt*"):
        leftover.unlink(missing_ok=True)
    return summary


def _worker(payload: dict[str, Any]) -> dict[str, Any]:
    """Process-pool entry point (spawned: arguments are plain data)."""
    warnings.filterwarnings("ignore")
    spec = Spec.model_validate(payload["spec"])
    modules = [ModuleInfo(**m) for m in payload["modules"]]
    job = ProbeJob(**payload["job"])
    progress = _QueueProgress(payload["queue"], job.run) if payload["queue"] is not None else None
    return probe_run(
        spec, modules, job, Path(payload["out"]), payload["threads"], progress, payload["resume"]
    )


def read_series(path: Path, names: Sequence[str]) -> np.ndarray:
    """A run's ``series.csv`` as (modules, episodes)."""
    with path.open(encoding="utf-8") as f:
        reader = csv.DictReader(f)
        rows = [[float(r[n]) for n in names] for r in reader]
    return np.array(rows, dtype=np.float64).T.reshape(len(names), -1)


def _fmt(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.1f}"


@dataclass(frozen=True)
class InferResult:
    out_dir: Path
    structure: Structure
    file: StructureFile
    runs: list[dict[str, Any]]
    wall_seconds: float
    cluster_seconds: float

    def render(self) -> str:
        unc = self.file.uncertainty
        lines = [f"inferred structure ({len(self.structure.levels)} level(s), top first):"]
        for j, level in enumerate(self.structure.levels):
            vals = ", ".join(f"{n} ({unc.per_module[n]:.4g})" for n in level)
            lines.append(f"  L{j}: {vals}")
        for r in self.runs:
            is_ = r["initial_score"]
            s = r["target_score"]
            flag = {
                "score": "reached S",
                "settled": "structure settled",
                "episodes": "ran its probe.episodes"
                + ("" if r.get("reached_target") else " (S not reached)"),
                "budget": "HIT THE STEP BUDGET before the stop rule ended it",
            }[r["stopped_by"]]
            lines.append(
                f"  run {r['run']} (seed {r['seed']}): IS {_fmt(is_)}, S {_fmt(s)}, "
                f"{r['steps']:,} steps, {r['episodes']} episodes, {r['wall_seconds']:.0f} s, {flag}"
            )
        extra = self.file.model_dump(mode="json", exclude_none=True)
        clustering = extra.get("clustering", {})
        stage1 = extra.get("stage1", {})
        if stage1.get("warning"):
            lines.append(f"  WARNING: {stage1['warning']}")
        lines += [
            f"  elbow: {clustering.get('rule', '')}",
            f"  confidence: {extra.get('confidence', {}).get('verdict', 'n/a')}",
            *_check_lines(extra.get("confidence", {})),
            "  settling (episodes per run: agreement with the final structure): "
            + ", ".join(
                f"{p['episodes']}: {p['agreement']:.2f}" for p in extra.get("settling", [])
            ),
            f"  wall time {self.wall_seconds:.0f} s (clustering {self.cluster_seconds:.1f} s)",
            f"  files in {self.out_dir}: structure.json, uncertainty.png, elbow.png, "
            "structure.png, confidence.png, settling.png, series_mean.csv, traces/",
        ]
        return "\n".join(lines)


def _earlier_stage1_seconds(out_dir: Path, resume: bool) -> float:
    """The stage-1 wall time of the invocations before a resume (a re-clustering of a
    finished inference keeps the time its stage 1 took)."""
    path = out_dir / "structure.json"
    if not resume or not path.is_file():
        return 0.0
    try:
        prov = json.loads(path.read_text(encoding="utf-8")).get("provenance", {})
        return float(prov.get("stage1_wall_seconds", prov.get("wall_seconds", 0.0)))
    except (OSError, ValueError, TypeError, AttributeError):
        return 0.0


def _check_lines(confidence: dict[str, Any]) -> list[str]:
    lines = [
        f"    [{'ok' if c['ok'] else 'FAILED'}] {c['name']}: {c['detail']}"
        for c in confidence.get("checks", [])
    ]
    subsets = confidence.get("subsets", [])
    if subsets:
        sizes = ", ".join(f"{s['size']} run(s) {s['exact']:.0%}" for s in subsets)
        need = confidence.get("runs_for_90")
        lines.append(
            f"    subsets of runs giving this structure: {sizes}; 90% reached with "
            + (f"{need} run(s)" if need else "no fewer than all the runs")
        )
    return lines


def stage1_report(spec: Spec, runs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """How stage 1's runs ended: by the stop rule, or at the step guard (``probe.max_steps``)
    before it; written into ``structure.json`` and shown by ``infer``."""
    at_guard = [r["run"] for r in runs if r["stopped_by"] == "budget"]
    report: dict[str, Any] = {
        "stop_rule": spec.probe.stop,
        "max_steps": spec.probe.max_steps,
        "runs": len(runs),
        "ended_by_stop_rule": len(runs) - len(at_guard),
        "runs_at_step_guard": at_guard,
        "reached_target": sum(bool(r.get("reached_target")) for r in runs),
        "warning": None,
    }
    if at_guard and len(at_guard) == len(runs):
        report["warning"] = (
            f"every run ({len(runs)}) ended at the step guard probe.max_steps "
            f"({spec.probe.max_steps:,}) before the stop rule '{spec.probe.stop}' ended it: "
            "this structure comes from a stage 1 the stop rule never ended"
        )
    elif at_guard:
        report["warning"] = (
            f"{len(at_guard)} of {len(runs)} runs (run {', '.join(map(str, at_guard))}) ended "
            f"at the step guard probe.max_steps ({spec.probe.max_steps:,}) before the stop rule "
            f"'{spec.probe.stop}' ended them"
        )
    return report


def _run_jobs(
    plan: Plan, out_dir: Path, workers: int, threads: int, quiet: bool, resume: bool
) -> list[dict[str, Any]]:
    spec = plan.spec
    jobs = plan.probe_jobs
    budget = spec.probe.max_steps
    if quiet:
        progress = None
    else:
        from .progress import make_progress

        progress = make_progress()
    if workers == 1:
        from .progress import TaskProgress

        results = []
        ctx = progress if progress is not None else contextlib.nullcontext()
        with ctx:
            for job in jobs:
                bar = (
                    TaskProgress(progress, f"run {job.run}", budget)
                    if progress is not None
                    else None
                )
                results.append(probe_run(spec, plan.modules, job, out_dir, threads, bar, resume))
        return results
    from multiprocessing.managers import SyncManager

    from .processes import die_with_parent

    # spawned, not forked: a forked manager would inherit the folder lock's descriptor and
    # hold it after this process died; both it and the workers die with this process
    spawn = mp.get_context("spawn")
    manager = SyncManager(ctx=spawn)
    manager.start(die_with_parent, (os.getpid(),))
    q = manager.Queue() if progress is not None else None
    payloads = [
        {
            "spec": spec.model_dump(mode="json"),
            "modules": [m.__dict__ for m in plan.modules],
            "job": job.__dict__,
            "out": str(out_dir),
            "threads": threads,
            "queue": q,
            "resume": resume,
        }
        for job in jobs
    ]
    ctx = progress if progress is not None else contextlib.nullcontext()
    pool_ = ProcessPoolExecutor(
        workers, mp_context=spawn, initializer=die_with_parent, initargs=(os.getpid(),)
    )
    with ctx, pool_ as pool:
        futures = [pool.submit(_worker, p) for p in payloads]
        bars = {}
        if progress is not None:
            from .progress import TaskProgress

            bars = {j.run: TaskProgress(progress, f"run {j.run}", budget) for j in jobs}
        while not all(f.done() for f in futures):
            _drain(q, bars, timeout=0.5)
        _drain(q, bars, timeout=0.0)
        try:
            results = [f.result() for f in futures]
        except BrokenProcessPool:
            raise PosetsearchError(
                "a worker process died (killed, or out of memory) before its run finished; "
                "finished runs and the others' last checkpoints are kept: continue with "
                "--resume",
                where=f"--out {out_dir}",
            ) from None
    manager.shutdown()
    return results


class _Ep:
    def __init__(self, ret: float) -> None:
        self.ret = ret


def _drain(q: Any, bars: dict[int, Any], timeout: float) -> None:
    if q is None:
        time.sleep(timeout)
        return
    deadline = time.monotonic() + timeout
    while True:
        try:
            run, step, ret = q.get(timeout=max(0.0, deadline - time.monotonic()))
        except (queue_mod.Empty, EOFError, OSError):
            return
        if run in bars:
            bars[run].update(step, None if ret is None else _Ep(ret))


def run_inference(
    spec: Spec,
    out: Path | None = None,
    workers: int | None = None,
    quiet: bool = False,
    argv: Sequence[str] | None = None,
    resume: bool = False,
) -> InferResult:
    """Probe, cluster, order; write ``structure.json`` and the figures into the run folder.

    ``resume`` continues an interrupted inference in ``out``: finished runs are kept, the
    others continue from their last checkpoint. The out folder is locked while this runs.
    """
    from .runs import run_folder

    if resume and out is None:
        raise PosetsearchError("--resume needs the --out folder of the inference", "--resume")

    plan = make_plan(spec, out_dir=out, command="infer")
    with run_folder(plan.out_dir, fresh=out is None and not resume, kind="inference") as out_dir:
        plan = dataclasses.replace(plan, out_dir=out_dir)
        return _infer_locked(spec, plan, out_dir, workers, quiet, argv, resume)


def _infer_locked(
    spec: Spec,
    plan: Plan,
    out_dir: Path,
    workers: int | None,
    quiet: bool,
    argv: Sequence[str] | None,
    resume: bool,
) -> InferResult:
    from .cluster import infer_from_runs
    from .runs import atomic_write_csv, atomic_write_json, check_resumable, write_run_header

    started = time.perf_counter()
    has_runs = (out_dir / "traces").exists()
    # stage 1 does not read the clustering (unless its stop rule re-infers), so a finished or
    # interrupted stage 1 can be clustered again with other cluster options
    free = {"reference_structures", "search", "train"}
    if spec.probe.stop != "settled":
        free.add("cluster")
    check_resumable(
        spec, out_dir, resume, started=has_runs, what="inference", may_differ=frozenset(free)
    )
    n = len(plan.probe_jobs)
    cores = os.cpu_count() or 1
    if workers is not None and workers < 1:
        raise PosetsearchError("must be at least 1", where="--workers")
    workers = min(workers or min(n, cores), n)
    threads = spec.train.threads or max(1, cores // workers)
    if not quiet:
        import sys

        verb = "resuming in" if resume else "writing to"
        sys.stderr.write(f"posetsearch infer: {verb} {out_dir}\n")
    if not resume:
        write_run_header(
            out_dir, spec, argv, kind="inference", workers=workers, threads_per_worker=threads
        )
    t_stage1 = time.perf_counter()
    runs = _run_jobs(plan, out_dir, workers, threads, quiet, resume)
    stage1_seconds = time.perf_counter() - t_stage1 + _earlier_stage1_seconds(out_dir, resume)
    names = plan.names
    series = []
    for r in runs:
        u_ME = read_series(out_dir / "traces" / f"run_{r['run']}" / "series.csv", names)
        if u_ME.shape[1] < 2:
            raise PosetsearchError(
                f"run {r['run']} finished {u_ME.shape[1]} episode(s) within probe.max_steps "
                f"({spec.probe.max_steps}); at least 2 are needed to cluster a series",
                where=spec.where("probe.max_steps"),
            )
        series.append(u_ME)
    t0 = time.perf_counter()
    top_high = spec.highest_u_on_top
    clustering, mean_ML, std_ML = infer_from_runs(series, spec.cluster, spec.seed, top_high)
    cluster_seconds = time.perf_counter() - t0
    from .confidence import assess, bootstrap, settling, subset_support

    confidence = None
    if spec.cluster.bootstrap > 0 and len(series) > 1:
        confidence = bootstrap(
            series,
            clustering.levels,
            spec.cluster,
            spec.seed,
            spec.cluster.bootstrap,
            names,
            highest_on_top=top_high,
        )
    settled = (
        settling(
            series,
            clustering.levels,
            spec.cluster,
            spec.seed,
            spec.cluster.settling,
            highest_on_top=top_high,
        )
        if spec.cluster.settling > 0
        else []
    )
    subsets = (
        subset_support(series, clustering.levels, spec.cluster, spec.seed, highest_on_top=top_high)
        if len(series) > 1
        else []
    )
    stage1 = stage1_report(spec, runs)
    assessment = assess(
        clustering.levels,
        len(series),
        confidence,
        subsets,
        settled,
        stage1["runs_at_step_guard"],
        names,
    )
    structure = Structure(
        tuple(tuple(names[i] for i in level) for level in clustering.levels), label="inferred"
    )
    from .runs import provenance

    prov = provenance(
        spec,
        argv,
        resolved_spec=spec.model_dump(mode="json"),
        seeds=[j.seed for j in plan.probe_jobs],
        k=spec.probe.k,
        n=n,
        runs=runs,
        wall_seconds=round(time.perf_counter() - started, 3),
        stage1_wall_seconds=round(stage1_seconds, 3),
    )
    file = build_file(
        structure,
        spec.env.id,
        plan.modules,
        uncertainty={
            "estimator": spec.probe.estimator,
            "per_module": dict(zip(names, clustering.per_module, strict=True)),
            "per_level": list(clustering.per_level),
        },
        provenance=prov,
        env_kwargs=spec.env.kwargs,
        max_episode_steps=spec.env.max_episode_steps,
        network=spec.network_description(),
    )
    file_data = file.model_dump(mode="json")
    file_data["clustering"] = {
        "method": "tslearn TimeSeriesKMeans(metric='dtw')",
        "n_clusters": clustering.n_clusters,
        "inertias": list(clustering.inertias),
        "spread": clustering.spread,
        "rule": clustering.rule,
        "elbow": spec.cluster.elbow,
        "candidates": list(clustering.candidates),
        "knee_scores": list(clustering.knee_scores),
        "clear_knee": clustering.clear,
        "smooth": spec.cluster.smooth,
        "smoothing": "full windows",
        "align": spec.cluster.align,
        "episodes": list(spec.cluster.episodes) if spec.cluster.episodes else None,
        "grid": spec.cluster.length,
        "order": "highest u on top" if top_high else "lowest u on top",
        "seconds": round(cluster_seconds, 3),
    }
    file_data["stage1"] = stage1
    file_data["confidence"] = assessment.to_json(names)
    file_data["settling"] = [
        {"episodes": t, "agreement": a, "levels": [[names[i] for i in lv] for lv in levels]}
        for t, a, levels in settled
    ]
    file = StructureFile.model_validate(file_data)
    atomic_write_csv(
        out_dir / "series_mean.csv",
        ["progress", *[f"{n}_mean" for n in names], *[f"{n}_std" for n in names]],
        [
            [round(float(p), 6), *mean_ML[:, i].tolist(), *std_ML[:, i].tolist()]
            for i, p in enumerate(np.linspace(0, 1, mean_ML.shape[1]))
        ],
    )
    from .figures import (
        plot_confidence,
        plot_elbow,
        plot_settling,
        plot_structure,
        plot_uncertainty,
    )

    if confidence is not None:
        plot_confidence(confidence, names, out_dir / "confidence.png")
    if settled:
        plot_settling(settled, out_dir / "settling.png")

    plot_uncertainty(
        mean_ML, std_ML, names, spec.probe.estimator, out_dir / "uncertainty.png", top_high
    )
    plot_elbow(clustering, out_dir / "elbow.png")
    plot_structure(structure, file.uncertainty.per_module, out_dir / "structure.png")
    atomic_write_json(out_dir / "structure.json", file_data)
    return InferResult(
        out_dir, structure, file, runs, time.perf_counter() - started, cluster_seconds
    )
