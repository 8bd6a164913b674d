"""Run folders: atomic writes, the resolved spec and provenance beside every output."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import stat
import sys
import tempfile
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

from filelock import FileLock, Timeout

from posetsearch.errors import RunFolderError


def fresh_default_dir(path: Path) -> Path:
    """``path`` if unused, else ``path-2``, ``path-3``, ... (default folders never clash)."""
    path = Path(path)
    if not path.exists() or not any(path.iterdir()):
        return path
    n = 2
    while (candidate := path.with_name(f"{path.name}-{n}")).exists():
        n += 1
    return candidate


def prepare_out_dir(path: Path) -> Path:
    """Create the out folder (and parents); a clear error if that is impossible."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise RunFolderError("exists and is not a folder", where=f"--out {path}")
    try:
        path.mkdir(parents=True, exist_ok=True)
        # a fresh name, created exclusively: a planted link at a fixed name is never followed
        fd, probe = tempfile.mkstemp(dir=path, prefix=".write-test.")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise RunFolderError(f"cannot write there: {exc.strerror}", where=f"--out {path}") from None
    return path


def _umask() -> int:
    """The process's umask (reading it means setting it: set it straight back)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _write_temporary(path: Path, data: bytes) -> Path:
    """``data`` in a temporary file beside ``path`` (flushed and fsynced): complete before
    anything is renamed. A failure removes it and says nothing earlier is lost."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_umask())  # mkstemp makes 0600; outputs get the usual mode
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise _write_error(path, exc) from None
    return Path(tmp)


def _write_error(path: Path, exc: OSError) -> RunFolderError:
    return RunFolderError(
        f"cannot write {path.name}: {exc.strerror}. Nothing written before is lost (files "
        "are replaced only once complete; a checkpoint keeps its previous copy): free space "
        "and run the command again, with --resume where it has one",
        where=str(path),
    )


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write to a temporary file in the same folder, flush, fsync, then rename over ``path``."""
    tmp = _write_temporary(Path(path), data)
    try:
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise _write_error(Path(path), exc) from None


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def _finite(data: Any) -> Any:
    if isinstance(data, float) and not math.isfinite(data):
        return None
    if isinstance(data, dict):
        return {k: _finite(v) for k, v in data.items()}
    if isinstance(data, list | tuple):
        return [_finite(v) for v in data]
    return data


def standard_json(data: Any, indent: int | None = 2) -> str:
    """JSON as the standard has it: NaN and infinities (which Python's json writes as
    ``NaN``/``Infinity``, and other readers refuse) become null."""
    return json.dumps(_finite(data), indent=indent, sort_keys=False, allow_nan=False)


def atomic_write_json(path: Path, data: Any) -> None:
    atomic_write_text(path, standard_json(data) + "\n")


def atomic_write_csv(path: Path, header: Sequence[str], rows: Iterable[Sequence[Any]]) -> None:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)
    atomic_write_text(path, buf.getvalue())


def remove_temporaries(folder: Path) -> None:
    """Delete the temporaries an interrupted atomic write leaves (``.<name>.<random>.tmp``)
    anywhere in a run folder: called with the folder's lock held, so none is being written."""
    for tmp in Path(folder).rglob(".*.tmp"):
        if tmp.is_file() and not tmp.is_symlink():
            tmp.unlink(missing_ok=True)


# what an earlier build's folder holds, for folders whose provenance names no kind
_KIND_MARKS = {
    "inference": ("traces", "structure.json"),
    "training run": ("curve.csv", "summary.json", "resume.pt", "checkpoint.pt"),
    "comparison": ("report.md", "table.csv"),
    "study": ("study.db", "trials.csv"),
}


def folder_kind(folder: Path) -> str | None:
    """Which command's run ``folder`` holds (``provenance.json``'s ``kind``, else what its
    files show), or None when it holds none."""
    prov = Path(folder) / "provenance.json"
    if prov.is_file():
        with contextlib.suppress(OSError, ValueError):
            kind = json.loads(prov.read_text(encoding="utf-8")).get("kind")
            if isinstance(kind, str):
                return kind
    for kind, marks in _KIND_MARKS.items():
        if any((Path(folder) / mark).exists() for mark in marks):
            return kind
    return None


def _a(noun: str) -> str:
    return ("an " if noun[0] in "aeiou" else "a ") + noun


