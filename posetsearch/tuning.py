"""``posetsearch tune``: Optuna studies around the inference.

Sample, then convert (as RL Zoo does): a trial's parameters become ``--set``-style overrides
of the spec, validated like the file, and stored on the trial (``user_attrs``) so that every
trial can be replayed with ``posetsearch infer SPEC --set ...``.

Storage. The default is a SQLite file (``study.db`` in the out folder) opened with a 60 s
lock timeout, with heartbeats: Optuna's journal file has no heartbeat in Optuna 5, so a killed
worker's trial would stay RUNNING forever; with SQLite it is failed after two silent
heartbeats and retried (``RetryHeartbeatStaleTrialCallback``); a trial killed before its
first heartbeat, which Optuna never fails, is failed and retried by
:func:`_fail_silent_trials`. Optuna's FAQ warns against SQLite under heavy parallel writes: a
few local workers writing once per trial (minutes apart) are far from that. For many
machines, give a PostgreSQL URL (the tested one; MySQL URLs pass through untested).

Exactly ``--trials`` trials finish: a trial runs only if fewer than that many trials with a
smaller number are finished or running; any other is recorded as FAIL with the user attribute
``skipped`` and is not counted.

Out folder (``--out``, default ``runs/<spec name>/tune``): ``study.db``, ``trials.csv``,
``best/`` (structure files: one per Pareto point for stability, the best for score),
``history.png``, ``pareto.png`` (stability), ``grid.md``/``grid.csv`` (grid + stability),
``reference/`` (the reference inference) and ``trials/trial_<n>/`` (each trial's runs).
"""

from __future__ import annotations

import csv
import math
import multiprocessing as mp
import os
import shutil
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .errors import PosetsearchError, SpecError
from .spec import (
    SearchSpec,
    Spec,
    apply_override,
    check_search_space,
    spec_path,
    validate_spec_data,
)

# trials need the structure, not the confidence report or the settling curve
QUIET_INFERENCE = {"cluster.bootstrap": 0, "cluster.settling": 0}


def sample(trial: Any, space: dict[str, Any]) -> dict[str, Any]:
    """Optuna suggestions for the space: lists are categorical, ranges int or float."""
    params = {}
    for name, domain in space.items():
        if isinstance(domain, list):
            params[name] = trial.suggest_categorical(name, domain)
        elif domain.is_int:
            params[name] = trial.suggest_int(
                name, int(domain.low), int(domain.high), log=domain.log
            )
        else:
            params[name] = trial.suggest_float(
                name, float(domain.low), float(domain.high), log=domain.log
            )
    return params


def convert(params: dict[str, Any]) -> list[str]:
    """Parameters -> ``--set`` overrides (replayable: ``posetsearch infer SPEC --set ...``)."""
    import json

    return [f"{spec_path(name)}={json.dumps(value)}" for name, value in params.items()]


def most_expensive(space: dict[str, Any]) -> dict[str, Any]:
    """The setting that costs the most stage-1 compute: the largest value of every parameter."""
    out = {}
    for name, domain in space.items():
        if isinstance(domain, list):
            numeric = [v for v in domain if isinstance(v, int | float)]
            out[name] = max(numeric) if len(numeric) == len(domain) else domain[-1]
        else:
            out[name] = domain.high
    return out


def apply(spec: Spec, overrides: Sequence[str], **fields: Any) -> Spec:
    raw = spec.model_dump(mode="json")
    for text in overrides:
        apply_override(raw, text)
    for key, value in fields.items():
        apply_override(raw, f"{key}={value}")
    return validate_spec_data(raw, source="trial overrides")


# --- storage ---------------------------------------------------------------------------------


