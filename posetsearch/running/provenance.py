"""What produced a run: the spec, the command line, the versions of the packages, the machine."""

from __future__ import annotations

import functools
import os
import platform
import subprocess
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


# what decides a result in a checkout (the dirty check reads these alone)
CODE_PATHS = ("posetsearch", "benchmarks/*.py", "pyproject.toml")


@functools.cache
def source_revision() -> dict[str, Any] | None:
    """The git commit of the checkout this package runs from and whether its code differs
    from it (``{"commit": ..., "dirty": ...}``: the package, the benchmark scripts and
    ``pyproject.toml``; records and pages written since do not count); ``None`` for an
    installed package or where git cannot say. Read once per process: a long study names the
    code it started with."""
    root = Path(__file__).resolve().parents[2]
    if not (root / ".git").exists():
        return None
    try:
        commit = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        status = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no", "--"]
            + list(CODE_PATHS),
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    return {"commit": commit, "dirty": bool(status.strip())}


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
        "source": source_revision(),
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
