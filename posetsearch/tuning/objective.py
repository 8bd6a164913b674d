"""One trial: sample, convert, infer (and train, for score); heartbeats and exact totals."""

from __future__ import annotations

import datetime
import math
import shutil
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import optuna
from optuna.trial import TrialState

from posetsearch.agent.trainer import EpisodeInfo, StepInfo, Trainer
from posetsearch.inference.confidence import agreement
from posetsearch.inference.pipeline import run_inference
from posetsearch.planning.planner import derive_seeds, make_plan
from posetsearch.spec import Spec
from posetsearch.training.stage2 import train_run
from posetsearch.tuning.space import QUIET_INFERENCE, apply, convert, sample
from posetsearch.tuning.storage import sampler_seed

# --- objectives ------------------------------------------------------------------------------


class PruningCallback:
    """Reports each evaluation to the trial; stops the run when the pruner says so."""

    def __init__(self, trial: optuna.Trial) -> None:
        self.trial = trial

    def on_step(self, trainer: Trainer, info: StepInfo) -> None:
        pass

    def on_episode_end(self, trainer: Trainer, info: EpisodeInfo) -> bool:

        if info.eval_return is not None:
            self.trial.report(info.eval_return, info.step)
            if self.trial.should_prune():
                raise optuna.TrialPruned(f"pruned at step {info.step}")
        return False


STARTED = "heartbeat_started"


def mark_started(trial: optuna.Trial) -> None:
    """Record a first heartbeat now, then say so on the trial.

    Optuna fails a silent trial only once it has a heartbeat, and its heartbeat thread records
    the first one a moment after the trial is created: a process killed in between leaves a
    trial RUNNING for ever (Optuna's tests pin this behaviour), and our trial-number admission
    would then never let the study finish. With this mark, a RUNNING trial without it that is
    older than the grace period is known dead: :func:`fail_silent_trials` fails and retries it.
    """
    record = getattr(trial.storage, "record_heartbeat", None)
    if record is not None:
        record(trial._trial_id)
    trial.set_user_attr(STARTED, True)


def fail_silent_trials(study: optuna.Study, grace_seconds: float) -> int:
    """Fail (and enqueue a retry of) RUNNING trials killed before their first heartbeat."""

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


def admitted(trial: optuna.Trial, n_trials: int) -> bool:

    earlier = trial.study.get_trials(
        deepcopy=False, states=(TrialState.COMPLETE, TrialState.PRUNED, TrialState.RUNNING)
    )
    return sum(t.number < trial.number for t in earlier) < n_trials


def objective(trial: optuna.Trial, ctx: dict[str, Any]) -> Any:
    """One trial: sample, convert, infer (and train, for score)."""

    spec: Spec = ctx["spec"]
    search = spec.search
    mark_started(trial)
    trial.set_user_attr("driver", ctx.get("driver", ""))  # the command that runs it (Ctrl-C)
    fail_silent_trials(trial.study, 2 * search.heartbeat)
    if not admitted(trial, search.trials):
        trial.set_user_attr("skipped", "the study already has its trials")
        trial.study.stop()
        raise SkippedTrial()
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
            steps.append(sum(run.steps for run in res.runs))
        trial.set_user_attr("levels", levels)
        trial.set_user_attr("agreements", agree)
        values = (float(np.mean(agree)), float(np.mean(steps)))
    else:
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
            callbacks=[PruningCallback(trial)],
        )
        values = (float(summary.final_eval_return),)
    if not all(math.isfinite(v) for v in values):
        trial.set_user_attr("fail_reason", f"objective is not finite: {values}")
        raise NotFiniteObjective(values)
    return values if len(values) > 1 else values[0]


class SkippedTrial(Exception):
    """Raised for a trial beyond the study's total: recorded as FAIL (``skipped``)."""


class NotFiniteObjective(Exception):
    """The objective was NaN or infinite: recorded as FAIL with the reason."""
