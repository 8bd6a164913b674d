"""Checkpoints: written whole before they replace the last one (whose copy stays as ``.prev``),
each with a sha256 sidecar, and read back with a fallback to the previous copy."""

from __future__ import annotations

import hashlib
import io
import os
import re
import shutil
from pathlib import Path
from typing import Any

import torch

from posetsearch.errors import RunFolderError
from posetsearch.running.runs import _write_error, _write_temporary, atomic_write_text


def _keep_copy(src: Path, dst: Path) -> None:
    """``dst`` becomes a copy of ``src`` (a hard link where the filesystem has them), in one
    rename: ``src`` stays where it is."""

    tmp = dst.with_name(f".{dst.name}.{os.getpid()}.tmp")
    tmp.unlink(missing_ok=True)
    try:
        os.link(src, tmp)
    except OSError:
        shutil.copyfile(src, tmp)
    os.replace(tmp, dst)


def save_checkpoint(state: dict[str, Any], path: Path) -> None:
    """Write ``path`` atomically with a sha256 sidecar; the previous one becomes ``.prev``.

    The new checkpoint is complete on disk before anything is renamed, and ``path`` is never
    absent: the previous copy is kept as ``.prev`` beside it (a link), the sidecar is
    replaced, then the new file is renamed over ``path``. A failure at any point (a full disk)
    leaves ``path`` or ``.prev`` intact with its sidecar; between the last two renames the
    sidecar no longer matches ``path`` and :func:`load_checkpoint` uses ``.prev``, which
    holds the same bytes.
    """

    path = Path(path)
    buf = io.BytesIO()
    torch.save(state, buf)
    data = buf.getvalue()
    side = path.with_name(path.name + ".sha256")
    tmp = _write_temporary(path, data)
    try:
        if path.exists() and side.exists():
            _keep_copy(path, path.with_name(path.name + ".prev"))
            _keep_copy(side, path.with_name(path.name + ".prev.sha256"))
        atomic_write_text(side, hashlib.sha256(data).hexdigest() + "\n")
        os.replace(tmp, path)
    except OSError as exc:
        raise _write_error(path, exc) from None
    finally:
        tmp.unlink(missing_ok=True)


def has_checkpoint(path: Path) -> bool:
    """Whether :func:`load_checkpoint` has anything to try: ``path`` or its ``.prev`` (a kill
    while a new checkpoint is written leaves only the previous copy)."""
    path = Path(path)
    return path.exists() or path.with_name(path.name + ".prev").exists()


def load_checkpoint(path: Path) -> tuple[Any, list[str]]:
    """The newest intact checkpoint at ``path`` (else its ``.prev``), and warnings.

    A file whose sha256 does not match its sidecar is reported and skipped. Raises
    :class:`RunFolderError` when neither is intact.
    """
    state, warnings, _source = load_checkpoint_and_source(path)
    return state, warnings


def load_checkpoint_and_source(path: Path) -> tuple[Any, list[str], Path]:
    """:func:`load_checkpoint`, and the file it read (``path`` or its ``.prev``)."""

    path = Path(path)
    warnings: list[str] = []
    for candidate in (path, path.with_name(path.name + ".prev")):
        side = candidate.with_name(candidate.name + ".sha256")
        if not candidate.exists():
            continue
        data = candidate.read_bytes()
        expected = side.read_text().strip() if side.exists() else None
        if expected != hashlib.sha256(data).hexdigest():
            warnings.append(f"{candidate} is corrupt (checksum mismatch); skipped")
            continue
        try:  # weights_only: a checkpoint carrying code (any pickle) is refused, not run
            state = torch.load(io.BytesIO(data), weights_only=True)
        except Exception as exc:
            # torch's own message advises loading with weights_only=False: never pass that on
            found = re.search(r"Unsupported global: GLOBAL ([\w.]+)", str(exc))
            why = (
                f"it holds {found.group(1)[:100]}, which is not a tensor or a plain value"
                if found
                else "torch cannot read it as a file of tensors"
            )
            raise RunFolderError(
                f"is not a posetsearch checkpoint: {why}. posetsearch reads checkpoints as "
                "weights only, so a file that carries code is refused, never run",
                where=str(candidate),
            ) from None
        if not isinstance(state, dict):  # every checkpoint posetsearch writes is a dict
            raise RunFolderError(
                f"is not a posetsearch checkpoint: it holds a {type(state).__name__}, not the "
                "dict of a run's state",
                where=str(candidate),
            )
        if candidate != path:
            missing = "is missing" if not path.exists() else "is not intact"
            warnings.append(f"{path.name} {missing}; used its previous copy {candidate.name}")
        return state, warnings, candidate
    raise RunFolderError(
        "no intact checkpoint to resume from" + (f" ({'; '.join(warnings)})" if warnings else ""),
        where=str(path),
    )
