"""A stage-1 run's files read back as untrusted input: they may come from a record, another
machine or a folder someone edited, so every value is checked and a bad one is named by
file, line and column instead of reaching the clustering."""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from posetsearch.errors import RunFolderError
from posetsearch.planning.planner import ProbeJob, StopRule
from posetsearch.running.summaries import ProbeRunSummary


def finished_run(job: ProbeJob, stop: StopRule, out_dir: Path) -> ProbeRunSummary | None:
    """The summary of ``job``'s run if it finished (None if not), checked against what this
    run would have been: its folder names its run, the plan its seed, and the step guard
    bounds its steps."""
    path = Path(out_dir) / "traces" / f"run_{job.run}" / "summary.json"
    if not path.exists() and not path.is_symlink():
        return None
    summary = ProbeRunSummary.read(path)
    problems = []
    if summary.run != job.run:
        problems.append(f"run is {summary.run}, its folder says {job.run}")
    if summary.seed != job.seed:
        problems.append(f"seed is {summary.seed}, the plan gives run {job.run} seed {job.seed}")
    if summary.steps > stop.max_steps:
        problems.append(
            f"steps is {summary.steps:,}, past the step guard probe.max_steps ({stop.max_steps:,})"
        )
    if problems:
        raise RunFolderError(
            f"is not what this inference's run {job.run} would have written: "
            + "; ".join(problems),
            where=str(path),
        )
    return summary


# Far beyond any uncertainty a run measures; the smoothing's running sums would overflow
# near 1e308, so a value this large can only be a damaged or planted record.
_LARGEST_VALUE = 1e100


def read_series(path: Path, names: Sequence[str]) -> np.ndarray:
    """A run's ``series.csv`` as (modules, episodes). Read as untrusted input (it may come
    from a record or a folder someone edited): every named column present, every row whole,
    every value a finite number, or an error that names the file, the line and the column."""
    path = Path(path)
    if path.is_symlink():
        raise RunFolderError(
            "is a symbolic link; a run's series is read, never followed", where=str(path)
        )
    try:
        with path.open(encoding="utf-8", newline="") as f:
            reader = csv.reader(f)
            header = next(reader, None)
            if not header:
                raise RunFolderError("is empty: no header line", where=str(path))
            missing = [n for n in names if n not in header]
            if missing:
                raise RunFolderError(
                    f"has no column {missing[0]!r}"
                    + (f" (nor {len(missing) - 1} more)" if len(missing) > 1 else ""),
                    where=str(path),
                )
            columns = [header.index(n) for n in names]
            rows = [
                _series_row(row, header, columns, path, line) for line, row in enumerate(reader, 2)
            ]
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        said = getattr(exc, "strerror", None) or str(exc)
        raise RunFolderError(f"cannot be read as a series ({said})", where=str(path)) from None
    return np.array(rows, dtype=np.float64).T.reshape(len(names), -1)


def _series_row(
    row: list[str], header: list[str], columns: list[int], path: Path, line: int
) -> list[float]:
    if len(row) != len(header):
        raise RunFolderError(
            f"line {line} has {len(row)} field(s) where the header has {len(header)} "
            "(a torn or edited row)",
            where=str(path),
        )
    values = []
    for c in columns:
        try:
            value = float(row[c])
        except ValueError:
            raise RunFolderError(
                f"line {line}, column {header[c]!r}: {row[c][:40]!r} is not a number",
                where=str(path),
            ) from None
        if not (math.isfinite(value) and abs(value) < _LARGEST_VALUE):
            raise RunFolderError(
                f"line {line}, column {header[c]!r}: {row[c][:40]} is not a finite value a run "
                "records",
                where=str(path),
            )
        values.append(value)
    return values
