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

from posetsearch.errors import RunFolderError
from posetsearch.running.fingerprint import INFERENCE_SECTIONS, check_reusable, spec_fingerprint
from posetsearch.running.summaries import ProbeRunSummary
from posetsearch.spec import Spec, load_spec
from posetsearch.spec.loading import apply_override, validate_spec_data
from posetsearch.structure.file_io import read_structure_file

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


def copy_missing(
    pairs: Iterable[tuple[Path, Path]],
    replace: bool = False,
    roots: tuple[Path, Path] | None = None,
) -> int:
    """Copy each ``(source, destination)`` whose destination is missing (every one, with
    ``replace``), through a temporary file renamed into place (an interrupted copy never
    leaves half a record); returns how many were copied. A source or destination that is a
    symbolic link, or lies below one inside ``roots`` (the folders copied from and to), is
    refused: a link would put another file's contents into the records, or write outside
    them."""
    copied = 0
    for src, dst in pairs:
        for path, root in ((src, roots[0] if roots else None), (dst, roots[1] if roots else None)):
            if (link := _first_link(Path(path), root)) is not None:
                raise RunFolderError(
                    "is a symbolic link: records are copied file by file, never through a link",
                    where=str(link),
                )
        if src.is_file() and (replace or not dst.exists()):
            dst.parent.mkdir(parents=True, exist_ok=True)
            tmp = dst.with_name(dst.name + ".tmp")
            shutil.copyfile(src, tmp)
            tmp.replace(dst)
            copied += 1
    return copied


def _refuse_linked_record(record: Path) -> None:
    """A record folder that is a link would read another record's files as its own, or
    write them outside the records."""
    if record.is_symlink():
        raise RunFolderError(
            "is a symbolic link: a record is read and written where it is", where=str(record)
        )


def _first_link(path: Path, root: Path | None) -> Path | None:
    """The first symbolic link among ``path`` and its folders below ``root`` (``path``
    alone without one), or None."""
    chain = [path]
    if root is not None:
        try:
            rel = path.relative_to(root)
        except ValueError:
            raise RunFolderError(f"is not inside {root}", where=str(path)) from None
        chain = [root.joinpath(*rel.parts[: i + 1]) for i in range(len(rel.parts))]
    return next((p for p in chain if p.is_symlink()), None)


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
    _refuse_linked_record(records)
    files = [rel for rel in inference_files(folder) if _settled(folder, rel)]
    roots = (folder, records)
    copied = copy_missing(((folder / rel, records / rel) for rel in files), roots=roots)
    # the resolved spec changes only when a resume adds runs (probe.runs grows)
    spec, kept = folder / "spec.resolved.yaml", records / "spec.resolved.yaml"
    if spec.is_file() and kept.is_file() and spec.read_bytes() != kept.read_bytes():
        copied += copy_missing([(spec, kept)], replace=True, roots=roots)
    if reassessed:
        top = [rel for rel in files if len(rel.parts) == 1 and (records / rel).exists()]
        pairs = ((folder / rel, records / rel) for rel in top)
        copied += copy_missing(pairs, replace=True, roots=roots)
    return copied


def restore_inference(records: Path, folder: Path) -> int:
    """Seed an inference folder from its record (a new machine, a fresh clone): ``infer
    --resume`` then clusters it again without a new stage 1."""
    _refuse_linked_record(Path(records))
    pairs = ((records / rel, folder / rel) for rel in inference_files(records))
    return copy_missing(pairs, roots=(Path(records), Path(folder)))


def clustered_spec(folder: Path, sets: Sequence[str] = ()) -> Any:
    """The spec an inference folder's (or record's) structure was clustered under, with the
    overrides ``sets`` applied: after a re-clustering that is ``structure.json``'s
    ``provenance.resolved_spec``, while ``spec.resolved.yaml`` keeps stage 1's; a folder
    with no structure yet has only the latter."""

    structure = Path(folder) / "structure.json"
    if not structure.exists():
        return load_spec(Path(folder) / "spec.resolved.yaml", overrides=list(sets))
    raw = json.loads(structure.read_text(encoding="utf-8"))["provenance"]["resolved_spec"]
    for override in sets:
        apply_override(raw, override)
    return validate_spec_data(raw, source=str(structure))


