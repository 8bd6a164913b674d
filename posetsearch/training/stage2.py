"""Stage 2: one training run into a folder: ``curve.csv``, ``summary.json``, ``checkpoint.pt``
(the last weights) and ``best.pt`` (the weights of the best evaluation so far).

Shared by ``posetsearch train`` and ``posetsearch compare``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from posetsearch.agent.trainer import (
    Callback,
    EpisodeInfo,
    PeriodicCheckpoint,
    StepInfo,
    Trainer,
    TrainStats,
)
from posetsearch.envs.discretise import ModuleInfo
from posetsearch.errors import RunFolderError
from posetsearch.outputs.tensorboard_log import tensorboard_callbacks
from posetsearch.planning.trainer_plan import plan_trainer
from posetsearch.running.checkpoints import has_checkpoint, load_checkpoint, save_checkpoint
from posetsearch.running.progress import ProgressReporter
from posetsearch.running.provenance import source_revision
from posetsearch.running.runs import atomic_write_csv, atomic_write_json
from posetsearch.running.summaries import Evaluation, TrainedStructure, TrainSummary
from posetsearch.spec import Spec
from posetsearch.structure import Structure
from posetsearch.training.warm_start import Stage1Start, start_from_stage1

# one row per training episode; ``evaluation`` says "periodic" on the rows of an evaluation
# every ``train.eval_every`` episodes, and the last row is the "final" evaluation at the step
# budget (no episode ended there: its return and length are empty)
CURVE_HEADER = ["episode", "step", "return", "length", "eval_return", "evaluation"]
RESUME_FILE = "resume.pt"  # the resumable state of an unfinished run
BEST_FILE = "best.pt"  # the weights at the best evaluation so far (what `evaluate` plays)
LAST_FILE = "checkpoint.pt"


def curve_rows(
    episode_rows: Sequence[Sequence[Any]], final: tuple[int, int, float]
) -> list[tuple[Any, ...]]:
    """``curve.csv``'s rows: each ``(episode, step, return, length, eval_return)`` with its
    evaluation kind, then the final evaluation ``(episode, step, return)``."""
    rows = [(*row, "periodic" if row[4] is not None else "") for row in episode_rows]
    episode, step, ret = final
    return [*rows, (episode, step, "", "", ret, "final")]


def marked_evaluations(triples: Sequence[Sequence[Any]]) -> list[Evaluation]:
    """``(episode, step, return)`` of a finished run, periodic ones first and the final one
    last, as the summary's evaluations."""
    last = len(triples) - 1
    return [
        Evaluation(episode=e, step=s, ret=r, final=i == last) for i, (e, s, r) in enumerate(triples)
    ]


class CurveRecorder:
    """Collects one row per training episode for ``curve.csv``."""

    def __init__(self) -> None:
        self.rows: list[tuple[Any, ...]] = []

    def on_step(self, trainer: Trainer, info: StepInfo) -> None:
        pass

    def on_episode_end(self, trainer: Trainer, info: EpisodeInfo) -> bool:
        self.rows.append(
            (info.episode, info.step, round(info.ret, 6), info.length, info.eval_return)
        )
        return False


class TrainCheckpointer(PeriodicCheckpoint):
    """Saves ``checkpoint.pt`` and a resumable ``resume.pt`` at every evaluation and at least
    every ``minutes``.

    ``resume.pt`` adds the replay buffer, the curve so far and the time spent, so that
    ``train --resume`` after a crash continues exactly where this left off. It must come after
    the :class:`CurveRecorder` in the callback list (so this episode's row is saved).
    """

    def __init__(
        self,
        out_dir: Path,
        recorder: CurveRecorder,
        every: int,
        minutes: float,
        prior: dict[str, Any],
        started: float | None = None,
    ) -> None:
        super().__init__(
            Path(out_dir) / RESUME_FILE,
            every,
            minutes,
            prior["wall_seconds"],
            prior["train_seconds"],
            started,
        )
        self.out_dir, self.recorder = Path(out_dir), recorder
        self.prior = prior  # what earlier (resumed-from) parts of this run spent

    def extra(self, trainer: Trainer) -> dict:
        stats = trainer.current_stats
        return {
            "train": {
                "rows": [list(row) for row in self.recorder.rows],
                "wall_seconds": self.wall_seconds(),
                "train_seconds": self.train_seconds(trainer),
                "eval_seconds": self.prior["eval_seconds"] + stats.eval_seconds,
                "evaluations": self.prior["evaluations"] + [list(e) for e in stats.evaluations],
            }
        }

    def after_save(self, trainer: Trainer) -> None:
        trainer.save_checkpoint(self.out_dir / LAST_FILE)


class BestCheckpoint:
    """Saves ``best.pt`` whenever an evaluation beats every earlier one (SB3's
    ``EvalCallback(best_model_save_path=...)``); ``best`` is the best return before this
    part of the run (a resumed run keeps its earlier best)."""

    def __init__(self, out_dir: Path, best: float | None) -> None:
        self.path, self.best = Path(out_dir) / BEST_FILE, best

    def offer(self, trainer: Trainer, eval_return: float | None) -> None:
        if eval_return is None or (self.best is not None and eval_return <= self.best):
            return
        self.best = float(eval_return)
        state = trainer.checkpoint_state()
        state["eval_return"] = self.best

        save_checkpoint(state, self.path)

    def on_step(self, trainer: Trainer, info: StepInfo) -> None:
        pass

    def on_episode_end(self, trainer: Trainer, info: EpisodeInfo) -> bool:
        self.offer(trainer, info.eval_return)
        return False


