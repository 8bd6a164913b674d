"""Reporting: figures people would rather look at than read (matplotlib, written atomically
as PNG) and the written reports beside them (compare's ``report.md``).

:func:`save_figure` is the one way every command saves a figure."""

from __future__ import annotations

import csv
import io
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from posetsearch.running.runs import atomic_write_bytes  # noqa: E402
from posetsearch.running.summaries import TrainSummary  # noqa: E402
from posetsearch.spec import Spec  # noqa: E402
from posetsearch.structure import Structure  # noqa: E402


def save_figure(fig, path: Path) -> None:
    """Write ``fig`` to ``path`` as PNG (atomically) and close it."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def plot_uncertainty(
    mean_ML: np.ndarray,
    std_ML: np.ndarray,
    names: Sequence[str],
    estimator: str,
    path: Path,
    highest_on_top: bool = False,
    dead_units: Mapping[str, float] | None = None,
) -> None:
    """Per-module uncertainty over training progress: mean and spread over runs (Fig. 3);
    with ``dead_units``, beside it each module's fraction of hidden units never active in the
    runs' last episode (the part of u_sigma that is not diffusion)."""
    if dead_units:
        fig, (ax, side) = plt.subplots(1, 2, figsize=(9.5, 4), gridspec_kw={"width_ratios": [3, 1]})
    else:
        fig, ax = plt.subplots(figsize=(7, 4))
    x = np.linspace(0, 1, mean_ML.shape[1])
    for i, name in enumerate(names):
        line = ax.plot(x, mean_ML[i], label=name, lw=1.5)[0]
        ax.fill_between(
            x, mean_ML[i] - std_ML[i], mean_ML[i] + std_ML[i], alpha=0.2, color=line.get_color()
        )
    ax.set_xlabel("training progress (fraction of each run)")
    meaning = "higher = higher level, as the authors'" if highest_on_top else "higher = lower level"
    ax.set_ylabel(f"u_{estimator} ({meaning})")
    ax.set_title("module uncertainty, mean and std over runs")
    ax.legend(fontsize=7, ncol=2 if len(names) > 6 else 1)
    ax.grid(alpha=0.3)
    if dead_units:
        colors = [line.get_color() for line in ax.get_lines()]
        values = [dead_units.get(n, 0.0) for n in names]
        side.barh(range(len(names)), values, color=colors)
        side.set_yticks(range(len(names)), names, fontsize=7)
        side.invert_yaxis()
        side.set_xlim(0, max(0.05, max(values) * 1.15))
        side.set_xlabel("fraction never active")
        side.set_title("dead hidden units,\nlast episode", fontsize=9)
        side.grid(alpha=0.3, axis="x")
    save_figure(fig, path)


