"""The command line's shared arguments and options (typer annotations), and how a command's
flags become spec overrides: one definition for every command that takes them."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from .errors import PosetsearchError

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
    from .spec import load_spec

    overrides = list(sets or [])
    if tensorboard:
        overrides.append("log.tensorboard=true")
    if executor is not None:
        if executor not in ("local", "ray"):
            raise PosetsearchError(f"{executor!r}: choose local or ray", where="--executor")
        overrides.append(f"executor={executor}")
    if ray_address is not None:
        overrides.append(f"ray_address={json.dumps(ray_address)}")
    if seed is not None:
        overrides.append(f"seed={seed}")
    if device is not None:
        overrides.append(f"device={device}")
    return load_spec(spec, overrides)
