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
    traces/run_<i>/dead_units.csv  per episode, each module's dead units (and sigmas at init)
    traces/run_<i>/summary.json  seed, steps, wall time, IS, S, whether S was reached
    stage1_clock.json       stage 1's wall time so far, so that a resume counts all of it
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from posetsearch.clustering.cluster import Clustering, infer_from_runs
from posetsearch.errors import PosetsearchError, RunFolderError
from posetsearch.inference.confidence import Confidence, bootstrap, settling, subset_support
from posetsearch.inference.folder import check_folder
from posetsearch.inference.inference_result import InferResult
from posetsearch.inference.stage1_driver import file_checks, run_stage1
from posetsearch.inference.verdict import Assessment, Evidence, assess
from posetsearch.outputs.reporting import (
    plot_confidence,
    plot_elbow,
    plot_settling,
    plot_structure,
    plot_uncertainty,
)
from posetsearch.planning.planner import Plan, make_plan
from posetsearch.planning.trainer_plan import network_section
from posetsearch.probing.run_files import read_series
from posetsearch.probing.stage1 import stage1_report
from posetsearch.running.executors import executor_kind, make_executor
from posetsearch.running.jobs import Executor
from posetsearch.running.provenance import provenance, write_run_header
from posetsearch.running.runs import atomic_write_csv, atomic_write_json, run_folder
from posetsearch.running.stage_clock import CLOCK_FILE, StageClock, least_stage_seconds
from posetsearch.running.summaries import ProbeRunSummary
from posetsearch.spec import Spec
from posetsearch.structure import Structure, StructureFile, build_file
from posetsearch.structure.file_model import FileStage1


def _earlier_stage1_seconds(out_dir: Path, resume: bool) -> float:
    """The stage-1 wall time a finished inference's file records, for a re-clustering of
    one made before ``stage1_clock.json`` existed (the clock file is read first)."""
    path = out_dir / "structure.json"
    if not resume or not path.is_file():
        return 0.0
    try:
        prov = json.loads(path.read_text(encoding="utf-8")).get("provenance", {})
        return float(prov.get("stage1_wall_seconds", prov.get("wall_seconds", 0.0)))
    except (OSError, ValueError, TypeError, AttributeError):
        return 0.0


def run_inference(
    spec: Spec,
    out: Path | None = None,
    workers: int | None = None,
    quiet: bool = False,
    argv: Sequence[str] | None = None,
    resume: bool = False,
    keep_checkpoints: bool = False,
) -> InferResult:
    """Probe, cluster, order; write ``structure.json`` and the figures into the run folder.
    ``keep_checkpoints``: every run ends with its weights and replay in
    ``traces/run_<i>/final.pt`` (for ``train --from-stage1``).

    ``resume`` continues an interrupted inference in ``out``: finished runs are kept, the
    others continue from their last checkpoint. The out folder is locked while this runs.
    """

    if resume and out is None:
        raise PosetsearchError("--resume needs the --out folder of the inference", "--resume")

    plan = make_plan(spec, out_dir=out, command="infer")
    with run_folder(plan.out_dir, fresh=out is None and not resume, kind="inference") as out_dir:
        plan = dataclasses.replace(plan, out_dir=out_dir)
        return _infer_locked(spec, plan, out_dir, workers, quiet, argv, resume, keep_checkpoints)


def _infer_locked(
    spec: Spec,
    plan: Plan,
    out_dir: Path,
    workers: int | None,
    quiet: bool,
    argv: Sequence[str] | None,
    resume: bool,
    keep: bool = False,
) -> InferResult:
    """The recipe: check the folder, start the executor, run stage 1, read the series,
    cluster and assess them, assemble the file, write it and the figures."""
    started = time.perf_counter()
    check_folder(spec, out_dir, resume)
    executor, threads, workers = _start(spec, plan, out_dir, workers, quiet, argv, resume)
    earlier = _earlier_stage1_seconds(out_dir, resume)
    with StageClock(out_dir / CLOCK_FILE, resume, earlier) as clock:
        runs, joint = run_stage1(plan, out_dir, executor, threads, resume, quiet, keep)
    # an inference interrupted before the clock file existed kept no time of its own, but
    # its runs kept theirs
    stage1_seconds = max(
        clock.seconds(), least_stage_seconds([r.wall_seconds for r in runs], workers)
    )
    series = _read_all_series(spec, plan.names, out_dir, runs)
    found = _cluster_and_assess(plan, series, runs)
    if joint is not None:
        found.stage1 = found.stage1.model_copy(
            update={
                "ended": joint.ended,
                "joint_checks": file_checks(joint.checks, plan.names),
            }
        )
    file = _assemble_file(spec, plan, argv, runs, found, started, stage1_seconds)
    _write_outputs(spec, out_dir, plan.names, found, file)
    wall = time.perf_counter() - started
    return InferResult(out_dir, found.structure, file, runs, wall, found.cluster_seconds)


