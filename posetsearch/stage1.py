"""A stage-1 run: the parallel-structure agent trained with the uncertainty probes and the
stop rule attached, its series streamed to ``traces/run_<i>/`` (docs/concepts.md sections 4-5).

:func:`stage1_job` is the executor's entry point (plain-data arguments, see
:mod:`posetsearch.executors`); :func:`probe_run` does the work.
"""

from __future__ import annotations

import csv
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .envs.make import ModuleInfo
from .errors import PosetsearchError
from .planner import Plan, ProbeJob
from .spec import Spec
from .structure import parallel
from .structure.file_model import FileStage1
from .summaries import ProbeRunSummary


def probe_run(
    spec: Spec,
    modules: Sequence[ModuleInfo],
    job: ProbeJob,
    out_dir: Path,
    threads: int | None,
    progress: Any = None,
    resume: bool = False,
) -> ProbeRunSummary:
    """One stage-1 run on the parallel structure; series go to ``traces/run_<i>/``.

    With ``resume``, a finished run (its ``summary.json`` exists) is returned as it is, and an
    unfinished one continues from its last intact checkpoint.
    """
    from .agent.trainer import Trainer
    from .dead_units import DeadUnitProbe
    from .probes import (
        EpisodesStopRule,
        ScoreStopRule,
        SettledStopRule,
        StageCheckpointer,
        UncertaintyProbe,
    )
    from .runs import atomic_write_json, has_checkpoint, load_checkpoint
    from .trainer_plan import plan_trainer

    names = [m.name for m in modules]
    run_dir = Path(out_dir) / "traces" / f"run_{job.run}"
    summary_path = run_dir / "summary.json"
    ckpt_path = run_dir / "checkpoint.pt"
    if resume and summary_path.exists():
        return ProbeRunSummary.read(summary_path)
    run_dir.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    trainer = Trainer(
        plan_trainer(
            spec, modules, parallel(names), job.seed, agent=spec.probe_agent(), threads=threads
        )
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
    dead = DeadUnitProbe(
        names,
        initial_sigmas(trainer),
        run_dir / "dead_units.csv",
        resume_episodes=state["stage1"]["episodes"] if state else None,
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
            [probe, dead, *loggers, *rules.values(), checkpointer],
            progress=progress,
        )
    finally:
        probe.close()
        dead.close()
        for logger in loggers:
            logger.close()
    stop_rule = rules.get(spec.probe.stop, score)
    stopped_by = spec.probe.stop if stop_rule.reached else "budget"
    summary = ProbeRunSummary(
        run=job.run,
        seed=job.seed,
        steps=stats.steps,
        episodes=stats.episodes,
        wall_seconds=round(time.perf_counter() - started, 3),
        steps_per_second=round(stats.steps_per_second, 1),
        engine=trainer.learner.engine,
        initial_score=score.initial_score,
        target_score=score.target,
        final_score=score.score,
        reached_target=score.reached,
        stop_rule=spec.probe.stop,
        stopped_by=stopped_by,
        hit_budget=stopped_by == "budget",
        resumed_from_step=int(state["step"]) if state else None,
        note="; ".join([score.note, *notes]).strip("; "),
        **dead.last(),
    )
    atomic_write_json(summary_path, summary.to_json())
    # a finished run is never resumed: its checkpoints (replay included) only cost disk
    for leftover in run_dir.glob("checkpoint.pt*"):
        leftover.unlink(missing_ok=True)
    return summary


def initial_sigmas(trainer: Any) -> list[Any] | None:
    """Each module's weight sigmas as a fresh network of the run's kind holds them (they are
    set without randomness), flat; None for a network without noisy layers. The global torch
    random state is put back, so the run's own stream is untouched."""
    import torch

    from .agent.trainer import build_network

    if not trainer.net.noisy:
        return None
    plan = trainer.plan
    obs_dim = int(trainer.env.observation_space.shape[0])
    with torch.random.fork_rng(devices=[]):
        fresh = build_network(
            plan.network, plan.agent.algorithm, plan.modules, plan.structure, obs_dim
        )
    return [
        torch.cat([t.reshape(-1) for t in fresh.module_layer_sigmas(i)]).detach()
        for i in range(len(plan.modules))
    ]


def stage1_job(payload: dict[str, Any], progress: Any = None) -> ProbeRunSummary:
    """Executor entry point: one stage-1 run from plain data (``stage1_payload``)."""
    spec = Spec.model_validate(payload["spec"])
    modules = [ModuleInfo(**m) for m in payload["modules"]]
    job = ProbeJob(**payload["job"])
    return probe_run(
        spec, modules, job, Path(payload["out"]), payload["threads"], progress, payload["resume"]
    )


def stage1_payload(
    plan: Plan, job: ProbeJob, out_dir: Path, threads: int, resume: bool
) -> dict[str, Any]:
    return {
        "spec": plan.spec.model_dump(mode="json"),
        "modules": [m.__dict__ for m in plan.modules],
        "job": job.__dict__,
        "out": str(out_dir),
        "threads": threads,
        "resume": resume,
    }


def read_series(path: Path, names: Sequence[str]) -> np.ndarray:
    """A run's ``series.csv`` as (modules, episodes)."""
    with path.open(encoding="utf-8") as f:
        reader = csv.DictReader(f)
        rows = [[float(r[n]) for n in names] for r in reader]
    return np.array(rows, dtype=np.float64).T.reshape(len(names), -1)


def _mean_over_runs(values: Sequence[dict[str, float] | None]) -> dict[str, float] | None:
    """Per module, the mean over the runs that recorded it (None when none did)."""
    recorded = [v for v in values if v]
    if not recorded:
        return None
    return {n: round(sum(v[n] for v in recorded) / len(recorded), 4) for n in recorded[0]}


def stage1_report(spec: Spec, runs: Sequence[ProbeRunSummary]) -> FileStage1:
    """How stage 1's runs ended: by the stop rule, or at the step guard (``probe.max_steps``)
    before it; written into ``structure.json`` and shown by ``infer``."""
    at_guard = [r.run for r in runs if r.stopped_by == "budget"]
    warning = None
    if at_guard and len(at_guard) == len(runs):
        warning = (
            f"every run ({len(runs)}) ended at the step guard probe.max_steps "
            f"({spec.probe.max_steps:,}) before the stop rule '{spec.probe.stop}' ended it: "
            "this structure comes from a stage 1 the stop rule never ended"
        )
    elif at_guard:
        warning = (
            f"{len(at_guard)} of {len(runs)} runs (run {', '.join(map(str, at_guard))}) ended "
            f"at the step guard probe.max_steps ({spec.probe.max_steps:,}) before the stop rule "
            f"'{spec.probe.stop}' ended them"
        )
    return FileStage1(
        dead_units=_mean_over_runs([r.dead_units for r in runs]),
        sigma_at_init=_mean_over_runs([r.sigma_at_init for r in runs]),
        stop_rule=spec.probe.stop,
        max_steps=spec.probe.max_steps,
        runs=len(runs),
        ended_by_stop_rule=len(runs) - len(at_guard),
        runs_at_step_guard=at_guard,
        reached_target=sum(r.reached_target for r in runs),
        warning=warning,
    )
