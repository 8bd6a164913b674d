"""What produced a run: the spec, the command line, the versions of the packages, the machine."""

from __future__ import annotations

import os
import platform
import sys
from collections.abc import Sequence
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any

from posetsearch import __version__
from posetsearch.running.runs import atomic_write_json, atomic_write_text
from posetsearch.spec import Spec, spec_to_yaml

_PACKAGES = ("torch", "gymnasium", "mujoco", "numpy", "tslearn", "networkx", "pydantic", "optuna")


def machine_description() -> str:
    """``"<cores> cores, <CPU model>"``: what a measured figure was measured on (machines of
    one kind differ in speed, so reports name the CPU)."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text(encoding="utf-8").splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{os.cpu_count()} cores, {cpu}"


def provenance(spec: Spec, argv: Sequence[str] | None = None, **extra: Any) -> dict[str, Any]:
    """What produced an artifact: version, command line, seed, packages, machine, time."""
    versions = {}
    for name in _PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return {
        "posetsearch_version": __version__,
        "command": list(argv) if argv is not None else None,
        "seed": spec.seed,
        "spec_name": spec.name,
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "machine": machine_description(),
        "packages": versions,
        **extra,
    }


def write_run_header(
    out: Path, spec: Spec, argv: Sequence[str] | None, kind: str, **extra: Any
) -> None:
    """The resolved spec (YAML) and provenance (JSON, naming the ``kind`` of run) every run
    folder starts with."""
    atomic_write_text(out / "spec.resolved.yaml", spec_to_yaml(spec))
    atomic_write_json(out / "provenance.json", provenance(spec, argv, kind=kind, **extra))
