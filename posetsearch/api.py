"""The library behind every command: each function takes a validated spec, returns a result.

The CLI only parses arguments and prints ``result.render()``.
"""

from __future__ import annotations

import contextlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import PosetsearchError
from .plan import Plan, make_plan
from .spec import Spec
from .structure import Structure, independent, load_structure, parallel, sequential


def resolve_structure(arg: str, plan: Plan) -> Structure:
    """``parallel`` | ``sequential`` | ``independent`` | ``inverse:PATH`` | a structure file."""
    names = plan.names
    builders = {"parallel": parallel, "sequential": sequential, "independent": independent}
    if arg in builders:
        return builders[arg](names)
    if arg in plan.spec.reference_structures:
        from .structure import from_levels

        return from_levels(plan.spec.reference_structures[arg], label=arg)
    if arg.startswith("inverse:"):
        return resolve_structure(arg.removeprefix("inverse:"), plan).inverse()
    path = Path(arg)
    if not path.exists():
        raise PosetsearchError(
            f"{arg!r} is neither parallel, sequential, independent, inverse:PATH, a reference "
            "structure of the spec, nor an existing structure file",
            where="--structure",
        )
    return load_structure(path, plan.modules)


@dataclass(frozen=True)
class TrainResult:
    out_dir: Path
    structure: Structure
    summary: dict[str, Any]

    def render(self) -> str:
        s = self.summary
        best = s["best_eval_return"]
        return "\n".join(
            [
                f"trained {s['structure']['description']} for {s['steps']:,} steps "
                f"({s['episodes']} episodes) in {s['wall_seconds']:.0f} s "
                f"({s['steps_per_second']:.0f} training steps/s)",
                f"  evaluation return: final {s['final_eval_return']:.1f}, best "
                + (f"{best:.1f}" if best is not None else "n/a"),
                f"  outputs in {self.out_dir}: curve.csv, summary.json, checkpoint.pt",
            ]
        )


@contextlib.contextmanager
def _progress(quiet: bool):
    if quiet:
        yield None
        return
    from .progress import make_progress

    progress = make_progress()
    with progress:
        yield progress


class _CurveRecorder:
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


def train(
    spec: Spec,
    structure: str = "parallel",
    out: Path | None = None,
    steps: int | None = None,
    quiet: bool = False,
    argv: Sequence[str] | None = None,
) -> TrainResult:
    """Stage 2: train ``spec``'s agent with a structure; write curve, summary, checkpoint."""
    from .runs import FolderLock, fresh_default_dir, prepare_out_dir

    plan = make_plan(spec, out_dir=out, command="train")
    chosen = resolve_structure(structure, plan)
    if out is None:
        default = fresh_default_dir(plan.out_dir.parent / f"train-{_slug(chosen.label)}")
        plan = make_plan(spec, out_dir=default)
    out_dir = prepare_out_dir(plan.out_dir)
    with FolderLock(out_dir):
        return _train_locked(spec, plan, chosen, out_dir, steps, quiet, argv)


def _train_locked(
    spec: Spec,
    plan: Plan,
    chosen: Structure,
    out_dir: Path,
    steps: int | None,
    quiet: bool,
    argv: Sequence[str] | None,
) -> TrainResult:
    import time

    from .agent.trainer import Trainer
    from .progress import TaskProgress
    from .runs import atomic_write_csv, atomic_write_json, write_run_header
    from .structure import build_file

    write_run_header(out_dir, spec, argv, structure=chosen.describe())
    n_steps = steps if steps is not None else spec.train.steps
    if n_steps < 1:
        raise PosetsearchError("must be at least 1", where="--steps")
    started = time.perf_counter()
    trainer = Trainer(spec, plan.modules, chosen, seed=spec.seed, threads=spec.train.threads)
    recorder = _CurveRecorder()
    with _progress(quiet) as progress:
        bar = TaskProgress(progress, f"train {chosen.label}", n_steps) if progress else None
        stats = trainer.run(
            n_steps,
            [recorder],
            eval_every=spec.train.eval_every,
            eval_games=spec.train.eval_games,
            progress=bar,
            checkpoint=out_dir / "checkpoint.pt",
        )
    t_eval = time.perf_counter()
    final = trainer.evaluate(spec.train.eval_games)
    stats.eval_seconds += time.perf_counter() - t_eval
    stats.evaluations.append((trainer.episode, trainer.step, final))
    trainer.save_checkpoint(out_dir / "checkpoint.pt")
    atomic_write_csv(
        out_dir / "curve.csv", ["episode", "step", "return", "length", "eval_return"], recorder.rows
    )
    structure_file = build_file(chosen, spec.env.id, plan.modules).model_dump(mode="json")
    evals = [e[2] for e in stats.evaluations]
    summary = {
        "steps": stats.steps,
        "episodes": stats.episodes,
        "wall_seconds": round(time.perf_counter() - started, 3),
        "train_seconds": round(stats.train_seconds, 3),
        "eval_seconds": round(stats.eval_seconds, 3),
        "steps_per_second": round(stats.steps_per_second, 2),
        "final_eval_return": final,
        "best_eval_return": max(evals) if evals else None,
        "evaluations": [{"episode": e, "step": s, "return": r} for e, s, r in stats.evaluations],
        "structure": {
            "description": chosen.describe(),
            "label": chosen.label,
            "levels": structure_file["levels"],
            "independent": chosen.independent,
        },
        "seed": spec.seed,
        "device": str(trainer.device),
        "spec": spec.model_dump(mode="json"),
    }
    atomic_write_json(out_dir / "summary.json", summary)
    return TrainResult(out_dir, chosen, summary)


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "-" for c in text).strip("-") or "custom"


def infer(
    spec: Spec,
    out: Path | None = None,
    workers: int | None = None,
    quiet: bool = False,
    argv: Sequence[str] | None = None,
    resume: bool = False,
):
    """Stage 1 and structure inference (see :mod:`posetsearch.inference`)."""
    from .inference import run_inference

    return run_inference(spec, out=out, workers=workers, quiet=quiet, argv=argv, resume=resume)
