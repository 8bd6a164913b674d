"""Study records: the small outputs of an inference or a training run, copied into a folder
kept in version control and back, so a fresh clone re-clusters or resumes a study instead of
rerunning it.

An inference folder is re-clustered (``infer --resume``) from its structure file, resolved
spec, provenance and each run's ``series.csv``, ``summary.json`` and ``dead_units.csv``:
those are its record (kilobytes). Checkpoints, replay and figures are not (megabytes, or
remade). The runs' files are stage 1's measurements and are written once; the top-level
files are the latest assessment of them, replaced when an inference is clustered again. A
training run is read back from its ``summary.json`` and ``curve.csv``.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

INFERENCE_RECORD = (
    "structure.json",
    "spec.resolved.yaml",
    "provenance.json",
    "series_mean.csv",
    "traces/run_*/series.csv",
    "traces/run_*/summary.json",
    "traces/run_*/dead_units.csv",
)
TRAINING_RECORD = ("summary.json", "curve.csv")


def copy_missing(pairs: Iterable[tuple[Path, Path]], replace: bool = False) -> int:
    """Copy each ``(source, destination)`` whose destination is missing (every one, with
    ``replace``), through a temporary file renamed into place (an interrupted copy never
    leaves half a record); returns how many were copied."""
    copied = 0
    for src, dst in pairs:
        if src.is_file() and (replace or not dst.exists()):
            dst.parent.mkdir(parents=True, exist_ok=True)
            tmp = dst.with_name(dst.name + ".tmp")
            shutil.copyfile(src, tmp)
            tmp.replace(dst)
            copied += 1
    return copied


def inference_files(folder: Path) -> Iterator[Path]:
    """The files of ``folder`` (an inference folder or its record) that make its record,
    relative to it."""
    for pattern in INFERENCE_RECORD:
        for path in sorted(Path(folder).glob(pattern)):
            yield path.relative_to(folder)


def _settled(folder: Path, rel: Path) -> bool:
    """Whether a record file of ``folder`` will not change any more: a run's files once the
    run has finished (its ``summary.json`` is written), the resolved spec and the provenance
    at once (both are written when the inference starts, so a machine that resumes it from a
    partial record has them), the other top-level files once the inference has finished (its
    ``structure.json`` is written)."""
    if rel.parts[0] == "traces":
        return (folder / rel.parent / "summary.json").is_file()
    at_start = ("spec.resolved.yaml", "provenance.json")
    return rel.name in at_start or (folder / "structure.json").is_file()


def record_inference(folder: Path, records: Path, reassessed: bool = False) -> int:
    """Copy an inference folder's record into ``records``: the files not recorded yet, and,
    when ``reassessed`` (clustered again), its top-level files over the recorded ones. An
    unfinished inference records only what will not change (its spec, its finished runs):
    records are written once, so half a run's series must never become one."""
    folder, records = Path(folder), Path(records)
    files = [rel for rel in inference_files(folder) if _settled(folder, rel)]
    copied = copy_missing((folder / rel, records / rel) for rel in files)
    # the resolved spec changes only when a resume adds runs (probe.runs grows)
    spec, kept = folder / "spec.resolved.yaml", records / "spec.resolved.yaml"
    if spec.is_file() and kept.is_file() and spec.read_bytes() != kept.read_bytes():
        copied += copy_missing([(spec, kept)], replace=True)
    if reassessed:
        top = [rel for rel in files if len(rel.parts) == 1 and (records / rel).exists()]
        copied += copy_missing(((folder / rel, records / rel) for rel in top), replace=True)
    return copied


def restore_inference(records: Path, folder: Path) -> int:
    """Seed an inference folder from its record (a new machine, a fresh clone): ``infer
    --resume`` then clusters it again without a new stage 1."""
    return copy_missing((records / rel, folder / rel) for rel in inference_files(records))


def clustered_spec(folder: Path, sets: Sequence[str] = ()) -> Any:
    """The spec an inference folder's (or record's) structure was clustered under, with the
    overrides ``sets`` applied: after a re-clustering that is ``structure.json``'s
    ``provenance.resolved_spec``, while ``spec.resolved.yaml`` keeps stage 1's; a folder
    with no structure yet has only the latter."""
    from posetsearch.spec import load_spec
    from posetsearch.spec.loading import apply_override, validate_spec_data

    structure = Path(folder) / "structure.json"
    if not structure.exists():
        return load_spec(Path(folder) / "spec.resolved.yaml", list(sets))
    raw = json.loads(structure.read_text(encoding="utf-8"))["provenance"]["resolved_spec"]
    for override in sets:
        apply_override(raw, override)
    return validate_spec_data(raw, source=str(structure))
