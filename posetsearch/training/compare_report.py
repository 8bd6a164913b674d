"""``posetsearch compare``'s written outputs: ``report.md`` (the table under its stated
definitions, the paired differences, the structures, the runs), ``table.csv``,
``differences.csv`` and ``curves.png``."""

from __future__ import annotations

import csv
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from posetsearch.clustering.series import moving_mean
from posetsearch.outputs.reporting import plt, save_figure
from posetsearch.running.runs import atomic_write_csv, atomic_write_text
from posetsearch.running.summaries import TrainSummary
from posetsearch.spec import Spec
from posetsearch.training.scores import (
    DEFINITIONS,
    TABLE_COLUMNS,
    StructureScores,
    figure,
    steps_grid,
)


def _read_curve(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Training return against steps (the final evaluation's row, no episode, left out)."""
    with path.open(encoding="utf-8") as f:
        rows = [r for r in csv.DictReader(f) if r["return"] != ""]
    return (
        np.array([float(r["step"]) for r in rows]),
        np.array([float(r["return"]) for r in rows]),
    )


def plot_curves(
    labels: Sequence[str],
    run_dirs: dict[tuple[str, int], Path],
    summaries: dict[tuple[str, int], TrainSummary],
    steps: int,
    path: Path,
) -> None:

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    grid = np.linspace(0, steps, 100)
    for label in labels:
        keys = [k for k in run_dirs if k[0] == label]
        curves = []
        for key in keys:
            x, y = _read_curve(run_dirs[key] / "curve.csv")
            if len(x) == 0:
                continue
            smooth = moving_mean(y[None, :], 20)[0]
            curves.append(np.interp(grid, x, smooth, left=np.nan))
        if curves:
            c = np.array(curves)
            with warnings.catch_warnings():  # grid points before any seed's first episode
                warnings.simplefilter("ignore", RuntimeWarning)
                mean, std = np.nanmean(c, axis=0), np.nanstd(c, axis=0)
            line = ax1.plot(grid, mean, label=label)[0]
            ax1.fill_between(grid, mean - std, mean + std, alpha=0.2, color=line.get_color())
        steps_G, returns_SG = steps_grid([summaries[k] for k in keys])
        mean, std = returns_SG.mean(axis=0), returns_SG.std(axis=0)
        line = ax2.plot(steps_G, mean, "o-", ms=3, label=label)[0]
        ax2.fill_between(steps_G, mean - std, mean + std, alpha=0.2, color=line.get_color())
    ax1.set_title("training return (moving mean over 20 episodes)")
    ax2.set_title("evaluation return (greedy; seeds joined by straight lines)")
    for ax in (ax1, ax2):
        ax.set_xlabel("environment steps")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    ax1.set_ylabel("return, mean and std over seeds")
    save_figure(fig, path)


def difference_table(diffs: list[dict]) -> list[str]:
    """Markdown rows of :func:`posetsearch.training.comparison.differences` (empty: no rows)."""
    if not diffs:
        return []
    lines = [
        f"## Against {diffs[0]['reference']}, paired by seed",
        "",
        "Mean over seeds of (structure - reference) per seed, [95% bootstrap interval], and "
        "the two-sided sign-flip permutation p-value. *best eval*: each seed's best "
        "evaluation (periodic or final); *final eval* and *area under curve* as above. With n "
        "seeds the smallest p-value is 2 / 2^n (0.0625 with 5 seeds): a small study cannot "
        "be more sure than that.",
        "",
        "| structure | seeds | best eval | p | final eval | p | area under curve | p |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for d in diffs:
        cells = [
            f"{figure(d[f'{m}_diff'], d[f'{m}_low'], d[f'{m}_high'])} | {d[f'{m}_p']:.3f}"
            for m in ("best", "final", "auc")
        ]
        lines.append(f"| {d['structure']} | {d['seeds']} | " + " | ".join(cells) + " |")
    return [*lines, ""]


def write_report(
    out_dir: Path,
    spec: Spec,
    table: Sequence[StructureScores],
    diffs: list[dict],
    structures: dict,
    summaries: dict[tuple[str, int], TrainSummary],
    steps: int,
    seeds: list[int],
    argv: Sequence[str] | None,
) -> None:

    rows = [r.row() for r in table]
    atomic_write_csv(out_dir / "table.csv", list(rows[0]), [list(r.values()) for r in rows])
    if diffs:
        atomic_write_csv(
            out_dir / "differences.csv", list(diffs[0]), [list(r.values()) for r in diffs]
        )
    lines = [
        f"# posetsearch compare: {spec.name} ({spec.env.id})",
        "",
        f"{len(seeds)} seeds ({', '.join(map(str, seeds))}), {steps:,} steps per run, evaluation "
        f"every {spec.train.eval_every} episodes over {spec.train.eval_games} greedy games.",
        "",
        f"Command: `{' '.join(['posetsearch', *argv[1:]]) if argv else 'posetsearch compare'}`",
        "",
        "## Evaluation return (as the paper's Table 2)",
        "",
        DEFINITIONS,
        "",
        "| structure | " + " | ".join(TABLE_COLUMNS) + " | std over seeds at max | steps/s |",
        "|---|" + "---:|" * (len(TABLE_COLUMNS) + 2),
    ]
    for r in table:
        cells = [*r.cells(), f"{r.std_at_max:.1f}", f"{r.mean_steps_per_second:.0f}"]
        lines.append(f"| {r.structure} | " + " | ".join(cells) + " |")
    lines += ["", *difference_table(diffs)]
    lines += ["![learning curves](curves.png)", "", "## Structures", ""]
    for label, s in structures.items():
        lines.append(f"- **{label}**: {s.describe() if s is not None else 'DDPG (continuous)'}")
    lines += [
        "",
        "## Runs",
        "",
        "| structure | seed | steps | wall s | steps/s | best eval |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for (label, seed), s in sorted(summaries.items()):
        lines.append(
            f"| {label} | {seed} | {s.steps:,} | {s.wall_seconds:.0f} | "
            f"{s.steps_per_second:.0f} | {s.best_eval_return:.1f} |"
        )
    atomic_write_text(out_dir / "report.md", "\n".join(lines) + "\n")
