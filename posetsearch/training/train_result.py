"""What ``train`` returns and prints: the run folder, the structure trained and its summary."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from posetsearch.running.summaries import TrainSummary
from posetsearch.structure import Structure


@dataclass(frozen=True)
class TrainResult:
    out_dir: Path
    structure: Structure
    summary: TrainSummary

    def render(self) -> str:
        s = self.summary
        best = s.best_eval_return
        return "\n".join(
            [
                f"trained {s.structure.description} for {s.steps:,} steps "
                f"({s.episodes} episodes) in {s.wall_seconds:.0f} s "
                f"({s.steps_per_second:.0f} training steps/s)",
                f"  evaluation return: final {s.final_eval_return:.1f}, best "
                + (f"{best:.1f}" if best is not None else "n/a"),
                *([threads_line(s.threads)] if s.threads else []),
                f"  outputs in {self.out_dir}: curve.csv, summary.json, checkpoint.pt (last), "
                "best.pt (best evaluation)",
                f"  play it: posetsearch evaluate {self.out_dir} --checkpoint best",
            ]
        )


def threads_line(record: dict) -> str:
    """What a run's summary says of its torch threads, in one line."""
    chosen = record.get("chosen") or []
    if not record.get("auto"):
        return f"  torch threads: {record.get('cap')} (train.threads)"
    counts = " -> ".join(str(n) for _, n in chosen) or "?"
    return (
        f"  torch threads: {counts} (train.threads: null: at most {record.get('cap')}, fewer "
        "while other processes keep cores busy)"
    )
