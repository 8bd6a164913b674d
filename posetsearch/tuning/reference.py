"""The stability objective's reference, inferred once per study and stored in it."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import optuna
from optuna.storages import BaseStorage
from optuna.trial import TrialState

from posetsearch.inference.pipeline import run_inference
from posetsearch.planning.planner import Plan
from posetsearch.spec import Spec
from posetsearch.structure import load_structure
from posetsearch.tuning.space import apply, convert, most_expensive
from posetsearch.tuning.storage import claim

REFERENCE_ATTR = "reference_levels"


def study_reference(
    spec: Spec, plan: Plan, out_dir: Path, store: BaseStorage, name: str, quiet: bool = True
) -> list[list[str]]:
    """The reference levels, one per study: the spec's file; else the levels stored in the
    study; else the first process to claim it infers it at the most expensive setting and
    stores it, while the others wait for it and read it."""

    if spec.search.reference:
        return [list(lv) for lv in load_structure(spec.search.reference, plan.modules).levels]
    study = optuna.load_study(study_name=name, storage=store)
    if REFERENCE_ATTR in study.user_attrs:
        return study.user_attrs[REFERENCE_ATTR]
    number, my_claim = claim(store, name, "reference")
    helper = optuna.load_study(study_name=f"{name}:reference", storage=store)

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
            store.set_trial_state_values(my_claim, TrialState.COMPLETE, [0.0])
            return study.user_attrs[REFERENCE_ATTR]
        if not quiet and waited % 60 == 0:
            holder = earlier[0].user_attrs

            sys.stderr.write(
                f"  waiting for the study's reference, inferred by pid {holder.get('pid')} on "
                f"{holder.get('host')} (if that process is gone: --set search.reference=FILE)\n"
            )
        time.sleep(5.0)
        waited += 5.0
    try:
        levels = infer_reference(spec, out_dir)
    except BaseException:
        store.set_trial_state_values(my_claim, TrialState.FAIL)  # another process may take over
        raise
    study.set_user_attr(REFERENCE_ATTR, levels)
    store.set_trial_state_values(my_claim, TrialState.COMPLETE, [0.0])
    return levels


def infer_reference(spec: Spec, out_dir: Path) -> list[list[str]]:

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