def open_storage(search: SearchSpec, out_dir: Path, url: str | None = None):
    """The study's storage: an RDB URL (heartbeats and retries) or the default SQLite file."""

    url = url or search.storage or f"sqlite:///{(out_dir / 'study.db').resolve()}"
    if not url.startswith(("sqlite:", "postgresql", "mysql")):
        raise PosetsearchError(
            f"unsupported storage URL {url!r}: use sqlite:///PATH, postgresql://... or mysql://...",
            where="--storage",
        )
    engine = {"connect_args": {"timeout": 60}} if url.startswith("sqlite") else {}
    try:
        for attempt in range(5):
            try:
                return _rdb_storage(url, engine, search.heartbeat), url
            except Exception as exc:
                # two processes creating a new storage's tables at once: the loser sees the
                # winner's rows (an IntegrityError on alembic_version); its retry finds them
                if "IntegrityError" not in type(exc).__name__ or attempt == 4:
                    raise
                time.sleep(0.5 * (attempt + 1))
    except ImportError as exc:
        raise PosetsearchError(
            f"the driver for {url.split(':')[0]} is not installed ({exc}); for PostgreSQL: "
            "pip install 'posetsearch[postgres]' (psycopg)",
            where="--storage",
        ) from None
    except Exception as exc:
        raise PosetsearchError(
            f"cannot open the storage: {type(exc).__name__}: {exc}", where="--storage"
        ) from None


def _claim(store: Any, study_name: str, what: str) -> tuple[int, int]:
    """A numbered claim in the helper study ``<study>:<what>``: ``(number, trial_id)``. The
    storage numbers trials atomically, so two processes (on any machines) never get the
    same number; the claim records its host and pid."""
    import socket

    import optuna

    optuna.create_study(study_name=f"{study_name}:{what}", storage=store, load_if_exists=True)
    trial_id = store.create_new_trial(store.get_study_id_from_name(f"{study_name}:{what}"))
    store.set_trial_user_attr(trial_id, "host", socket.gethostname())
    store.set_trial_user_attr(trial_id, "pid", os.getpid())
    return store.get_trial_number_from_id(trial_id), trial_id


def process_id(store: Any, study_name: str) -> int:
    """This process's number in the study (0, 1, ...; unique over every machine)."""
    from optuna.trial import TrialState

    number, trial_id = _claim(store, study_name, "processes")
    store.set_trial_state_values(trial_id, TrialState.COMPLETE, [float(number)])
    return number


def _rdb_storage(url: str, engine: dict[str, Any], heartbeat: int) -> Any:
    import optuna

    with warnings.catch_warnings():  # heartbeats are "experimental" in Optuna 5
        warnings.simplefilter("ignore")
        retry = optuna.storages.RetryHeartbeatStaleTrialCallback(max_retry=3)
        return optuna.storages.RDBStorage(
            url,
            engine_kwargs=engine,
            heartbeat_interval=heartbeat,
            grace_period=2 * heartbeat,
            heartbeat_stale_trial_callback=retry,
        )


def _directions(search: SearchSpec) -> list[str]:
    return ["maximize", "minimize"] if search.objective == "stability" else ["maximize"]


def sampler_seed(spec: Spec, process: int) -> int:
    """The sampler seed of the study's ``process``-th process (numbered by the study, so
    unique over every machine): processes must not propose the same points."""
    return (spec.seed + 1000 * process) % 2**32


def _sampler(spec: Spec, process: int):
    import optuna

    seed = sampler_seed(spec, process)
    search = spec.search
    if search.grid:
        # every worker must shuffle the grid alike: GridSampler maps trial numbers to points
        return optuna.samplers.GridSampler(dict(search.space), seed=spec.seed)
    if search.objective == "stability":
        return optuna.samplers.NSGAIISampler(seed=seed)
    return optuna.samplers.TPESampler(seed=seed)


# --- objectives ------------------------------------------------------------------------------


class _Pruning:
    """Reports each evaluation to the trial; stops the run when the pruner says so."""

    def __init__(self, trial: Any) -> None:
        self.trial = trial

    def on_step(self, trainer: Any, info: Any) -> None:
        pass

    def on_episode_end(self, trainer: Any, info: Any) -> bool:
        import optuna

        if info.eval_return is not None:
            self.trial.report(info.eval_return, info.step)
            if self.trial.should_prune():
                raise optuna.TrialPruned(f"pruned at step {info.step}")
        return False


STARTED = "heartbeat_started"


def _mark_started(trial: Any) -> None:
    """Record a first heartbeat now, then say so on the trial.

    Optuna fails a silent trial only once it has a heartbeat, and its heartbeat thread records
    the first one a moment after the trial is created: a process killed in between leaves a
    trial RUNNING for ever (Optuna's tests pin this behaviour), and our trial-number admission
    would then never let the study finish. With this mark, a RUNNING trial without it that is
    older than the grace period is known dead: :func:`_fail_silent_trials` fails and retries it.
    """
    record = getattr(trial.storage, "record_heartbeat", None)
    if record is not None:
        record(trial._trial_id)
    trial.set_user_attr(STARTED, True)