def train_run(
    spec: Spec,
    modules: Sequence[ModuleInfo],
    structure: Structure,
    seed: int,
    steps: int,
    out_dir: Path,
    progress: ProgressReporter | None = None,
    threads: int | None = None,
    callbacks: Sequence[Callback] = (),
    resume: bool = False,
    start: Stage1Start | None = None,
) -> TrainSummary:
    """Train ``structure`` for ``steps`` env steps with ``seed``; write the run's files.

    With ``resume``, a finished run (``summary.json``) is returned as it is and an unfinished
    one continues from its ``resume.pt``: same curve, same final weights as without the crash.
    ``start``: begin from a kept stage-1 run (:mod:`posetsearch.training.warm_start`).
    """

    out_dir = Path(out_dir)
    if resume and (out_dir / "summary.json").exists():
        return TrainSummary.read(out_dir / "summary.json")
    started = time.monotonic()  # the clock of resume.pt's wall time and of the summary's
    trainer = Trainer(
        plan_trainer(spec, modules, structure, seed, threads=threads or spec.train.threads)
    )
    recorder = CurveRecorder()
    prior, resumed_from = _resume_training(trainer, recorder, out_dir, resume)
    if start is not None and resumed_from is None:  # a resumed run holds it already
        start_from_stage1(trainer, start)
    saver = TrainCheckpointer(
        out_dir, recorder, spec.train.eval_every, spec.train.checkpoint_minutes, prior, started
    )
    earlier = [e[2] for e in prior["evaluations"]]
    best = BestCheckpoint(out_dir, max(earlier) if earlier else None)

    loggers = tensorboard_callbacks(spec, out_dir, [m.name for m in modules])
    try:
        stats = trainer.run(
            max(0, steps - trainer.step),
            [recorder, best, *loggers, saver, *callbacks],
            eval_every=spec.train.eval_every,
            eval_games=spec.train.eval_games,
            progress=progress,
        )
        t_eval = time.perf_counter()
        final = trainer.evaluate(spec.train.eval_games)
        stats.eval_seconds += time.perf_counter() - t_eval
        stats.evaluations.append((trainer.episode, trainer.step, final))
        for logger in loggers:
            logger.log_eval(final, trainer.step)
    finally:
        for logger in loggers:
            logger.close()
    best.offer(trainer, final)
    trainer.save_checkpoint(out_dir / LAST_FILE)
    final_row = (trainer.episode, trainer.step, final)
    atomic_write_csv(out_dir / "curve.csv", CURVE_HEADER, curve_rows(recorder.rows, final_row))
    summary = _train_summary(
        spec, trainer, structure, seed, stats, prior, final, resumed_from, saver.wall_seconds()
    )
    if trainer.started_from is not None:
        summary = summary.model_copy(update={"started_from": trainer.started_from})
    atomic_write_json(out_dir / "summary.json", summary.to_json())
    # a finished run is never resumed: its replay copy only costs disk
    for leftover in out_dir.glob(RESUME_FILE + "*"):
        leftover.unlink(missing_ok=True)
    return summary


def _resume_training(
    trainer: Trainer, recorder: CurveRecorder, out_dir: Path, resume: bool
) -> tuple[dict[str, Any], int | None]:
    """With ``resume`` and a ``resume.pt``, the trainer and the curve continue from it: the
    time and evaluations before it, and the step it resumed from."""

    prior: dict[str, Any] = {"train_seconds": 0.0, "eval_seconds": 0.0, "evaluations": []}
    if not (resume and has_checkpoint(out_dir / RESUME_FILE)):
        return {**prior, "wall_seconds": 0.0}, None
    state, _notes = load_checkpoint(out_dir / RESUME_FILE)
    trainer.restore(state, str(out_dir / RESUME_FILE))
    try:
        recorder.rows = [tuple(row) for row in state["train"]["rows"]]
        prior = {k: state["train"][k] for k in prior}
        # a checkpoint written before it carried wall time: its earlier part counts as 0
        prior["wall_seconds"] = float(state["train"].get("wall_seconds", 0.0))
    except (KeyError, TypeError) as exc:
        raise RunFolderError(
            f"is not a complete training checkpoint (no {exc}); train into a new --out",
            where=str(out_dir / RESUME_FILE),
        ) from None
    return prior, trainer.step


def _train_summary(
    spec: Spec,
    trainer: Trainer,
    structure: Structure,
    seed: int,
    stats: TrainStats,
    prior: dict[str, Any],
    final: float,
    resumed_from: int | None,
    wall_seconds: float,
) -> TrainSummary:
    """The run's ``summary.json``: this run's figures joined to those before a resume."""
    evaluations = [tuple(e) for e in prior["evaluations"]] + stats.evaluations
    evals = [e[2] for e in evaluations]
    train_seconds = prior["train_seconds"] + stats.train_seconds
    summary = TrainSummary(
        steps=stats.steps,
        episodes=stats.episodes,
        wall_seconds=round(wall_seconds, 3),
        train_seconds=round(train_seconds, 3),
        eval_seconds=round(prior["eval_seconds"] + stats.eval_seconds, 3),
        steps_per_second=round(stats.steps / train_seconds, 2) if train_seconds else 0.0,
        final_eval_return=final,
        best_eval_return=max(evals),
        evaluations=marked_evaluations(evaluations),
        structure=TrainedStructure(
            description=structure.describe(),
            label=structure.label,
            levels=[list(level) for level in structure.levels],
            independent=structure.independent,
        ),
        seed=seed,
        device=str(trainer.device),
        engine=trainer.learner.engine,
        threads=trainer.threads_record(),
        resumed_from_step=resumed_from,
        spec=spec.model_dump(mode="json"),
        source=source_revision(),
    )
    return summary