def plot_elbow(clustering, path: Path) -> None:
    """Inertia against the cluster count: the counts the rule could answer (shaded), its
    criterion (each count's knee score, on the right axis) and its choice."""
    inertias = clustering.inertias
    chosen = clustering.n_clusters
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    cs = np.arange(1, len(inertias) + 1)
    if clustering.candidates:
        lo, hi = min(clustering.candidates), max(clustering.candidates)
        ax.axvspan(lo - 0.4, hi + 0.4, color="0.92", zorder=0, label=f"candidates {lo}..{hi}")
    ax.plot(cs, inertias, "o-", label="inertia")
    ax.plot(
        [chosen],
        [inertias[chosen - 1]],
        "o",
        ms=12,
        mfc="none",
        mec="red",
        label=f"chosen c = {chosen}" + ("" if clustering.clear else " (no clear knee)"),
    )
    ax.set_xlabel("clusters c")
    ax.set_ylabel("inertia (mean squared DTW distance)")
    ax.set_xticks(cs)
    ax.grid(alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    if clustering.knee_scores:
        ax2 = ax.twinx()
        scores = clustering.knee_scores
        bars = ax2.bar(cs[: len(scores)], scores, width=0.3, alpha=0.35, color="tab:orange")
        ax2.axhline(0, color="tab:orange", lw=0.8)
        ax2.set_ylabel("knee score (distance below the chord)")
        handles.append(bars)
        labels.append("knee criterion (Kneedle)")
    ax.legend(handles, labels, fontsize=7)
    title = clustering.rule if len(clustering.rule) < 70 else clustering.rule[:67] + "..."
    ax.set_title(title, fontsize=8)
    save_figure(fig, path)


def plot_structure(structure: Structure, per_module: Mapping[str, float], path: Path) -> None:
    """Modules as boxes by level (top = most confident) with their edges (Fig. 4)."""
    levels = structure.levels
    width = max(len(level) for level in levels)
    fig, ax = plt.subplots(figsize=(max(4, 1.6 * width), 1.4 * len(levels) + 0.6))
    pos = {}
    for j, level in enumerate(levels):
        for i, name in enumerate(level):
            pos[name] = ((i + 0.5) * width / len(level), -j)
    for src, dst in structure.edges():
        (x0, y0), (x1, y1) = pos[src], pos[dst]
        ax.annotate(
            "",
            xy=(x1, y1 + 0.18),
            xytext=(x0, y0 - 0.18),
            arrowprops={"arrowstyle": "->", "alpha": 0.35},
        )
    for name, (x, y) in pos.items():
        label = f"{name}\n{per_module[name]:.3g}" if name in per_module else name
        ax.text(
            x,
            y,
            label,
            ha="center",
            va="center",
            fontsize=8,
            bbox={"boxstyle": "round", "fc": "#e8f0fe", "ec": "#3366cc"},
        )
    for j in range(len(levels)):
        ax.text(-0.3, -j, f"L{j}", ha="right", va="center", fontweight="bold")
    ax.set_xlim(-0.6, width + 0.1)
    ax.set_ylim(-len(levels) + 0.4, 0.6)
    ax.axis("off")
    ax.set_title("inferred structure (top: most confident)")
    save_figure(fig, path)


def plot_confidence(confidence, names: Sequence[str], path: Path) -> None:
    """Pairwise bootstrap support: cell (a, b) = fraction of resamples with a above b;
    the diagonal band shows how often a pair shares a level (in the labels)."""
    m = len(names)
    fig, ax = plt.subplots(figsize=(1.0 + 0.55 * m, 0.8 + 0.5 * m))
    img = ax.imshow(confidence.above_MM, vmin=0, vmax=1, cmap="viridis")
    for a in range(m):
        for b in range(m):
            if a != b and m <= 12:
                ax.text(
                    b,
                    a,
                    f"{confidence.above_MM[a, b]:.2f}\n={confidence.same_MM[a, b]:.2f}",
                    ha="center",
                    va="center",
                    fontsize=6,
                    color="w",
                )
    ax.set_xticks(range(m), names, rotation=60, ha="right", fontsize=7)
    ax.set_yticks(range(m), names, fontsize=7)
    ax.set_title(
        f"P(row above column), '=' same level; {confidence.resamples} resamples", fontsize=8
    )
    fig.colorbar(img, ax=ax, fraction=0.046)
    save_figure(fig, path)


def plot_settling(points, path: Path) -> None:
    """Agreement with the final structure when inferring from the first t episodes."""
    fig, ax = plt.subplots(figsize=(5, 3.2))
    ts = [p[0] for p in points]
    ax.plot(ts, [p[1] for p in points], "o-")
    ax.set_ylim(-0.05, 1.05)
    ax.set_xlabel("episodes per run used")
    ax.set_ylabel("agreement with final structure")
    ax.set_title("when did the order settle?")
    ax.grid(alpha=0.3)
    save_figure(fig, path)


# --- compare ---------------------------------------------------------------------------------


def _read_curve(path: Path) -> tuple[np.ndarray, np.ndarray]:
    with path.open(encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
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
    from posetsearch.clustering.cluster import moving_mean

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
        evals = [summaries[k].evaluations for k in keys]
        n = min(len(e) for e in evals)
        xs = np.mean([[p.step for p in e[:n]] for e in evals], axis=0)
        ys = np.array([[p.ret for p in e[:n]] for e in evals])
        line = ax2.plot(xs, ys.mean(axis=0), "o-", ms=3, label=label)[0]
        ax2.fill_between(
            xs, ys.mean(0) - ys.std(0), ys.mean(0) + ys.std(0), alpha=0.2, color=line.get_color()
        )
    ax1.set_title("training return (moving mean over 20 episodes)")
    ax2.set_title("evaluation return (greedy)")
    for ax in (ax1, ax2):
        ax.set_xlabel("environment steps")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    ax1.set_ylabel("return, mean and std over seeds")
    save_figure(fig, path)


def _ci(mean: float, low: float, high: float) -> str:
    return f"{mean:.1f} [{low:.1f}, {high:.1f}]"


def difference_table(diffs: list[dict]) -> list[str]:
    """Markdown rows of :func:`posetsearch.training.comparison.differences` (empty: no rows)."""
    if not diffs:
        return []
    lines = [
        f"## Against {diffs[0]['reference']}, paired by seed",
        "",
        "Mean over seeds of (structure - reference) per seed, [95% bootstrap interval], and "
        "the two-sided sign-flip permutation p-value. With n seeds the smallest p-value is "
        "2 / 2^n (0.0625 with 5 seeds): a small study cannot be more sure than that.",
        "",
        "| structure | seeds | best eval | p | final eval | p | area under curve | p |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for d in diffs:
        cells = [
            f"{_ci(d[f'{m}_diff'], d[f'{m}_low'], d[f'{m}_high'])} | {d[f'{m}_p']:.3f}"
            for m in ("best", "final", "auc")
        ]
        lines.append(f"| {d['structure']} | {d['seeds']} | " + " | ".join(cells) + " |")
    return [*lines, ""]


def write_report(
    out_dir: Path,
    spec: Spec,
    table: list[dict],
    diffs: list[dict],
    structures: dict,
    summaries: dict[tuple[str, int], TrainSummary],
    steps: int,
    seeds: list[int],
    argv: Sequence[str] | None,
) -> None:
    from posetsearch.running.runs import atomic_write_csv, atomic_write_text

    atomic_write_csv(out_dir / "table.csv", list(table[0]), [list(r.values()) for r in table])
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
        "## Maximum mean evaluation return (as the paper's Table 2)",
        "",
        "Each figure with its 95% bootstrap interval over seeds. *max mean*: the maximum over "
        "evaluation points of the mean over seeds (the paper's figure); *final*: the last "
        "evaluation; *area*: the mean evaluation return over the run (area under the curve "
        "divided by its steps).",
        "",
        "| structure | max mean eval return | std over seeds | final mean eval | area under "
        "curve | steps/s |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for r in table:
        lines.append(
            f"| {r['structure']} | "
            f"{_ci(r['max_mean_eval_return'], r['max_mean_low'], r['max_mean_high'])} | "
            f"{r['std_at_max']:.1f} | "
            f"{_ci(r['final_mean_eval_return'], r['final_low'], r['final_high'])} | "
            f"{_ci(r['auc_mean'], r['auc_low'], r['auc_high'])} | "
            f"{r['mean_steps_per_second']:.0f} |"
        )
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
