"""Run folders: atomic writes, the resolved spec and provenance beside every output."""

from __future__ import annotations

import csv
import io
import json
import os
import platform
import sys
import tempfile
from collections.abc import Iterable, Sequence
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any

from . import __version__
from .errors import RunFolderError
from .spec import Spec, spec_to_yaml


def prepare_out_dir(path: Path) -> Path:
    """Create the out folder (and parents); a clear error if that is impossible."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise RunFolderError("exists and is not a folder", where=f"--out {path}")
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise RunFolderError(f"cannot write there: {exc.strerror}", where=f"--out {path}") from None
    return path


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write to a temporary file in the same folder, flush, fsync, then rename over ``path``."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise RunFolderError(f"cannot write {path.name}: {exc.strerror}", where=str(path)) from None


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: Path, data: Any) -> None:
    atomic_write_text(path, json.dumps(data, indent=2, sort_keys=False) + "\n")


def atomic_write_csv(path: Path, header: Sequence[str], rows: Iterable[Sequence[Any]]) -> None:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)
    atomic_write_text(path, buf.getvalue())


def atomic_torch_save(obj: Any, path: Path) -> None:
    import torch

    buf = io.BytesIO()
    torch.save(obj, buf)
    atomic_write_bytes(path, buf.getvalue())


_PACKAGES = ("torch", "gymnasium", "mujoco", "numpy", "tslearn", "networkx", "pydantic", "optuna")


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
        "packages": versions,
        **extra,
    }


def write_run_header(out: Path, spec: Spec, argv: Sequence[str] | None, **extra: Any) -> None:
    """The resolved spec (YAML) and provenance (JSON) every run folder starts with."""
    atomic_write_text(out / "spec.resolved.yaml", spec_to_yaml(spec))
    atomic_write_json(out / "provenance.json", provenance(spec, argv, **extra))
