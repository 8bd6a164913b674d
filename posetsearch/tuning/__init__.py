"""``posetsearch tune``: Optuna studies around the inference.

Sample, then convert (as RL Zoo does): a trial's parameters become ``--set``-style overrides
of the spec, validated like the file, and stored on the trial (``user_attrs``) so that every
trial can be replayed with ``posetsearch infer SPEC --set ...``.

Storage. The default is a SQLite file (``study.db`` in the out folder) opened with a 60 s lock
timeout, with heartbeats: Optuna's journal file has no heartbeat in Optuna 5, so a killed worker's
trial would stay RUNNING forever; with SQLite it is failed after two silent heartbeats and retried
(``RetryHeartbeatStaleTrialCallback``); a trial killed before its first heartbeat, which Optuna
never fails, is failed and retried by :func:`posetsearch.tuning.objective.fail_silent_trials`.
Optuna's FAQ warns against SQLite under heavy parallel writes: a few local workers writing once per
trial (minutes apart) are far from that. For many machines, give a PostgreSQL URL (the tested one;
MySQL URLs pass through untested).

Exactly ``--trials`` trials finish: a trial runs only if fewer than that many trials with a
smaller number are finished or running; any other is recorded as FAIL with the user attribute
``skipped`` and is not counted.

Out folder (``--out``, default ``runs/<spec name>/tune``): ``study.db``, ``trials.csv``,
``best/`` (structure files: one per Pareto point for stability, the best for score),
``history.png``, ``pareto.png`` (stability), ``grid.md``/``grid.csv`` (grid + stability),
``reference/`` (the reference inference) and ``trials/trial_<n>/`` (each trial's runs).
"""

from posetsearch.tuning.outputs import TuneResult, read_trials_csv
from posetsearch.tuning.space import apply, convert, most_expensive, sample
from posetsearch.tuning.storage import (
    directions,
    make_sampler,
    open_storage,
    process_id,
    sampler_seed,
)
from posetsearch.tuning.study import run_tune

__all__ = [
    "TuneResult",
    "apply",
    "convert",
    "directions",
    "make_sampler",
    "most_expensive",
    "open_storage",
    "process_id",
    "read_trials_csv",
    "run_tune",
    "sample",
    "sampler_seed",
]
