"""The ``posetsearch`` command line: parse, call one library function, render.

No training logic lives here, and heavy libraries (torch, tslearn, optuna) are imported only
inside the commands that need them, so ``--help``, ``validate``, ``plan`` and ``schema`` answer
quickly. Every :class:`PosetsearchError` becomes a message and exit code 2 in :func:`main`.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import sys
from pathlib import Path
from typing import Annotated

import typer

from posetsearch import __version__
from posetsearch.cli_options import (
    BatchOpt,
    CheckpointOpt,
    CompareWorkersOpt,
    DeviceOpt,
    ExecutorOpt,
    ExportFormatOpt,
    FromStage1InferOpt,
    FromStage1RunOpt,
    KeepCheckpointsOpt,
    OutOpt,
    PlayDeviceOpt,
    PlaySeedOpt,
    QuietOpt,
    RayAddressOpt,
    RunDirArg,
    SeedOpt,
    SeedsOpt,
    SetOpt,
    SpecArg,
    StorageOpt,
    StructureFileOpt,
    StructuresOpt,
    StudyOpt,
    TensorBoardOpt,
    TrialsOpt,
    TuneWorkersOpt,
    VideoOpt,
    emit,
    load_spec_for_command,
)
from posetsearch.errors import PosetsearchError
from posetsearch.structure.render import FORMATS as SHOW_FORMATS

app = typer.Typer(
    name="posetsearch",
    help="Infer the structure of branching Deep Q-Networks from module uncertainty "
    "(Sakryukin et al., ICML 2020).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _version(value: bool) -> None:
    if value:
        emit(f"posetsearch {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool,
        typer.Option("--version", callback=_version, is_eager=True, help="Print the version."),
    ] = False,
) -> None:
    """Infer the structure of branching Deep Q-Networks from module uncertainty."""


@app.command()
def validate(spec: SpecArg, set_: SetOpt = None) -> None:
    """Check a spec, its environment included, and say ok or what is wrong."""
    from posetsearch.api import validate as run_validate

    plan = run_validate(load_spec_for_command(spec, set_))
    emit(f"ok: {spec} ({plan.env_id}, {len(plan.modules)} modules: {', '.join(plan.names)})")
    for note in plan.notes:
        typer.echo(f"note: {note}", err=True)


@app.command()
def plan(
    spec: SpecArg,
    set_: SetOpt = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the plan as JSON.")] = False,
    out: OutOpt = None,
) -> None:
    """Print the explicit plan a spec compiles into: modules, bins, probe jobs, stop rule."""
    from posetsearch.api import plan as run_plan

    resolved = run_plan(load_spec_for_command(spec, set_), out=out)
    emit(resolved.to_json() if as_json else resolved.render())


@app.command()
def init(
    name: Annotated[str, typer.Argument(help="A shipped spec: hopper, walker, ...")],
    out: Annotated[
        Path | None, typer.Option("--out", help="Where to write it (default: NAME.yaml here).")
    ] = None,
) -> None:
    """Copy a shipped spec into a file to edit (never over an existing file)."""
    from posetsearch.api import init as run_init

    target = run_init(name, out=out)
    emit(f"wrote {target} (posetsearch validate {target}; posetsearch infer {target})")


@app.command()
def schema(
    which: Annotated[str, typer.Argument(help="spec or structure.", show_default=False)],
) -> None:
    """Print the JSON Schema of the spec or of the structure file."""
    from posetsearch.api import schema as run_schema

    emit(json.dumps(run_schema(which), indent=2))


@app.command()
def train(
    spec: SpecArg,
    structure: Annotated[
        str,
        typer.Option(
            "--structure",
            "-s",
            help="parallel | sequential | independent | inverse:PATH | PATH to a structure file.",
        ),
    ] = "parallel",
    out: OutOpt = None,
    steps: Annotated[int | None, typer.Option("--steps", help="Override train.steps.")] = None,
    seed: SeedOpt = None,
    device: DeviceOpt = None,
    set_: SetOpt = None,
    quiet: QuietOpt = False,
    tensorboard: TensorBoardOpt = False,
    resume: Annotated[
        bool,
        typer.Option(
            "--resume",
            help="Continue an interrupted run in --out from its last resumable state "
            "(resume.pt, saved at every evaluation and every train.checkpoint_minutes).",
        ),
    ] = False,
    from_stage1: FromStage1RunOpt = None,
) -> None:
    """Train a (Noisy) Double DQN with a given structure; write curve.csv, summary.json."""
    from posetsearch.api import train as run_train

    result = run_train(
        load_spec_for_command(spec, set_, seed, device, tensorboard),
        structure,
        out=out,
        steps=steps,
        quiet=quiet,
        argv=sys.argv,
        resume=resume,
        from_stage1=from_stage1,
    )
    emit(result.render())


@app.command()
def infer(
    spec: SpecArg,
    out: OutOpt = None,
    workers: Annotated[
        int | None,
        typer.Option(
            "--workers", help="Worker processes (default: one per run, at most one per core)."
        ),
    ] = None,
    seed: SeedOpt = None,
    device: DeviceOpt = None,
    set_: SetOpt = None,
    executor: ExecutorOpt = None,
    ray_address: RayAddressOpt = None,
    quiet: QuietOpt = False,
    tensorboard: TensorBoardOpt = False,
    resume: Annotated[
        bool,
        typer.Option(
            "--resume",
            help="Continue an interrupted inference in --out: finished runs are kept, the "
            "others continue from their last checkpoint. On a finished inference it repeats "
            "only the clustering, with the spec's current cluster options.",
        ),
    ] = False,
    keep_checkpoints: KeepCheckpointsOpt = False,
) -> None:
    """Stage 1 and inference: probe uncertainty, cluster, write structure.json."""
    from posetsearch.api import infer as run_infer

    result = run_infer(
        load_spec_for_command(spec, set_, seed, device, tensorboard, executor, ray_address),
        out=out,
        workers=workers,
        quiet=quiet,
        argv=sys.argv,
        resume=resume,
        keep_checkpoints=keep_checkpoints,
    )
    emit(result.render())


@app.command()
def evaluate(
    run_dir: RunDirArg,
    episodes: Annotated[int, typer.Option("--episodes", "-n", help="Greedy episodes.")] = 10,
    checkpoint: CheckpointOpt = "best",
    video: VideoOpt = None,
    seed: PlaySeedOpt = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
    device: PlayDeviceOpt = "cpu",
    quiet: QuietOpt = False,
) -> None:
    """Play a trained run's greedy policy; print the mean and std return.

    Each episode's return goes to stderr as it ends, unless -q."""
    from posetsearch.api import evaluate as run_evaluate

    result = run_evaluate(
        run_dir,
        episodes=episodes,
        checkpoint=checkpoint,
        video=video,
        seed=seed,
        device=device,
        quiet=quiet,
    )
    emit(json.dumps(result.to_dict(), indent=2) if as_json else result.render())