def _start(
    spec: Spec,
    plan: Plan,
    out_dir: Path,
    workers: int | None,
    quiet: bool,
    argv: Sequence[str] | None,
    resume: bool,
) -> tuple[Executor, int, int | None]:
    """The executor for stage 1's runs, each run's threads and the number of worker
    processes on this machine (None on a cluster); says where it writes and records the
    run's header (spec, provenance) on a fresh start."""

    n = len(plan.probe_jobs)
    cores = os.cpu_count() or 1
    if workers is not None and workers < 1:
        raise PosetsearchError("must be at least 1", where="--workers")
    workers = min(workers or min(n, cores), n)
    kind = executor_kind(spec.executor)
    threads = kind.job_threads(spec.train.threads, workers)
    if not quiet:
        verb = "resuming in" if resume else "writing to"
        where = kind.where(workers)
        sys.stderr.write(f"posetsearch infer: {verb} {out_dir} ({n} runs {where})\n")
    if not resume:
        write_run_header(
            out_dir,
            spec,
            argv,
            kind="inference",
            executor=spec.executor,
            workers=workers if kind.on_this_machine else None,
            threads_per_worker=threads,
        )
    executor = make_executor(
        spec.executor,
        workers,
        quiet,
        spec.ray_address,
        threads,
        spec.device,
        where=f"--out {out_dir}",
    )
    return executor, threads, workers if kind.on_this_machine else None


def _read_all_series(
    spec: Spec, names: Sequence[str], out_dir: Path, runs: Sequence[ProbeRunSummary]
) -> list[np.ndarray]:
    """Each run's series (modules x episodes); a run of fewer than 2 episodes is refused."""
    series = []
    for r in runs:
        path = out_dir / "traces" / f"run_{r.run}" / "series.csv"
        u_ME = read_series(path, names)
        if u_ME.shape[1] != r.episodes:
            raise RunFolderError(
                f"holds {u_ME.shape[1]} episode(s), its summary.json says the run finished "
                f"{r.episodes}: the run's record is incomplete or was edited",
                where=str(path),
            )
        if u_ME.shape[1] < 2:
            raise PosetsearchError(
                f"run {r.run} finished {u_ME.shape[1]} episode(s) within probe.max_steps "
                f"({spec.probe.max_steps}); at least 2 are needed to cluster a series",
                where=spec.where("probe.max_steps"),
            )
        series.append(u_ME)
    return series


@dataclass
class _Found:
    """What clustering and its checks found, for the file and the figures."""

    clustering: Clustering
    mean_ML: np.ndarray
    std_ML: np.ndarray
    cluster_seconds: float
    confidence: Confidence | None
    settled: list
    assessment: Assessment
    stage1: FileStage1
    structure: Structure


