"""A stage-1 run: the parallel-structure agent trained with the uncertainty probes and the
stop rule attached, its series streamed to ``traces/run_<i>/`` (docs/concepts.md sections 4-5).

:func:`stage1_job` is the executor's entry point (plain-data arguments, see
:mod:`posetsearch.running.executors`); :func:`probe_run` does the work.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch

from posetsearch.agent.trainer import EpisodeInfo, StepInfo, Trainer, TrainStats, build_network
from posetsearch.envs.discretise import ModuleInfo
from posetsearch.errors import PosetsearchError
from posetsearch.outputs.tensorboard_log import tensorboard_callbacks
from posetsearch.planning.planner import Plan, ProbeJob, StopRule
from posetsearch.planning.trainer_plan import plan_trainer
from posetsearch.probing.dead_units import DeadUnitProbe
from posetsearch.probing.probes import (
    EpisodesStopRule,
    ScoreStopRule,
    SettledStopRule,
    StageCheckpointer,
    UncertaintyProbe,
)
from posetsearch.probing.run_files import finished_run
from posetsearch.running.checkpoints import has_checkpoint, load_checkpoint, save_checkpoint
from posetsearch.running.progress import ProgressReporter
from posetsearch.running.provenance import source_revision
from posetsearch.running.runs import atomic_write_json
from posetsearch.running.summaries import STEP_GUARD, ProbeRunSummary
from posetsearch.spec import Spec
from posetsearch.structure import parallel
from posetsearch.structure.file_model import FileStage1

FINAL_FILE = "final.pt"  # a kept run's weights and replay when it ended (--keep-checkpoints)


def probe_run(
    spec: Spec,
    modules: Sequence[ModuleInfo],
    job: ProbeJob,
    stop: StopRule,
    out_dir: Path,
    threads: int | None,
    progress: ProgressReporter | None = None,
    resume: bool = False,
    pause_at: int | None = None,
    keep: bool = False,
) -> ProbeRunSummary:
    """One stage-1 run on the parallel structure, ended by ``stop`` (the plan's rule);
    series go to ``traces/run_<i>/``.

    With ``resume``, a finished run (its ``summary.json`` exists) is returned as it is, and an
    unfinished one continues from its last intact checkpoint. With ``pause_at`` (stop
    ``joint``: one round), the run trains until it has that many episodes, saves its
    checkpoint there and returns a summary with ``stopped_by`` ``"paused"`` without writing
    it: the next round continues from that checkpoint. A run that reaches the step guard
    first ends there as any run does.
    """

    started = time.monotonic()  # building the trainer is part of the run's time
    names = [m.name for m in modules]
    run_dir = Path(out_dir) / "traces" / f"run_{job.run}"
    summary_path = run_dir / "summary.json"
    if resume and summary_path.exists():
        return finished_run(job, stop, Path(out_dir))
    run_dir.mkdir(parents=True, exist_ok=True)
    trainer = Trainer(
        plan_trainer(
            spec, modules, parallel(names), job.seed, agent=spec.probe_agent(), threads=threads
        )
    )
    state, notes = _restore(trainer, run_dir / "checkpoint.pt", resume)
    attached = _Stage1Callbacks.attach(spec, names, job, stop, run_dir, trainer, state, started)
    loggers = tensorboard_callbacks(spec, run_dir, names, attached.probe)
    pause = [] if pause_at is None else [PauseAt(pause_at)]
    # a run already at its pause (a round resumed after its runs paused) does not train:
    # even a run of no steps would reset the env and move its random stream
    at_pause = pause_at is not None and trainer.episode >= pause_at
    try:
        if at_pause:
            stats = TrainStats(steps=trainer.step, episodes=trainer.episode)
        else:
            stats = trainer.run(
                stop.max_steps - trainer.step,
                [
                    attached.probe,
                    attached.dead,
                    *loggers,
                    *attached.rules.values(),
                    *pause,
                    attached.saver,
                ],
                progress=progress,
            )
        paused = pause_at is not None and trainer.episode >= pause_at
        paused = paused and trainer.step < stop.max_steps
        if paused and not at_pause:
            attached.saver.save(trainer)  # the next round starts exactly here
    finally:
        attached.close()
        for logger in loggers:
            logger.close()
    summary = _run_summary(job, stop, trainer, stats, attached, state, notes, paused)
    if not paused:
        _finish(run_dir, summary, trainer if keep else None)
    return summary


def _finish(run_dir: Path, summary: ProbeRunSummary, kept: Trainer | None = None) -> None:
    """A run that ended: its summary written, ``final.pt`` kept from the trainer ``kept``
    (``--keep-checkpoints``), its resumable checkpoints removed (a finished run is never
    resumed: they, replay included, only cost disk)."""

    if kept is not None:
        save_checkpoint(kept.checkpoint_state(replay=True), run_dir / FINAL_FILE)
    atomic_write_json(run_dir / "summary.json", summary.to_json())
    for leftover in run_dir.glob("checkpoint.pt*"):
        leftover.unlink(missing_ok=True)


def _run_summary(
    job: ProbeJob,
    stop: StopRule,
    trainer: Trainer,
    stats: TrainStats,
    attached: _Stage1Callbacks,
    state: dict | None,
    notes: Sequence[str],
    paused: bool,
) -> ProbeRunSummary:
    """What the run reports: its counts, times, scores, how it ended and its dead units."""
    score = attached.rules["score"]
    stop_rule = attached.rules.get(stop.kind, score)
    stopped_by = stop.kind if stop_rule.reached else STEP_GUARD
    if paused:
        stopped_by = "paused"
    train_seconds = attached.saver.earlier_train + stats.train_seconds  # a resume's too
    return ProbeRunSummary(
        run=job.run,
        seed=job.seed,
        steps=stats.steps,
        episodes=stats.episodes,
        wall_seconds=round(attached.saver.wall_seconds(), 3),
        steps_per_second=round(stats.steps / train_seconds, 1) if train_seconds else 0.0,
        engine=trainer.learner.engine,
        initial_score=score.initial_score,
        target_score=score.target,
        final_score=score.score,
        reached_target=score.reached,
        stop_rule=stop.kind,
        stopped_by=stopped_by,
        resumed_from_step=int(state["step"]) if state else None,
        note="; ".join([score.note, *notes]).strip("; "),
        source=source_revision(),
        **attached.dead.last(),
    )


def _restore(trainer: Trainer, ckpt_path: Path, resume: bool) -> tuple[dict | None, list[str]]:
    """With ``resume`` and a checkpoint, the trainer continues from it: its state and notes."""

    if not (resume and has_checkpoint(ckpt_path)):
        return None, []
    state, notes = load_checkpoint(ckpt_path)
    trainer.restore(state, str(ckpt_path))
    stage1 = state.get("stage1")
    if not isinstance(stage1, dict) or "episodes" not in stage1 or "rules" not in stage1:
        raise PosetsearchError(
            "is not a stage-1 checkpoint (no 'stage1' record); start a new inference",
            where=str(ckpt_path),
        )
    return state, notes


@dataclass
class _Stage1Callbacks:
    """A stage-1 run's callbacks: the uncertainty probe, the dead-unit probe, the stop rules
    (``score`` always; ``settled`` or ``episodes`` when they stop the run) and the
    checkpointer, which saves their state and must come last."""

    probe: UncertaintyProbe
    dead: DeadUnitProbe
    rules: dict[str, Any]
    saver: StageCheckpointer

    @classmethod
    def attach(
        cls,
        spec: Spec,
        names: list[str],
        job: ProbeJob,
        stop: StopRule,
        run_dir: Path,
        trainer: Trainer,
        state: dict | None,
        started: float | None = None,
    ) -> _Stage1Callbacks:

        p = spec.probe
        episodes = state["stage1"]["episodes"] if state else None
        probe = UncertaintyProbe(
            p.estimator,
            names,
            run_dir / "series.csv",
            resume_episodes=episodes,
            q_statistic=p.q_statistic,
            sigma_statistic=p.sigma_statistic,
        )
        dead = DeadUnitProbe(
            names, initial_sigmas(trainer), run_dir / "dead_units.csv", resume_episodes=episodes
        )
        score = ScoreStopRule(stop.warmup_episodes, stop.k, stop.score_window)
        rules: dict[str, Any] = {"score": score}
        if stop.kind == "settled":
            # the score rule still measures IS and S (reported), but only settling stops
            score.stops = False
            rules["settled"] = SettledStopRule(
                probe,
                spec.cluster,
                job.seed,
                stop.warmup_episodes,
                stop.settle_episodes,
                stop.settle_every,
                spec.highest_u_on_top,
            )
        elif stop.kind == "episodes":
            score.stops = False  # IS and S are still measured and reported
            rules["episodes"] = EpisodesStopRule(stop.episodes)
        elif stop.kind == "joint":
            score.stops = False  # the checks across the runs stop them; IS and S reported
        if state:
            for name, rule in rules.items():
                rule.load_state_dict(state["stage1"]["rules"][name])
        saver = StageCheckpointer(
            run_dir / "checkpoint.pt",
            probe,
            rules,
            p.checkpoint_every,
            p.checkpoint_minutes,
            earlier=state["stage1"].get("elapsed") if state else None,
            started=started,
        )
        return cls(probe, dead, rules, saver)

    def close(self) -> None:
        self.probe.close()
        self.dead.close()


class PauseAt:
    """Ends this part of a run once it has ``episodes`` episodes (a round of stop
    ``joint``); holds no state of its own, so a checkpoint resumes under any later pause."""

    def __init__(self, episodes: int) -> None:
        self.episodes = int(episodes)

    def on_step(self, trainer: Trainer, info: StepInfo) -> None:
        pass

    def on_episode_end(self, trainer: Trainer, info: EpisodeInfo) -> bool:
        return info.episode >= self.episodes


def finish_paused(
    out_dir: Path, summary: ProbeRunSummary, stopped_by: str, keep: bool = False
) -> ProbeRunSummary:
    """End a paused run (stop ``joint`` settled): its summary written with ``stopped_by``,
    its checkpoints removed (with ``keep``, its state kept as ``final.pt`` first), as a run
    its own stop rule ended."""

    run_dir = Path(out_dir) / "traces" / f"run_{summary.run}"
    if keep and (run_dir / "checkpoint.pt").exists():
        state, _notes = load_checkpoint(run_dir / "checkpoint.pt")
        save_checkpoint(state, run_dir / FINAL_FILE)
    done = summary.model_copy(update={"stopped_by": stopped_by})
    atomic_write_json(run_dir / "summary.json", done.to_json())
    for leftover in run_dir.glob("checkpoint.pt*"):
        leftover.unlink(missing_ok=True)
    return done


def initial_sigmas(trainer: Trainer) -> list[Any] | None:
    """Each module's weight sigmas as a fresh network of the run's kind holds them (they are
    set without randomness), flat; None for a network without noisy layers. The global torch
    random state is put back, so the run's own stream is untouched."""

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


def stage1_job(
    payload: dict[str, Any], progress: ProgressReporter | None = None
) -> ProbeRunSummary:
    """Executor entry point: one stage-1 run from plain data (``stage1_payload``)."""
    spec = Spec.model_validate(payload["spec"])
    modules = [ModuleInfo(**m) for m in payload["modules"]]
    job, stop = ProbeJob(**payload["job"]), StopRule(**payload["stop"])
    return probe_run(
        spec,
        modules,
        job,
        stop,
        Path(payload["out"]),
        payload["threads"],
        progress,
        payload["resume"],
        payload.get("pause_at"),
        payload.get("keep", False),
    )


def stage1_payload(
    plan: Plan,
    job: ProbeJob,
    out_dir: Path,
    threads: int,
    resume: bool,
    pause_at: int | None = None,
    keep: bool = False,
) -> dict[str, Any]:
    return {
        "pause_at": pause_at,
        "keep": keep,
        "spec": plan.spec.model_dump(mode="json"),
        "modules": [m.__dict__ for m in plan.modules],
        "job": job.__dict__,
        "stop": asdict(plan.stop),
        "out": str(out_dir),
        "threads": threads,
        "resume": resume,
    }


def _mean_over_runs(values: Sequence[dict[str, float] | None]) -> dict[str, float] | None:
    """Per module, the mean over the runs that recorded it (None when none did)."""
    recorded = [v for v in values if v]
    if not recorded:
        return None
    return {n: round(sum(v[n] for v in recorded) / len(recorded), 4) for n in recorded[0]}


def stage1_report(stop: StopRule, runs: Sequence[ProbeRunSummary]) -> FileStage1:
    """How stage 1's runs ended: by the stop rule, or at the step guard (``probe.max_steps``)
    before it; written into ``structure.json`` and shown by ``infer``."""
    at_guard = [r.run for r in runs if r.at_step_guard]
    warning = None
    if at_guard and len(at_guard) == len(runs):
        warning = (
            f"every run ({len(runs)}) ended at the step guard probe.max_steps "
            f"({stop.max_steps:,}) before the stop rule '{stop.kind}' ended it: "
            "this structure comes from a stage 1 the stop rule never ended"
        )
    elif at_guard:
        warning = (
            f"{len(at_guard)} of {len(runs)} runs (run {', '.join(map(str, at_guard))}) ended "
            f"at the step guard probe.max_steps ({stop.max_steps:,}) before the stop rule "
            f"'{stop.kind}' ended them"
        )
    return FileStage1(
        dead_units=_mean_over_runs([r.dead_units for r in runs]),
        sigma_at_init=_mean_over_runs([r.sigma_at_init for r in runs]),
        stop_rule=stop.kind,
        max_steps=stop.max_steps,
        steps=sum(r.steps for r in runs),
        runs=len(runs),
        ended_by_stop_rule=len(runs) - len(at_guard),
        runs_at_step_guard=at_guard,
        reached_target=sum(r.reached_target for r in runs),
        warning=warning,
    )