def _fail_silent_trials(study: Any, grace_seconds: float) -> int:
    """Fail (and enqueue a retry of) RUNNING trials killed before their first heartbeat."""
    import datetime

    import optuna
    from optuna.trial import TrialState

    now = datetime.datetime.now()
    failed = 0
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        if STARTED in t.user_attrs or t.datetime_start is None:
            continue
        if (now - t.datetime_start).total_seconds() < grace_seconds:
            continue
        try:  # another worker may get there first: only the one that fails it retries it
            study._storage.set_trial_user_attr(
                t._trial_id, "fail_reason", "killed before its first heartbeat"
            )
            study._storage.set_trial_state_values(t._trial_id, TrialState.FAIL)
        except (optuna.exceptions.UpdateFinishedTrialError, RuntimeError):
            continue
        with warnings.catch_warnings():  # the retry callback is "experimental" in Optuna 5
            warnings.simplefilter("ignore")
            optuna.storages.RetryHeartbeatStaleTrialCallback(max_retry=3)(study, t)
        failed += 1
    return failed


def _admitted(trial: Any, n_trials: int) -> bool:
    from optuna.trial import TrialState

    earlier = trial.study.get_trials(
        deepcopy=False, states=(TrialState.COMPLETE, TrialState.PRUNED, TrialState.RUNNING)
    )
    return sum(t.number < trial.number for t in earlier) < n_trials


def objective(trial: Any, ctx: dict[str, Any]) -> Any:
    """One trial: sample, convert, infer (and train, for score)."""
    from .confidence import agreement
    from .inference import run_inference
    from .planner import derive_seeds

    spec: Spec = ctx["spec"]
    search = spec.search
    _mark_started(trial)
    _fail_silent_trials(trial.study, 2 * search.heartbeat)
    if not _admitted(trial, search.trials):
        trial.set_user_attr("skipped", "the study already has its trials")
        trial.study.stop()
        raise _Skip()
    params = sample(trial, search.space)
    overrides = convert(params)
    trial.set_user_attr("overrides", overrides)
    trial.set_user_attr("process", ctx.get("process", 0))
    trial.set_user_attr("sampler_seed", sampler_seed(spec, ctx.get("process", 0)))
    # a trial's runs stay in its worker's process: the worker is the unit the executor spreads
    base = apply(spec, overrides, executor="local", **QUIET_INFERENCE)
    trial_dir = Path(ctx["out"]) / "trials" / f"trial_{trial.number}"
    if trial_dir.exists():  # a retried trial starts clean
        shutil.rmtree(trial_dir)
    if search.objective == "stability":
        levels, agree, steps = [], [], []
        for r, seed in enumerate(derive_seeds(spec.seed, search.repeats)):
            res = run_inference(
                apply(base, [], seed=seed), out=trial_dir / f"repeat_{r}", workers=1, quiet=True
            )
            levels.append([list(lv) for lv in res.structure.levels])
            agree.append(agreement(res.structure.levels, ctx["reference"]))
            if r == 0:  # in the study, so that best/ is complete on any machine
                trial.set_user_attr("structure", res.file.model_dump(mode="json"))
            steps.append(sum(run["steps"] for run in res.runs))
        trial.set_user_attr("levels", levels)
        trial.set_user_attr("agreements", agree)
        values = (float(np.mean(agree)), float(np.mean(steps)))
    else:
        from .planner import make_plan
        from .training import train_run

        res = run_inference(base, out=trial_dir / "infer", workers=1, quiet=True)
        trial.set_user_attr("levels", [[list(lv) for lv in res.structure.levels]])
        trial.set_user_attr("structure", res.file.model_dump(mode="json"))
        train_dir = trial_dir / "train"
        train_dir.mkdir(parents=True, exist_ok=True)
        summary = train_run(
            base,
            make_plan(base).modules,
            res.structure,
            base.seed,
            search.train_steps,
            train_dir,
            callbacks=[_Pruning(trial)],
        )
        values = (float(summary["final_eval_return"]),)
    if not all(math.isfinite(v) for v in values):
        trial.set_user_attr("fail_reason", f"objective is not finite: {values}")
        raise _NotFinite(values)
    return values if len(values) > 1 else values[0]


class _Skip(Exception):
    """Raised for a trial beyond the study's total: recorded as FAIL (``skipped``)."""


