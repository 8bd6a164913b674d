"""Which folder an inference may write or resume in, and how a resume may grow it: the
spec it started with decides, except for what stage 1 does not read (the clustering), the
number of runs, which may rise, and the step guard, which may rise while no run has ended
at it."""

from __future__ import annotations

from pathlib import Path

from posetsearch.errors import RunFolderError
from posetsearch.running.resume_check import check_resumable
from posetsearch.running.runs import atomic_write_text
from posetsearch.running.summaries import ProbeRunSummary
from posetsearch.spec import Spec, spec_to_yaml


def check_folder(spec: Spec, out_dir: Path, resume: bool) -> None:
    """Refuse a folder that holds another spec's inference (or one without --resume)."""

    has_runs = (out_dir / "traces").exists()
    # stage 1 does not read the clustering (unless its stop rule re-infers), so a finished or
    # interrupted stage 1 can be clustered again with other cluster options
    free = {"reference_structures", "search", "train"}
    rereads = spec.probe.stop in ("settled", "joint")  # stop rules that infer as they go
    if not rereads:
        # which end of u_sigma goes on top is read only when the levels are ordered
        free |= {"cluster", "probe.sigma_orientation"}
    # under joint the rounds decide how many runs there are (probe.max_runs); the step guard
    # may still rise
    grow = {"probe.max_steps"} if spec.probe.stop == "joint" else {"probe.runs", "probe.max_steps"}
    saved = check_resumable(
        spec,
        out_dir,
        resume,
        started=has_runs,
        what="inference",
        may_differ=frozenset(free),
        may_grow=frozenset(grow),
    )
    if saved is None:
        return
    if saved.probe.max_steps < spec.probe.max_steps:
        _check_no_run_at_the_guard(saved.probe.max_steps, out_dir)
    if (saved.probe.runs, saved.probe.max_steps) != (spec.probe.runs, spec.probe.max_steps):
        _grow(saved, spec, out_dir)


def _check_no_run_at_the_guard(guard: int, out_dir: Path) -> None:
    """The step guard only ends a run, so a run that ended by the stop rule (or is still
    going, below the guard) is the same run under a larger one; a run that ended at the
    guard is not, and would have to go on."""

    for path in sorted(out_dir.glob("traces/run_*/summary.json")):
        try:
            at_guard = ProbeRunSummary.read(path).at_step_guard
        except (OSError, ValueError):  # pydantic's ValidationError is a ValueError
            raise RunFolderError("is not a readable run summary", where=str(path)) from None
        if at_guard:
            raise RunFolderError(
                f"{path.parent.name} ended at the step guard probe.max_steps ({guard:,}); "
                "a larger guard would have run it on, so it cannot grow here: start a new --out",
                where=f"--resume {out_dir}",
            )


def _grow(saved: Spec, spec: Spec, out_dir: Path) -> None:
    """A resume that asks for more runs keeps the finished ones: run ``i``'s seed depends
    only on the spec's seed and ``i`` (:func:`posetsearch.planning.planner.derive_seeds`), so
    they are the first runs of the larger inference. The folder's spec says how many it now
    holds and its guard, so that a later resume compares with those."""

    probe = saved.probe.model_copy(
        update={"runs": spec.probe.runs, "max_steps": spec.probe.max_steps}
    )
    grown = saved.model_copy(update={"probe": probe})
    atomic_write_text(out_dir / "spec.resolved.yaml", spec_to_yaml(grown))
