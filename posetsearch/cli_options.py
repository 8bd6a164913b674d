"""The command line's shared arguments and options (typer annotations), and how a command's
flags become spec overrides: one definition for every command that takes them."""

from __future__ import annotations

import errno
import io
import json
import os
import sys
from pathlib import Path
from typing import Annotated

import typer

from posetsearch.errors import PosetsearchError

SpecArg = Annotated[
    Path,
    typer.Argument(
        help="The YAML spec file, or the bare name of a shipped spec (hopper, walker, ...).",
        show_default=False,
    ),
]
SetOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--set",
        help="Override a spec field: path=value, value parsed as YAML "
        "(e.g. --set agent.lr=3e-4 --set network.trunk='[64, 64]'). A mapping given for a "
        "section merges into it (--set 'probe={k: 2}' keeps probe's other keys). Repeatable.",
    ),
]
SeedOpt = Annotated[
    int | None, typer.Option("--seed", help="Override the spec's seed (0 <= seed < 2^32).")
]
DeviceOpt = Annotated[
    str | None,
    typer.Option("--device", help="auto | cpu | cuda: override the spec's device."),
]
OutOpt = Annotated[
    Path | None,
    typer.Option("--out", help="Output folder (default: runs/<spec name>/<command>, printed)."),
]
QuietOpt = Annotated[bool, typer.Option("--quiet", "-q", help="No progress bars.")]
ExecutorOpt = Annotated[
    str | None,
    typer.Option(
        "--executor",
        help="local (worker processes here) or ray (tasks on a Ray cluster); the spec's "
        "executor by default.",
    ),
]
RayAddressOpt = Annotated[
    str | None,
    typer.Option(
        "--ray-address",
        help="The Ray cluster (ray://head:10001, auto); default RAY_ADDRESS, else a local "
        "Ray instance.",
    ),
]
TensorBoardOpt = Annotated[
    bool,
    typer.Option(
        "--tensorboard",
        help="Write TensorBoard event files into each run's tensorboard/ folder (log.tensorboard"
        "; then: tensorboard --logdir OUT).",
    ),
]


CheckpointOpt = Annotated[
    str, typer.Option("--checkpoint", help="best (best.pt, the best evaluation) or last.")
]
RunDirArg = Annotated[
    Path, typer.Argument(help="The --out folder of `posetsearch train`.", show_default=False)
]


def load_spec_for_command(
    spec: Path,
    sets: list[str] | None,
    seed: int | None = None,
    device: str | None = None,
    tensorboard: bool = False,
    executor: str | None = None,
    ray_address: str | None = None,
):
    from posetsearch.spec import load_spec

    overrides = list(sets or [])
    if tensorboard:
        overrides.append("log.tensorboard=true")
    if executor is not None:
        from posetsearch.running.executors import executor_kind

        executor_kind(executor)  # an unknown name is refused, naming the known ones
        overrides.append(f"executor={executor}")
    if ray_address is not None:
        overrides.append(f"ray_address={json.dumps(ray_address)}")
    if seed is not None:
        overrides.append(f"seed={seed}")
    if device is not None:
        overrides.append(f"device={device}")
    return load_spec(spec, overrides=overrides)


# compare's and tune's own options
StructuresOpt = Annotated[
    str | None,
    typer.Option(
        "--structures",
        help="Comma-separated: parallel, sequential, independent, inferred, inverse, ddpg, "
        "or a name from reference_structures; any but ddpg and independent with +stage1 "
        "(inferred+stage1) starts from a kept stage-1 run (--from-stage1). Default: all of "
        "them (ddpg when stable-baselines3 is installed).",
    ),
]
StructureFileOpt = Annotated[
    Path | None,
    typer.Option(
        "--structure-file", help="The inferred structure; without it, inference runs first."
    ),
]
SeedsOpt = Annotated[int, typer.Option("--seeds", help="Seeds per structure.")]
CompareWorkersOpt = Annotated[
    int | None,
    typer.Option(
        "--workers", help="Worker processes (default: one per run, at most one per core)."
    ),
]
TrialsOpt = Annotated[
    int | None, typer.Option("--trials", help="Total finished trials (not per worker).")
]
TuneWorkersOpt = Annotated[
    int,
    typer.Option(
        "--workers",
        help="Local worker processes, one trial each (default 1: a study is usually "
        "shared by machines, each adding workers).",
    ),
]
StorageOpt = Annotated[
    str | None,
    typer.Option("--storage", help="Optuna storage URL (default: out/study.db, SQLite)."),
]
StudyOpt = Annotated[str | None, typer.Option("--study", help="Study name.")]


# evaluate's and export's own options
PlayDeviceOpt = Annotated[
    str, typer.Option("--device", help="auto | cpu | cuda: where the network runs.")
]
VideoOpt = Annotated[
    Path | None,
    typer.Option("--video", help="Record every episode as MP4 into this (new) folder."),
]
PlaySeedOpt = Annotated[
    int | None, typer.Option("--seed", help="First episode's env seed (default: spec's).")
]
ExportFormatOpt = Annotated[
    str,
    typer.Option(
        "--format",
        help="torchscript (torch.jit.load; deprecated by torch 2.10+, still widest "
        "support) or pt2 (torch.export.load(...).module()).",
    ),
]
BatchOpt = Annotated[
    bool,
    typer.Option(
        "--batch",
        help="The file takes a batch of observations (B, obs) and returns (B, actions), "
        "any B, instead of one observation.",
    ),
]


def emit(text: str) -> None:
    """Print ``text`` on standard output, all of it or an error: a pipe or file that takes
    only part (a file-size limit, a full disk) is reported, not left cut with exit 0. The
    kernel answers such a write with a short count, and Python's buffered stdout drops the
    error of the write after it, so the bytes go out with ``os.write`` in a loop."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError, io.UnsupportedOperation):
        typer.echo(text)  # a captured stdout (tests, notebooks): nothing to cut
        return
    sys.stdout.flush()
    view = memoryview((text + "\n").encode("utf-8"))
    try:
        while view:
            written = os.write(fd, view)
            if written <= 0:
                raise OSError(errno.EIO, "the output took no more bytes")
            view = view[written:]
    except BrokenPipeError:
        raise  # a reader that stopped early (| head): handled in main
    except OSError as exc:
        raise PosetsearchError(
            f"the output was cut: {exc.strerror} (a file-size limit or a full disk?)",
            where="standard output",
        ) from None


KeepCheckpointsOpt = Annotated[
    bool,
    typer.Option(
        "--keep-checkpoints",
        help="Keep every stage-1 run's weights and replay (traces/run_<i>/final.pt; the "
        "replay takes 4 x obs dims + modules + 9 bytes a step it holds), which `train "
        "--from-stage1` and `compare --from-stage1` start stage 2 from.",
    ),
]

FromStage1RunOpt = Annotated[
    Path | None,
    typer.Option(
        "--from-stage1",
        help="Start from a kept stage-1 run (<infer --out>/traces/run_<i> of an inference "
        "made with --keep-checkpoints): its trunk and module heads, the rows that read "
        "the parents at zero (so it starts as that network's function), its replay and "
        "its exploration schedule.",
    ),
]

FromStage1InferOpt = Annotated[
    Path | None,
    typer.Option(
        "--from-stage1",
        help="An inference made with --keep-checkpoints: a structure named X+stage1 "
        "(e.g. inferred+stage1) trains X from its kept runs (seed k from run k mod n), "
        "and inferred is its structure. Without it, X+stage1 uses the comparison's own "
        "inference, which then keeps its runs.",
    ),
]