class _NotFinite(Exception):
    """The objective was NaN or infinite: recorded as FAIL with the reason."""


def _worker(payload: dict[str, Any]) -> None:
    """One local worker process: optimise until the study has its trials."""
    import optuna

    from .processes import die_with_parent

    if payload.get("parent_pid"):
        die_with_parent(payload["parent_pid"])
    warnings.filterwarnings("ignore")
    optuna.logging.set_verbosity(optuna.logging.ERROR)  # reasons go to user_attrs instead
    spec = Spec.model_validate(payload["spec"])
    url = payload["url"]
    if url.startswith("sqlite:///") and not Path(url.removeprefix("sqlite:///")).exists():
        raise PosetsearchError(
            f"this machine cannot see the study's SQLite file ({url}): on a cluster give every "
            "machine one RDB storage (--storage postgresql://...)",
            where="--storage",
        )
    storage, _ = open_storage(spec.search, Path(payload["out"]), url)
    me = process_id(storage, payload["study"])
    study = optuna.load_study(
        study_name=payload["study"], storage=storage, sampler=_sampler(spec, me)
    )
    ctx = {
        "spec": spec,
        "out": payload["out"],
        "reference": payload["reference"],
        "process": me,
    }
    # Optuna's GridSampler stops the study once every grid point has a finished trial, and
    # FAIL counts as finished: after a killed trial it stops before that point's retry (a
    # WAITING trial) has run, short of the total. Go on while such a retry is queued.
    while True:
        study.optimize(
            lambda t: objective(t, ctx),
            catch=(_Skip, _NotFinite, PosetsearchError),
            callbacks=[_stop_when_done(spec.search.trials)],
        )
        if not _retry_pending(study, spec.search.trials):
            break


def tune_worker_job(payload: dict[str, Any], progress: Any = None) -> None:
    """Executor entry point: one study worker (``_worker``) as a Ray task."""
    payload = {k: v for k, v in payload.items() if k != "resume"}
    _worker(payload)


def _run_on_ray(spec: Spec, payloads: list[dict[str, Any]], quiet: bool) -> None:
    """``--workers`` study workers as Ray tasks (each asks for train.threads CPUs, 1 by
    default); they share the study through its storage."""
    import sys

    from .executors import Job, make_executor

    if not quiet:
        sys.stderr.write(f"posetsearch tune: {len(payloads)} worker(s) on Ray\n")
    executor = make_executor(
        "ray",
        len(payloads),
        quiet=True,
        address=spec.ray_address,
        threads=spec.train.threads or 1,
        device=spec.device,
        where="--executor",
    )
    executor.run([Job(f"worker {i}", tune_worker_job, p) for i, p in enumerate(payloads)])


def _retry_pending(study: Any, n_trials: int) -> bool:
    """True when the study is short of its total and a queued (WAITING) trial remains."""
    from optuna.trial import TrialState

    done = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.PRUNED))
    return len(done) < n_trials and bool(
        study.get_trials(deepcopy=False, states=(TrialState.WAITING,))
    )


def _stop_when_done(n_trials: int):
    from optuna.trial import TrialState

    def callback(study: Any, trial: Any) -> None:
        done = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.PRUNED))
        if len(done) >= n_trials:
            study.stop()

    return callback


# --- the command -----------------------------------------------------------------------------


