"""One stage-2 training run into a folder: ``curve.csv``, ``summary.json``, ``checkpoint.pt``.

Shared by ``posetsearch train`` and ``posetsearch compare``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .envs.make import ModuleInfo
from .spec import Spec
from .structure import Structure

CURVE_HEADER = ["episode", "step", "return", "length", "eval_return"]


class CurveRecorder:
    """Collects one row per training episode for ``curve.csv``."""

    def __init__(self) -> None:
        self.rows: list[tuple[Any, ...]] = []

    def on_step(self, trainer: Any, info: Any) -> None:
        pass

    def on_episode_end(self, trainer: Any, info: Any) -> bool:
        self.rows.append(
            (info.episode, info.step, round(info.ret, 6), info.length, info.eval_return)
        )
        return False


def train_run(
    spec: Spec,
    modules: Sequence[ModuleInfo],
    structure: Structure,
    seed: int,
    steps: int,
    out_dir: Path,
    progress: Any = None,
    threads: int | None = None,
    callbacks: Sequence[Any] = (),
) -> dict[str, Any]:
    """Train ``structure`` for ``steps`` env steps with ``seed``; write the run's files."""
    from .agent.trainer import Trainer
    from .runs import atomic_write_csv, atomic_write_json

    started = time.perf_counter()
    trainer = Trainer(spec, modules, structure, seed=seed, threads=threads or spec.train.threads)
    recorder = CurveRecorder()
    stats = trainer.run(
        steps,
        [recorder, *callbacks],
        eval_every=spec.train.eval_every,
        eval_games=spec.train.eval_games,
        progress=progress,
        checkpoint=out_dir / "checkpoint.pt",
    )
    t_eval = time.perf_counter()
    final = trainer.evaluate(spec.train.eval_games)
    stats.eval_seconds += time.perf_counter() - t_eval
    stats.evaluations.append((trainer.episode, trainer.step, final))
    trainer.save_checkpoint(out_dir / "checkpoint.pt")
    atomic_write_csv(out_dir / "curve.csv", CURVE_HEADER, recorder.rows)
    evals = [e[2] for e in stats.evaluations]
    summary = {
        "steps": stats.steps,
        "episodes": stats.episodes,
        "wall_seconds": round(time.perf_counter() - started, 3),
        "train_seconds": round(stats.train_seconds, 3),
        "eval_seconds": round(stats.eval_seconds, 3),
        "steps_per_second": round(stats.steps_per_second, 2),
        "final_eval_return": final,
        "best_eval_return": max(evals),
        "evaluations": [{"episode": e, "step": s, "return": r} for e, s, r in stats.evaluations],
        "structure": {
            "description": structure.describe(),
            "label": structure.label,
            "levels": [list(level) for level in structure.levels],
            "independent": structure.independent,
        },
        "seed": seed,
        "device": str(trainer.device),
        "spec": spec.model_dump(mode="json"),
    }
    atomic_write_json(out_dir / "summary.json", summary)
    return summary
