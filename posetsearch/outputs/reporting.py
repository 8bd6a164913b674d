"""Reporting: figures people would rather look at than read (matplotlib, written atomically
as PNG).

:func:`save_figure` is the one way every command saves a figure."""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from posetsearch.running.runs import atomic_write_bytes  # noqa: E402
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