@dataclass(frozen=True)
class TuneResult:
    out_dir: Path
    study: str
    storage: str
    finished: int
    best: list[dict[str, Any]]
    objective: str

    def render(self) -> str:
        lines = [f"study '{self.study}': {self.finished} trials finished ({self.storage})"]
        if self.objective == "stability":
            lines.append("  Pareto front (agreement with the reference, stage-1 steps):")
            for b in self.best:
                lines.append(
                    f"    trial {b['number']}: agreement {b['values'][0]:.2f}, "
                    f"{b['values'][1]:,.0f} steps  {' '.join(b['overrides'])}"
                )
        elif self.best:
            b = self.best[0]
            lines.append(
                f"  best: trial {b['number']}, eval return {b['values'][0]:.1f}  "
                f"{' '.join(b['overrides'])}"
            )
        lines.append(
            f"  files in {self.out_dir}: trials.csv, best/, history.png"
            + (", pareto.png" if self.objective == "stability" else "")
        )
        return "\n".join(lines)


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

    from .planner import make_plan
    from .runs import check_folder_kind, prepare_out_dir, write_run_header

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
            study_name=name, storage=store, directions=_directions(search), load_if_exists=True
        )
    except ValueError as exc:
        raise PosetsearchError(f"cannot use study {name!r}: {exc}", where="--study") from None
    write_run_header(out_dir, spec, argv, kind="study", storage=url, study=name)
    reference = (
        _reference(spec, plan, out_dir, store, name, quiet)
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
        _run_on_ray(spec, payloads, quiet)
        return _write_outputs(spec, store, url, name, out_dir)
    ctx = mp.get_context("spawn")
    for p in payloads:  # each worker ends with this process (processes.die_with_parent)
        p["parent_pid"] = os.getpid()
    procs = [ctx.Process(target=_worker, args=(p,)) for p in payloads]
    for proc in procs:
        proc.start()
    shown = ""
    try:
        while any(p.is_alive() for p in procs):
            time.sleep(1.0)
            if not quiet:
                shown = _progress(store, name, search.trials, shown)
    except KeyboardInterrupt:
        for proc in procs:
            proc.terminate()
        for proc in procs:
            proc.join()
        _fail_running(store, name, "interrupted (Ctrl-C)")
        raise
    for proc in procs:
        proc.join()
    return _write_outputs(spec, store, url, name, out_dir)


def _progress(store: Any, name: str, total: int, shown: str) -> str:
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


def _fail_running(store: Any, name: str, reason: str) -> None:
    """Ctrl-C: the trials this process ran are failed, so the storage stays consistent."""
    import optuna
    from optuna.trial import TrialState

    s = optuna.load_study(study_name=name, storage=store)
    for t in s.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        store.set_trial_user_attr(t._trial_id, "fail_reason", reason)
        store.set_trial_state_values(t._trial_id, TrialState.FAIL)


REFERENCE_ATTR = "reference_levels"


def _reference(
    spec: Spec, plan: Any, out_dir: Path, store: Any, name: str, quiet: bool = True
) -> list[list[str]]:
    """The reference levels, one per study: the spec's file; else the levels stored in the
    study; else the first process to claim it infers it at the most expensive setting and
    stores it, while the others wait for it and read it."""
    import optuna

    from .structure import load_structure

    if spec.search.reference:
        return [list(lv) for lv in load_structure(spec.search.reference, plan.modules).levels]
    study = optuna.load_study(study_name=name, storage=store)
    if REFERENCE_ATTR in study.user_attrs:
        return study.user_attrs[REFERENCE_ATTR]
    number, claim = _claim(store, name, "reference")
    helper = optuna.load_study(study_name=f"{name}:reference", storage=store)
    from optuna.trial import TrialState

    waited = 0.0
    while True:
        earlier = [
            t
            for t in helper.get_trials(deepcopy=False)
            if t.number < number and t.state in (TrialState.RUNNING, TrialState.COMPLETE)
        ]
        if not earlier:
            break  # this process computes it
        study = optuna.load_study(study_name=name, storage=store)
        if REFERENCE_ATTR in study.user_attrs:
            store.set_trial_state_values(claim, TrialState.COMPLETE, [0.0])
            return study.user_attrs[REFERENCE_ATTR]
        if not quiet and waited % 60 == 0:
            holder = earlier[0].user_attrs
            import sys

            sys.stderr.write(
                f"  waiting for the study's reference, inferred by pid {holder.get('pid')} on "
                f"{holder.get('host')} (if that process is gone: --set search.reference=FILE)\n"
            )
        time.sleep(5.0)
        waited += 5.0
    try:
        levels = _infer_reference(spec, out_dir)
    except BaseException:
        store.set_trial_state_values(claim, TrialState.FAIL)  # another process may take over
        raise
    study.set_user_attr(REFERENCE_ATTR, levels)
    store.set_trial_state_values(claim, TrialState.COMPLETE, [0.0])
    return levels


def _infer_reference(spec: Spec, out_dir: Path) -> list[list[str]]:
    from .inference import run_inference
    from .structure import load_structure

    ref_dir = out_dir / "reference"
    if (ref_dir / "structure.json").exists():
        return [list(lv) for lv in load_structure(ref_dir / "structure.json").levels]
    setting = convert(most_expensive(spec.search.space))
    resume = (ref_dir / "traces").exists()
    res = run_inference(
        apply(spec, setting, executor="local", **{"cluster.bootstrap": 0}),
        out=ref_dir,
        workers=1,
        quiet=True,
        resume=resume,
    )
    return [list(lv) for lv in res.structure.levels]


def _write_outputs(spec: Spec, store: Any, url: str, name: str, out_dir: Path) -> TuneResult:
    import optuna
    from optuna.trial import TrialState

    from .figures import _save
    from .runs import atomic_write_csv, atomic_write_text

    study = optuna.load_study(study_name=name, storage=store)
    trials = [t for t in study.get_trials() if "skipped" not in t.user_attrs]
    params = sorted({p for t in trials for p in t.params})
    rows = []
    for t in trials:
        values = t.values or []
        rows.append(
            [
                t.number,
                t.state.name,
                *[
                    values[i] if i < len(values) else ""
                    for i in range(len(_directions(spec.search)))
                ],
                *[t.params.get(p, "") for p in params],
                " ".join(t.user_attrs.get("overrides", [])),
                t.user_attrs.get("fail_reason", ""),
            ]
        )
    value_names = (
        ["agreement", "stage1_steps"] if spec.search.objective == "stability" else ["eval_return"]
    )
    atomic_write_csv(
        out_dir / "trials.csv",
        ["number", "state", *value_names, *params, "overrides", "fail_reason"],
        rows,
    )
    complete = [t for t in trials if t.state == TrialState.COMPLETE]
    best_dir = out_dir / "best"
    best_dir.mkdir(exist_ok=True)
    best = (
        study.best_trials
        if complete and len(value_names) > 1
        else ([study.best_trial] if complete else [])
    )
    from .runs import atomic_write_json

    for t in best:
        target = best_dir / f"trial_{t.number}.json"
        if "structure" in t.user_attrs:  # stored in the study by whichever machine ran it
            atomic_write_json(target, t.user_attrs["structure"])
            continue
        sub = "repeat_0" if spec.search.objective == "stability" else "infer"
        src = out_dir / "trials" / f"trial_{t.number}" / sub / "structure.json"
        if src.exists():  # a study written before structures were stored in it
            shutil.copyfile(src, target)
    summary = [
        {
            "number": t.number,
            "values": list(t.values),
            "overrides": t.user_attrs.get("overrides", []),
        }
        for t in best
    ]
    if complete:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            from optuna.visualization import matplotlib as vis

            if len(value_names) > 1:
                ax = vis.plot_pareto_front(study, target_names=value_names)
                _save(ax.figure, out_dir / "pareto.png")
                ax = vis.plot_optimization_history(
                    study, target=lambda t: t.values[0], target_name="agreement"
                )
            else:
                ax = vis.plot_optimization_history(study)
            _save(ax.figure, out_dir / "history.png")
    if spec.search.grid and spec.search.objective == "stability":
        _grid_table(spec, complete, out_dir, atomic_write_csv, atomic_write_text)
    finished = len([t for t in trials if t.state in (TrialState.COMPLETE, TrialState.PRUNED)])
    return TuneResult(out_dir, name, url, finished, summary, spec.search.objective)


def _grid_table(spec: Spec, complete: list, out_dir: Path, write_csv, write_text) -> None:
    """The paper's Tables 3-4: success = agreement 1.0 in at least 80% (4 of 5) of repeats."""
    keys = list(spec.search.space)
    rows = []
    for t in sorted(complete, key=lambda t: [t.params[k] for k in keys]):
        agree = t.user_attrs.get("agreements", [])
        hits = sum(a == 1.0 for a in agree)
        rows.append(
            [
                *[t.params[k] for k in keys],
                hits,
                len(agree),
                "yes" if agree and hits >= 0.8 * len(agree) else "no",
                t.values[1],
            ]
        )
    header = [*keys, "identical", "repeats", "success", "stage1_steps"]
    write_csv(out_dir / "grid.csv", header, rows)
    md = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    md += [
        "| "
        + " | ".join(f"{v:,.0f}" if isinstance(v, float) and v > 100 else str(v) for v in r)
        + " |"
        for r in rows
    ]
    write_text(out_dir / "grid.md", "\n".join(md) + "\n")


def read_trials_csv(path: Path) -> list[dict[str, str]]:
    with Path(path).open(encoding="utf-8") as f:
        return list(csv.DictReader(f))
