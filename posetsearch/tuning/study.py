"""``posetsearch tune``: create or resume the study, run its workers, write the outputs."""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..errors import PosetsearchError, SpecError
from ..spec import (
    Spec,
    check_search_space,
)
from .outputs import TuneResult, write_outputs
from .reference import study_reference
from .storage import directions, open_storage
from .workers import run_on_ray, study_worker


def run_tune(
    spec: Spec,
    trials: int | None = None,
    workers: int = 1,
    storage: str | None = None,
    study: str | None = None,
    out: Path | None = None,
    quiet: bool = False,
    argv: Sequence[str] | None = None,
) -> TuneResult:
    """Create or resume the study, run ``workers`` local processes, write the outputs."""
    import optuna

    from ..planner import make_plan
    from ..runs import check_folder_kind, prepare_out_dir, write_run_header

    if spec.search is None:
        raise SpecError(
            "the spec has no search section; add one (see the README)", where=spec.where("search")
        )
    if workers < 1:
        raise PosetsearchError("must be at least 1", where="--workers")
    updates = {
        k: v
        for k, v in {"trials": trials, "storage": storage, "study": study}.items()
        if v is not None
    }
    spec = spec.model_copy(update={"search": spec.search.model_copy(update=updates)})
    search = spec.search
    check_search_space(spec)
    if not search.space:
        raise SpecError("nothing to search: the space is empty", where="search.space")
    plan = make_plan(spec, out_dir=out, command="tune")
    out_dir = prepare_out_dir(plan.out_dir)
    check_folder_kind(out_dir, "study")
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    name = search.study or str(spec.name)
    store, url = open_storage(search, out_dir)
    try:
        optuna.create_study(
            study_name=name, storage=store, directions=directions(search), load_if_exists=True
        )
    except ValueError as exc:
        raise PosetsearchError(f"cannot use study {name!r}: {exc}", where="--study") from None
    write_run_header(out_dir, spec, argv, kind="study", storage=url, study=name)
    reference = (
        study_reference(spec, plan, out_dir, store, name, quiet)
        if search.objective == "stability"
        else None
    )
    payloads = [
        {
            "spec": spec.model_dump(mode="json"),
            "out": str(out_dir),
            "url": url,
            "study": name,
            "reference": reference,
        }
        for _ in range(workers)
    ]
    if spec.executor == "ray":
        run_on_ray(spec, payloads, quiet)
        return write_outputs(spec, store, url, name, out_dir)
    ctx = mp.get_context("spawn")
    for p in payloads:  # each worker ends with this process (processes.die_with_parent)
        p["parent_pid"] = os.getpid()
    procs = [ctx.Process(target=study_worker, args=(p,)) for p in payloads]
    for proc in procs:
        proc.start()
    shown = ""
    try:
        while any(p.is_alive() for p in procs):
            time.sleep(1.0)
            if not quiet:
                shown = print_progress(store, name, search.trials, shown)
    except KeyboardInterrupt:
        for proc in procs:
            proc.terminate()
        for proc in procs:
            proc.join()
        fail_running(store, name, "interrupted (Ctrl-C)")
        raise
    for proc in procs:
        proc.join()
    return write_outputs(spec, store, url, name, out_dir)


def print_progress(store: Any, name: str, total: int, shown: str) -> str:
    """A line on stderr whenever the count of finished or running trials changes."""
    import sys

    import optuna
    from optuna.trial import TrialState

    s = optuna.load_study(study_name=name, storage=store)
    done = len(s.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.PRUNED)))
    running = len(s.get_trials(deepcopy=False, states=(TrialState.RUNNING,)))
    line = f"  trials finished {done}/{total}, running {running}"
    if line != shown:
        sys.stderr.write(line + "\n")
    return line


def fail_running(store: Any, name: str, reason: str) -> None:
    """Ctrl-C: the trials this process ran are failed, so the storage stays consistent."""
    import optuna
    from optuna.trial import TrialState

    s = optuna.load_study(study_name=name, storage=store)
    for t in s.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        store.set_trial_user_attr(t._trial_id, "fail_reason", reason)
        store.set_trial_state_values(t._trial_id, TrialState.FAIL)
