"""What a study writes: trials.csv, best/, history and Pareto plots, the grid table."""

from __future__ import annotations

import csv
import shutil
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import optuna
from optuna.storages import BaseStorage
from optuna.trial import TrialState
from optuna.visualization import matplotlib as vis

from posetsearch.outputs.reporting import save_figure
from posetsearch.running.runs import atomic_write_csv, atomic_write_json, atomic_write_text
from posetsearch.spec import Spec
from posetsearch.tuning.storage import directions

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


def write_outputs(spec: Spec, store: BaseStorage, url: str, name: str, out_dir: Path) -> TuneResult:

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
                    for i in range(len(directions(spec.search)))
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
            if len(value_names) > 1:
                ax = vis.plot_pareto_front(study, target_names=value_names)
                save_figure(ax.figure, out_dir / "pareto.png")
                ax = vis.plot_optimization_history(
                    study, target=lambda t: t.values[0], target_name="agreement"
                )
            else:
                ax = vis.plot_optimization_history(study)
            save_figure(ax.figure, out_dir / "history.png")
    if spec.search.grid and spec.search.objective == "stability":
        grid_table(spec, complete, out_dir, atomic_write_csv, atomic_write_text)
    finished = len([t for t in trials if t.state in (TrialState.COMPLETE, TrialState.PRUNED)])
    return TuneResult(out_dir, name, url, finished, summary, spec.search.objective)


def grid_table(spec: Spec, complete: list, out_dir: Path, write_csv, write_text) -> None:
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