def _cluster_and_assess(
    plan: Plan, series: list[np.ndarray], runs: Sequence[ProbeRunSummary]
) -> _Found:
    """DTW k-means over the runs' series, then the confidence checks: the bootstrap over
    runs, the settling curve, the support of subsets of runs, and the verdict."""

    t0 = time.perf_counter()
    spec, names = plan.spec, plan.names
    top_high, cluster = spec.highest_u_on_top, spec.cluster
    clustering, mean_ML, std_ML = infer_from_runs(series, cluster, spec.seed, top_high)
    cluster_seconds = time.perf_counter() - t0
    levels = clustering.levels
    confidence = None
    if cluster.bootstrap > 0 and len(series) > 1:
        confidence = bootstrap(
            series, levels, cluster, spec.seed, cluster.bootstrap, names, highest_on_top=top_high
        )
    settled = []
    if cluster.settling > 0:
        settled = settling(
            series, levels, cluster, spec.seed, cluster.settling, highest_on_top=top_high
        )
    subsets = []
    if len(series) > 1:
        subsets = subset_support(series, levels, cluster, spec.seed, highest_on_top=top_high)
    stage1 = stage1_report(plan.stop, runs)
    evidence = Evidence(
        levels,
        names,
        episodes=[u_ME.shape[1] for u_ME in series],
        smooth=cluster.smooth,
        bootstrap=confidence,
        subsets=subsets,
        settled=settled,
        runs_at_guard=stage1.runs_at_step_guard,
        clustering=clustering,
    )
    assessment = assess(evidence)
    structure = Structure(
        tuple(tuple(names[i] for i in level) for level in levels), label="inferred"
    )
    return _Found(
        clustering,
        mean_ML,
        std_ML,
        cluster_seconds,
        confidence,
        settled,
        assessment,
        stage1,
        structure,
    )


def _assemble_file(
    spec: Spec,
    plan: Plan,
    argv: Sequence[str] | None,
    runs: Sequence[ProbeRunSummary],
    found: _Found,
    started: float,
    stage1_seconds: float,
) -> StructureFile:
    """The structure file: the portable part and the records of how it was found
    (clustering, stage 1, confidence, settling, provenance), each a typed part."""

    names, clustering = plan.names, found.clustering
    prov = provenance(
        spec,
        argv,
        resolved_spec=spec.model_dump(mode="json"),
        seeds=[j.seed for j in plan.probe_jobs[: len(runs)]],
        k=spec.probe.k,
        n=len(runs),
        runs=[r.to_json() for r in runs],
        wall_seconds=round(time.perf_counter() - started, 3),
        stage1_wall_seconds=round(stage1_seconds, 3),
    )
    return build_file(
        found.structure,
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
        network=network_section(spec),
        clustering=_clustering_record(spec, clustering, found.cluster_seconds),
        stage1=found.stage1,
        confidence=found.assessment.to_json(names),
        settling=[
            {"episodes": t, "agreement": a, "levels": [[names[i] for i in lv] for lv in levels]}
            for t, a, levels in found.settled
        ],
    )


def _clustering_record(spec: Spec, clustering: Clustering, seconds: float) -> dict[str, Any]:
    """How the levels were found: the method, the cluster count and the rule that chose it."""
    return {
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
        "order": "highest u on top" if spec.highest_u_on_top else "lowest u on top",
        "seconds": round(seconds, 3),
    }


def _write_outputs(
    spec: Spec,
    out_dir: Path,
    names: Sequence[str],
    found: _Found,
    file: StructureFile,
) -> None:
    """The averaged series, the figures, and last the structure file (its presence marks a
    finished inference)."""

    mean_ML, std_ML = found.mean_ML, found.std_ML
    atomic_write_csv(
        out_dir / "series_mean.csv",
        ["progress", *[f"{n}_mean" for n in names], *[f"{n}_std" for n in names]],
        [
            [round(float(p), 6), *mean_ML[:, i].tolist(), *std_ML[:, i].tolist()]
            for i, p in enumerate(np.linspace(0, 1, mean_ML.shape[1]))
        ],
    )
    # a figure this clustering does not make must not stay beside it from an earlier one
    if found.confidence is not None:
        plot_confidence(found.confidence, names, out_dir / "confidence.png")
    else:
        (out_dir / "confidence.png").unlink(missing_ok=True)
    if found.settled:
        plot_settling(found.settled, out_dir / "settling.png")
    else:
        (out_dir / "settling.png").unlink(missing_ok=True)
    plot_uncertainty(
        mean_ML,
        std_ML,
        names,
        spec.probe.estimator,
        out_dir / "uncertainty.png",
        spec.highest_u_on_top,
        found.stage1.dead_units,
    )
    plot_elbow(found.clustering, out_dir / "elbow.png")
    plot_structure(found.structure, file.uncertainty.per_module, out_dir / "structure.png")
    atomic_write_json(out_dir / "structure.json", file.model_dump(mode="json"))
