"""Study workers: processes (or Ray tasks) that optimise until the study has its trials."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import optuna
from optuna.trial import TrialState

from posetsearch.envs.mujoco_messages import quiet_worker_warnings
from posetsearch.errors import PosetsearchError
from posetsearch.running.executors import make_executor
from posetsearch.running.jobs import Job
from posetsearch.running.progress import ProgressReporter
from posetsearch.spec import Spec
from posetsearch.tuning.objective import NotFiniteObjective, SkippedTrial, objective
from posetsearch.tuning.storage import make_sampler, open_storage, process_id, sqlite_file


def study_worker(payload: dict[str, Any], progress: ProgressReporter | None = None) -> None:
    """Executor entry point (a local worker process or a Ray task): optimise until the study
    has its trials. ``progress`` is not used: the driver reads the count from the storage."""

    quiet_worker_warnings()
    optuna.logging.set_verbosity(optuna.logging.ERROR)  # reasons go to user_attrs instead
    spec = Spec.model_validate(payload["spec"])
    url = payload["url"]
    file = sqlite_file(url) if url.startswith("sqlite:") else None
    if file is not None and not file.exists():
        raise PosetsearchError(
            f"this machine cannot see the study's SQLite file ({url}): on a cluster give every "
            "machine one RDB storage (--storage postgresql://...)",
            where="--storage",
        )
    storage, _ = open_storage(spec.search, Path(payload["out"]), url)
    me = process_id(storage, payload["study"])
    study = optuna.load_study(
        study_name=payload["study"], storage=storage, sampler=make_sampler(spec, me)
    )
    ctx = {
        "spec": spec,
        "out": payload["out"],
        "reference": payload["reference"],
        "process": me,
        "driver": payload.get("driver", ""),
    }
    optimize_until_done(
        study,
        lambda t: objective(t, ctx),
        spec.search.trials,
        catch=(SkippedTrial, NotFiniteObjective, PosetsearchError),
    )


def optimize_until_done(
    study: optuna.Study, func: Callable[[Any], Any], n_trials: int, catch: tuple[type, ...]
) -> None:
    """Optimise until the study holds ``n_trials`` finished trials (over all its workers)."""
    # Optuna's GridSampler stops the study once every grid point has a finished trial, and
    # FAIL counts as finished: after a killed trial it stops before that point's retry (a
    # WAITING trial) has run, short of the total. Go on while such a retry is queued.
    while True:
        try:
            study.optimize(func, catch=catch, callbacks=[stop_when_done(n_trials)])
        except (ValueError, AssertionError) as exc:
            # this worker stalled past the heartbeat grace period (a loaded machine): another
            # worker failed its running trial and queued the retry, and Optuna refuses the
            # late result. The retry stands for it; go on with the study.
            if not _late_result_refused(exc):
                raise
            continue
        if not retry_pending(study, n_trials):
            break


def run_workers(
    spec: Spec, payloads: list[dict[str, Any]], poll: Callable[[], None] | None = None
) -> None:
    """The study's workers through the spec's executor: local processes (even one, so that
    the driver can watch the study and stop them on Ctrl-C) or Ray tasks (each asks for
    train.threads CPUs, 1 by default, and a GPU on CUDA). They share the study through its
    storage; ``poll`` runs in the driver while they work."""

    executor = make_executor(
        spec.executor,
        len(payloads),
        quiet=True,
        address=spec.ray_address,
        threads=spec.train.threads or 1,
        device=spec.device,
        where="--executor",
        processes=True,
    )
    jobs = [Job(f"worker {i}", study_worker, p) for i, p in enumerate(payloads)]
    executor.run(jobs, poll=poll)


def _late_result_refused(exc: BaseException | None) -> bool:
    """Whether ``exc`` (or what it was raised while handling: Optuna 5 asserts in a
    ``finally`` after the refusal) is Optuna refusing the result of a trial already failed."""
    while exc is not None:
        if isinstance(exc, ValueError) and "Cannot tell a FAIL trial" in str(exc):
            return True
        exc = exc.__context__
    return False


def retry_pending(study: optuna.Study, n_trials: int) -> bool:
    """True when the study is short of its total and a queued (WAITING) trial remains."""

    done = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.PRUNED))
    return len(done) < n_trials and bool(
        study.get_trials(deepcopy=False, states=(TrialState.WAITING,))
    )


def stop_when_done(n_trials: int):

    def callback(study: optuna.Study, trial: optuna.Trial) -> None:
        done = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.PRUNED))
        if len(done) >= n_trials:
            study.stop()

    return callback
