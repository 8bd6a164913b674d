"""``posetsearch tune``: create or resume the study, run its workers, write the outputs."""

from __future__ import annotations

import secrets
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

import optuna
from optuna.storages import BaseStorage
from optuna.trial import TrialState

from posetsearch.errors import PosetsearchError, SpecError
from posetsearch.planning.planner import make_plan
from posetsearch.running.executors import executor_kind
from posetsearch.running.provenance import write_run_header
from posetsearch.running.runs import check_folder_kind, prepare_out_dir
from posetsearch.spec import SearchSpec, Spec, check_search_space
from posetsearch.tuning.objective import fail_silent_trials
from posetsearch.tuning.outputs import TuneResult, write_outputs
from posetsearch.tuning.reference import study_reference
from posetsearch.tuning.storage import directions, open_storage, storage_write_error
from posetsearch.tuning.workers import retry_pending, run_workers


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
    """Create or resume the study, run ``workers`` workers (local processes or Ray tasks),
    write the outputs."""

    spec = _with_search_options(spec, workers, trials, storage, study)
    search = spec.search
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
    except optuna.exceptions.StorageInternalError as exc:
        raise storage_write_error(exc) from None
    write_run_header(out_dir, spec, argv, kind="study", storage=url, study=name)
    reference = (
        study_reference(spec, plan, out_dir, store, name, quiet)
        if search.objective == "stability"
        else None
    )
    # this command's token on each trial its workers run: Ctrl-C fails those trials only,
    # not the ones other machines are running on the same storage
    driver = secrets.token_hex(8)
    payloads = [
        {
            "spec": spec.model_dump(mode="json"),
            "out": str(out_dir),
            "url": url,
            "study": name,
            "reference": reference,
            "driver": driver,
        }
        for _ in range(workers)
    ]
    if not quiet:
        kind = executor_kind(spec.executor)
        where = "in local processes" if kind.on_this_machine else kind.where(workers)
        sys.stderr.write(f"posetsearch tune: {workers} worker(s) {where}\n")
    shown = [""]

    def poll() -> None:
        if not quiet:
            shown[0] = print_progress(store, name, search.trials, shown[0])

    try:  # Ctrl-C reaches here from the executor's loop (executors.interrupt_as_flag)
        while True:
            run_workers(spec, payloads, poll)
            # this command's workers stop once the study has its trials, counting those still
            # running elsewhere: wait for those, so that best/ and the plots hold every trial
            if not wait_for_other_machines(store, name, search, quiet, poll):
                break
    except KeyboardInterrupt:
        fail_running(store, name, "interrupted (Ctrl-C)", driver)
        raise
    return write_outputs(spec, store, url, name, out_dir)


def _with_search_options(
    spec: Spec, workers: int, trials: int | None, storage: str | None, study: str | None
) -> Spec:
    """``spec`` with the command's --trials, --storage and --study in its search section,
    checked: a search section, a space that names spec fields, at least one worker."""
    if spec.search is None:
        raise SpecError(
            "the spec has no search section; add one (see docs/tuning.md)",
            where=spec.where("search"),
        )
    if workers < 1:
        raise PosetsearchError("must be at least 1", where="--workers")
    updates = {
        k: v
        for k, v in {"trials": trials, "storage": storage, "study": study}.items()
        if v is not None
    }
    spec = spec.model_copy(update={"search": spec.search.model_copy(update=updates)})
    check_search_space(spec)
    if not spec.search.space:
        raise SpecError("nothing to search: the space is empty", where="search.space")
    return spec


def wait_for_other_machines(
    store: BaseStorage,
    name: str,
    search: SearchSpec,
    quiet: bool,
    poll: Callable[[], None],
    pause: float = 0.5,
) -> bool:
    """Wait while trials run on other machines (or this machine's other commands); returns
    True when the study is then short of its total with a retry queued (one of them died:
    its heartbeat went stale and Optuna queued it again), for this command's workers to run.

    A machine that dies mid-trial stops heartbeating; ``fail_stale_trials`` fails its trial
    after the storage's grace period, so the wait ends."""

    study = optuna.load_study(study_name=name, storage=store)
    said = False
    while running := study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        if not quiet and not said:
            sys.stderr.write(
                f"  waiting for {len(running)} trial(s) running elsewhere on this study "
                f"(trial {', '.join(str(t.number) for t in running)})\n"
            )
            said = True
        time.sleep(pause)
        with warnings.catch_warnings():  # heartbeats are "experimental" in Optuna 5
            warnings.simplefilter("ignore")
            optuna.storages.fail_stale_trials(study)
        fail_silent_trials(study, 2 * search.heartbeat)
        poll()
    return retry_pending(study, search.trials)


def print_progress(store: BaseStorage, name: str, total: int, shown: str) -> str:
    """A line on stderr whenever the count of finished or running trials changes."""

    s = optuna.load_study(study_name=name, storage=store)
    done = len(s.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.PRUNED)))
    running = len(s.get_trials(deepcopy=False, states=(TrialState.RUNNING,)))
    line = f"  trials finished {done}/{total}, running {running}"
    if line != shown:
        sys.stderr.write(line + "\n")
    return line


def fail_running(store: BaseStorage, name: str, reason: str, driver: str) -> None:
    """Ctrl-C: the running trials of this command's workers (``driver`` token) are failed,
    so the storage stays consistent; other machines' trials are left running."""

    s = optuna.load_study(study_name=name, storage=store)
    for t in s.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        if t.user_attrs.get("driver") != driver:
            continue
        store.set_trial_user_attr(t._trial_id, "fail_reason", reason)
        store.set_trial_state_values(t._trial_id, TrialState.FAIL)