@app.command()
def export(
    run_dir: RunDirArg,
    out: Annotated[Path, typer.Option("--out", help="The TorchScript file to write.")],
    checkpoint: CheckpointOpt = "best",
    fmt: ExportFormatOpt = "torchscript",
    device: PlayDeviceOpt = "cpu",
    quiet: QuietOpt = False,
    batch: BatchOpt = False,
) -> None:
    """Write a trained policy as one file for torch alone: observation in, action out.

    The action is continuous; the file runs on the device it was exported on."""
    from posetsearch.api import export as run_export

    path = run_export(
        run_dir, out, checkpoint=checkpoint, fmt=fmt, device=device, quiet=quiet, batch=batch
    )
    load = (
        f"torch.jit.load({str(path)!r})"
        if fmt == "torchscript"
        else f"torch.export.load({str(path)!r}).module()"
    )
    emit(
        f"wrote {path}: policy = {load}; "
        + (
            "actions = policy(obs) (a float tensor of observations, one per row, in; one "
            "continuous action per row out)"
            if batch
            else "action = policy(obs) (one observation as a float tensor in, the continuous "
            "action out)"
        )
    )


@app.command()
def show(
    file: Annotated[Path, typer.Argument(help="A structure file.", show_default=False)],
    fmt: Annotated[
        str, typer.Option("--format", "-f", help=" | ".join(SHOW_FORMATS) + ".")
    ] = "text",
) -> None:
    """Print a structure file as text, or convert it to dot, GraphML or node-link JSON."""
    from posetsearch.api import show as run_show

    emit(run_show(file, fmt=fmt))


