"""What ``infer`` returns and prints: the structure, the file, the runs and the verdict."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from posetsearch.running.summaries import ProbeRunSummary
from posetsearch.structure import Structure, StructureFile


def _fmt(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.1f}"


@dataclass(frozen=True)
class InferResult:
    out_dir: Path
    structure: Structure
    file: StructureFile
    runs: list[ProbeRunSummary]
    wall_seconds: float
    cluster_seconds: float

    def files(self) -> list[str]:
        """The outputs this inference wrote, in the order a reader wants them."""
        names = [
            "structure.json",
            "uncertainty.png",
            "elbow.png",
            "structure.png",
            "confidence.png",
            "settling.png",
            "series_mean.csv",
        ]
        kept = [n for n in names if (Path(self.out_dir) / n).exists()]
        return kept + ["traces/"]

    def render(self) -> str:
        unc = self.file.uncertainty
        lines = [f"inferred structure ({len(self.structure.levels)} level(s), top first):"]
        for j, level in enumerate(self.structure.levels):
            vals = ", ".join(f"{n} ({unc.per_module[n]:.4g})" for n in level)
            lines.append(f"  L{j}: {vals}")
        for r in self.runs:
            flag = {
                "score": "reached S",
                "settled": "structure settled",
                "episodes": "ran its probe.episodes"
                + ("" if r.reached_target else " (S not reached)"),
                "joint": "ended with the others when their answer settled",
                "step_guard": "RAN TO THE STEP GUARD (probe.max_steps) before its stop rule",
            }[r.stopped_by]
            lines.append(
                f"  run {r.run} (seed {r.seed}): IS {_fmt(r.initial_score)}, "
                f"S {_fmt(r.target_score)}, {r.steps:,} steps, {r.episodes} episodes, "
                f"{r.wall_seconds:.0f} s, {flag}"
            )
        extra = self.file.model_dump(mode="json", exclude_none=True)
        clustering = extra.get("clustering", {})
        if self.file.stage1 is not None and self.file.stage1.warning:
            lines.append(f"  WARNING: {self.file.stage1.warning}")
        if self.file.stage1 is not None and self.file.stage1.ended:
            lines.append(
                f"  stage 1 ({self.file.stage1.steps or 0:,} steps in all): "
                f"{self.file.stage1.ended}"
            )
        lines += [
            f"  elbow: {clustering.get('rule', '')}",
            f"  confidence: {extra.get('confidence', {}).get('verdict', 'n/a')}",
            *_check_lines(extra.get("confidence", {})),
            "  settling (episodes per run: agreement with the final structure): "
            + ", ".join(
                f"{p['episodes']}: {p['agreement']:.2f}" for p in extra.get("settling", [])
            ),
            f"  wall time {self.wall_seconds:.0f} s (clustering {self.cluster_seconds:.1f} s)",
            f"  files in {self.out_dir}: " + ", ".join(self.files()),
        ]
        return "\n".join(lines)


def _check_lines(confidence: dict[str, Any]) -> list[str]:
    lines = [
        f"    [{'ok' if c['ok'] else 'FAILED'}] {c['name']}: {c['detail']}"
        for c in confidence.get("checks", [])
    ]
    subsets = confidence.get("subsets", [])
    if subsets:
        sizes = ", ".join(f"{s['size']} run(s) {s['exact']:.0%}" for s in subsets)
        need = confidence.get("runs_for_90")
        lines.append(
            f"    subsets of runs giving this structure: {sizes}; 90% reached with "
            + (f"{need} run(s)" if need else "no fewer than all the runs")
        )
    return lines