def check_folder_kind(folder: Path, kind: str) -> None:
    """Refuse an out folder that holds another command's run, or files that are no run at
    all (``--out /``): writing there would replace or mix with what it holds."""
    found = folder_kind(folder)
    if found is not None and found != kind:
        raise RunFolderError(
            f"holds {_a(found)}, not {_a(kind)}; writing there would break it: choose another "
            "--out",
            where=f"--out {folder}",
        )
    if found is None:
        visible = sorted(p.name for p in Path(folder).iterdir() if not p.name.startswith("."))
        starts_from_its_inference = (
            kind == "comparison"
            and visible == ["infer"]
            and folder_kind(Path(folder) / "infer") == "inference"
        )
        if starts_from_its_inference:  # run (or restored) before the comparison
            return
        if visible and not (Path(folder) / "spec.resolved.yaml").exists():
            shown = ", ".join(visible[:5]) + (", ..." if len(visible) > 5 else "")
            raise RunFolderError(
                f"is not empty and holds no posetsearch run ({shown}); choose an empty or new "
                "folder",
                where=f"--out {folder}",
            )


@contextlib.contextmanager
def run_folder(path: Path, fresh: bool, kind: str) -> Iterator[Path]:
    """Create (``fresh``: a not-yet-used variant of) the run folder of a ``kind`` of run and
    hold its lock; refuse a folder holding something else; clean the temporaries of
    interrupted writes when it starts and when it ends."""
    folder = prepare_out_dir(fresh_default_dir(path) if fresh else path)
    check_folder_kind(folder, kind)  # before the lock: a folder that is no run gets no .lock
    with FolderLock(folder):
        remove_temporaries(folder)
        try:
            yield folder
        finally:
            remove_temporaries(folder)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class FolderLock:
    """An exclusive lock on a run folder: a second process on it is refused, clearly.

    The lock itself is :mod:`filelock`'s (fcntl on POSIX, msvcrt on Windows); beside it,
    ``.lock.pid`` names the holder so that a refusal can say who holds the folder.
    """

    def __init__(self, folder: Path) -> None:
        self.path = Path(folder) / ".lock"
        self.holder = Path(folder) / ".lock.pid"
        self._lock: FileLock | None = None

    def _holder_pid(self) -> str:
        """The pid in ``.lock.pid``, or "" when there is none to believe. The file is opened
        without blocking and read only if it is a regular file (a FIFO planted there would
        block an open or a read forever), and at most a few bytes of it (a pid has at most
        ten digits)."""

        try:
            fd = os.open(self.holder, os.O_RDONLY | os.O_NONBLOCK | os.O_NOFOLLOW)
        except OSError:
            return ""
        try:
            if not stat.S_ISREG(os.fstat(fd).st_mode):
                return ""
            text = os.read(fd, 32).decode("ascii", "replace").strip()
        except OSError:
            return ""
        finally:
            os.close(fd)
        return text if text.isdigit() and len(text) <= 10 and 0 < int(text) < 2**31 else ""

    def __enter__(self) -> FolderLock:

        where = str(self.path.parent)
        for link in (self.path, self.holder):
            if link.is_symlink():  # its target would be truncated or overwritten
                raise RunFolderError(
                    f"cannot take the folder's lock: {link.name} is a symbolic link; remove it",
                    where=where,
                )
        lock = FileLock(str(self.path), mode=0o644)
        try:
            lock.acquire(timeout=0)
        except Timeout:
            raise RunFolderError(
                f"another posetsearch process (pid {self._holder_pid() or '?'}) is using this "
                "folder; wait for it or choose another --out",
                where=where,
            ) from None
        except OSError as exc:
            raise RunFolderError(
                f"cannot take the folder's lock: {exc.strerror}", where=where
            ) from None
        before = self._holder_pid()
        if before.isdigit() and int(before) != os.getpid() and not _alive(int(before)):
            sys.stderr.write(
                f"posetsearch: took over the lock of {self.path.parent}: its holder (pid "
                f"{before}) is gone\n"
            )
        atomic_write_text(self.holder, str(os.getpid()))
        self._lock = lock
        return self

    def __exit__(self, *exc: object) -> None:
        if self._lock is not None:
            # a clean exit leaves no holder's pid behind
            self.holder.unlink(missing_ok=True)
            self._lock.release()
            self._lock = None