@app.command()
def compare(
    spec: SpecArg,
    structures: StructuresOpt = None,
    structure_file: StructureFileOpt = None,
    seeds: SeedsOpt = 2,
    steps: Annotated[int | None, typer.Option("--steps", help="Override train.steps.")] = None,
    workers: CompareWorkersOpt = None,
    out: OutOpt = None,
    seed: SeedOpt = None,
    device: DeviceOpt = None,
    set_: SetOpt = None,
    executor: ExecutorOpt = None,
    ray_address: RayAddressOpt = None,
    quiet: QuietOpt = False,
    tensorboard: TensorBoardOpt = False,
    from_stage1: FromStage1InferOpt = None,
) -> None:
    """Train several structures for the same budget and seeds; write report.md, curves.png."""
    from posetsearch.api import compare as run_compare

    labels = [s.strip() for s in structures.split(",") if s.strip()] if structures else None
    result = run_compare(
        load_spec_for_command(spec, set_, seed, device, tensorboard, executor, ray_address),
        structures=labels,
        seeds=seeds,
        steps=steps,
        workers=workers,
        out=out,
        structure_file=structure_file,
        quiet=quiet,
        argv=sys.argv,
        from_stage1=from_stage1,
    )
    emit(result.render())


@app.command()
def tune(
    spec: SpecArg,
    trials: TrialsOpt = None,
    workers: TuneWorkersOpt = 1,
    storage: StorageOpt = None,
    study: StudyOpt = None,
    out: OutOpt = None,
    seed: SeedOpt = None,
    device: DeviceOpt = None,
    set_: SetOpt = None,
    executor: ExecutorOpt = None,
    ray_address: RayAddressOpt = None,
    quiet: QuietOpt = False,
) -> None:
    """Optuna study around bins, k, n (and any spec field); re-running resumes it."""
    from posetsearch.api import tune as run_tune

    result = run_tune(
        load_spec_for_command(spec, set_, seed, device, executor=executor, ray_address=ray_address),
        trials=trials,
        workers=workers,
        storage=storage,
        study=study,
        out=out,
        quiet=quiet,
        argv=sys.argv,
    )
    emit(result.render())


def main() -> None:
    """Console entry point: the one place user errors become exit code 2."""
    try:
        app()
    except PosetsearchError as exc:
        where = f"{exc.where}: " if exc.where else ""
        sys.stderr.write(f"error: {where}{exc.message}\n")
        sys.exit(exc.exit_code)
    except KeyboardInterrupt:
        sys.stderr.write("interrupted\n")
        sys.exit(130)
    except SystemExit as exc:
        if exc.code == 130:  # typer turns Ctrl-C inside a command into a silent exit 130
            sys.stderr.write("interrupted\n")
        raise
    except BrokenPipeError:
        # the reader stopped early (``| head``): as a Unix tool killed by SIGPIPE, quietly
        with contextlib.suppress(OSError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        sys.exit(141)
    except OSError as exc:
        # A full disk or a folder that became unwritable mid-run is the machine's state, not a
        # bug: say which file, and that what was written before stays valid (every artifact is
        # written to a temporary file and renamed; checkpoints keep their previous copy).
        if exc.errno not in _STORAGE_ERRNOS:
            raise
        name = f"{exc.filename}: " if exc.filename else ""
        sys.stderr.write(
            f"error: {name}cannot write: {exc.strerror}. Files finished before this (and the "
            "last checkpoint) are intact; free space or choose another --out, then run the "
            "same command again (with --resume where it has one).\n"
        )
        sys.exit(2)


_STORAGE_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS, errno.EACCES, errno.EPERM}


if __name__ == "__main__":
    main()
