"""Which folder an inference may write or resume in, and how a resume may grow it: the
spec it started with decides, except for what stage 1 does not read (the clustering) and
the number of runs, which may rise."""

from __future__ import annotations

from pathlib import Path

from posetsearch.spec import Spec


def check_folder(spec: Spec, out_dir: Path, resume: bool) -> None:
    """Refuse a folder that holds another spec's inference (or one without --resume)."""
    from posetsearch.running.runs import check_resumable

    has_runs = (out_dir / "traces").exists()
    # stage 1 does not read the clustering (unless its stop rule re-infers), so a finished or
    # interrupted stage 1 can be clustered again with other cluster options
    free = {"reference_structures", "search", "train"}
    if spec.probe.stop != "settled":
        # which end of u_sigma goes on top is read only when the levels are ordered
        free |= {"cluster", "probe.sigma_orientation"}
    saved = check_resumable(
        spec,
        out_dir,
        resume,
        started=has_runs,
        what="inference",
        may_differ=frozenset(free),
        may_grow=frozenset({"probe.runs"}),
    )
    if saved is not None and saved.probe.runs < spec.probe.runs:
        _grow_runs(saved, spec.probe.runs, out_dir)


def _grow_runs(saved: Spec, runs: int, out_dir: Path) -> None:
    """A resume that asks for more runs keeps the finished ones: run ``i``'s seed depends
    only on the spec's seed and ``i`` (:func:`posetsearch.planning.planner.derive_seeds`), so
    they are the first runs of the larger inference. The folder's spec says how many it now
    holds, so that a later resume compares with that."""
    from posetsearch.running.runs import atomic_write_text
    from posetsearch.spec import spec_to_yaml

    grown = saved.model_copy(update={"probe": saved.probe.model_copy(update={"runs": runs})})
    atomic_write_text(out_dir / "spec.resolved.yaml", spec_to_yaml(grown))