def check_inference_reusable(
    spec: Spec, folder: Path, *, what: str, hint: str, any_seed: bool = False
) -> None:
    """Reuse a finished inference only when it is what ``spec`` would make: its seed and the
    spec sections that decide an inference equal (both read through today's model, so a
    setting added since counts at its default, the behaviour it was made with). A different
    step guard is no difference when the stop rule ended every run below both guards: the
    guard never acted, the runs are the ones either guard gives. ``any_seed``: the
    inference is adopted as a structure made elsewhere (a study's, from another seed's
    record)."""

    theirs = clustered_spec(folder).model_dump(mode="json")
    mine = spec.model_dump(mode="json")
    mine_fp = {"seed": mine["seed"], **spec_fingerprint(mine, INFERENCE_SECTIONS)}
    theirs_fp = {"seed": theirs.get("seed"), **spec_fingerprint(theirs, INFERENCE_SECTIONS)}
    if any_seed:
        theirs_fp["seed"] = mine_fp["seed"]
    guard = "probe.max_steps"
    if mine_fp.get(guard) != theirs_fp.get(guard):
        runs = [ProbeRunSummary.read(p) for p in sorted(folder.glob("traces/run_*/summary.json"))]
        lower = min(mine_fp[guard], theirs_fp[guard])
        if runs and all(not r.at_step_guard and r.steps < lower for r in runs):
            theirs_fp[guard] = mine_fp[guard]
    check_reusable(mine_fp, theirs_fp, what, where=str(folder), hint=hint)


def check_inference_record(
    folder: Path,
    *,
    env: str | None = None,
    seed: int | None = None,
    estimator: str | None = None,
) -> dict[str, Any]:
    """A finished inference's record (or folder) read as untrusted input: no symbolic links,
    a valid structure file made for ``env`` with ``seed`` and ``estimator`` (those its folder
    names), and every run it was clustered from present, with the summary its provenance
    lists. Returns the structure file's data; anything else raises an error naming the file
    and the field. A record that lacks a run is "incomplete"."""

    folder = Path(folder)
    if folder.is_symlink():
        raise RunFolderError("is a symbolic link: a record is read where it is", where=str(folder))
    for rel in inference_files(folder):
        if (link := _first_link(folder / rel, folder)) is not None:
            raise RunFolderError("is a symbolic link: a record is read where it is", str(link))
    path = folder / "structure.json"
    read_structure_file(path)  # the schema and the file's own checks
    data = json.loads(path.read_text(encoding="utf-8"))
    provenance = data.get("provenance") or {}
    resolved = provenance.get("resolved_spec") or {}
    found = {
        "env": data["env"]["id"],
        "seed": provenance.get("seed"),
        "estimator": (resolved.get("probe") or {}).get("estimator"),
    }
    for field, expected in (("env", env), ("seed", seed), ("estimator", estimator)):
        if expected is not None and found[field] != expected:
            raise RunFolderError(
                f"{field} is {found[field]!r}, its folder says {expected!r}", where=str(path)
            )
    runs = provenance.get("runs")
    stage1 = data.get("stage1") or {}
    if not isinstance(runs, list) or not runs or len(runs) != stage1.get("runs", len(runs)):
        raise RunFolderError(
            f"provenance.runs lists {len(runs) if isinstance(runs, list) else 'no'} run(s), "
            f"stage1.runs says {stage1.get('runs')}",
            where=str(path),
        )
    for i, listed in enumerate(runs):
        if not isinstance(listed, dict) or listed.get("run") != i:
            raise RunFolderError(f"provenance.runs[{i}] is not run {i}", where=str(path))
        summary = folder / "traces" / f"run_{i}" / "summary.json"
        for needed in (summary, summary.with_name("series.csv")):
            if not needed.is_file():
                raise RunFolderError(
                    f"incomplete: run {i} has no {needed.name} (the structure was clustered "
                    f"from {len(runs)} runs)",
                    where=str(needed.parent),
                )
        ran = ProbeRunSummary.read(summary)
        if (ran.run, ran.seed, ran.steps) != (i, listed.get("seed"), listed.get("steps")):
            raise RunFolderError(
                f"is not the run provenance.runs[{i}] lists (run, seed, steps "
                f"{(ran.run, ran.seed, ran.steps)} against "
                f"{(i, listed.get('seed'), listed.get('steps'))})",
                where=str(summary),
            )
    return data
