"""A trial's parameters: sampled from the space, converted into spec overrides."""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

import optuna

from posetsearch.spec import Spec, apply_override, spec_path, validate_spec_data

# trials need the structure, not the confidence report or the settling curve
QUIET_INFERENCE = {"cluster.bootstrap": 0, "cluster.settling": 0}


def sample(trial: optuna.Trial, space: dict[str, Any]) -> dict[str, Any]:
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
