"""How many steps stage-1 runs need to reach S: each run's series replayed through its stop rule.

    python benchmarks/steps_to_s.py runs/walker/infer benchmarks/results/figure8/walker/infer
    python benchmarks/steps_to_s.py FOLDER [FOLDER ...] --out steps_to_s.md

Algorithm 1 stops a run when the mean return of its last ``probe.score_window`` episodes
reaches S = IS + (k - 1)|IS|, IS being that mean at the end of the warm-up; a run that has not
reached S by ``probe.max_steps`` ends at the guard. To set a spec's guard from evidence one
needs the step at which runs reach S, and, for runs stopped at the guard, how far they got.
Each run's ``series.csv`` (episode, step, return) is fed, episode by episode, through
posetsearch's own ``ScoreStopRule`` built from the folder's resolved spec (it never stops,
only measures), so the figures are the rule's, not a re-implementation. Per run: IS, S, the
episode and step at which S was reached (or the last step), the best score after the
warm-up, and that score's progress from IS to S (1.0 = reached). Reads files only: any
inference folder, a run still going, or a record in ``benchmarks/results/``.
"""

from __future__ import annotations

import argparse
import csv
import statistics
import sys
from pathlib import Path
from types import SimpleNamespace

import yaml

from posetsearch.probing.probes import ScoreStopRule


def replay(series: Path, warmup: int, k: float, window: int) -> dict:
    """One run's series through the score rule: where it reached S, or how far it got."""
    rule = ScoreStopRule(warmup, k, window)
    rule.stops = False
    reached_at = None
    best = None
    last_step = 0
    with series.open(encoding="utf-8", newline="") as fh:
        for row in csv.DictReader(fh):
            episode, last_step = int(row["episode"]), int(row["step"])
            rule.on_episode_end(None, SimpleNamespace(ret=float(row["return"]), episode=episode))
            if rule.target is not None and episode > warmup:
                best = rule.score if best is None else max(best, rule.score)
            if rule.reached and reached_at is None:
                reached_at = (episode, last_step)
    progress = None
    if rule.target is not None and best is not None and rule.target != rule.initial_score:
        progress = (best - rule.initial_score) / (rule.target - rule.initial_score)
    return {
        "IS": rule.initial_score,
        "S": rule.target,
        "reached_at": reached_at,
        "last_step": last_step,
        "best": best,
        "progress": progress,
    }


def report(folder: Path) -> tuple[list[str], list[int]]:
    spec = yaml.safe_load((folder / "spec.resolved.yaml").read_text(encoding="utf-8"))
    probe = spec["probe"]
    if probe.get("stop", "score") != "score":
        raise SystemExit(f"{folder}: probe.stop is {probe['stop']!r}, not the score rule")
    warmup, k, window = int(probe["warmup_episodes"]), float(probe["k"]), int(probe["score_window"])
    lines = [
        f"### {folder}",
        "",
        f"{spec['env']['id']}, seed {spec.get('seed')}, u_{probe.get('estimator', 'q')}; "
        f"warm-up {warmup} episodes, k {k:g}, window {window}, guard "
        f"{int(probe['max_steps']):,} steps.",
        "",
        "| run | IS | S | reached S at | best score after warm-up | progress IS -> S |",
        "|---|---:|---:|---|---:|---:|",
    ]
    reached = []
    for run in sorted((folder / "traces").glob("run_*")):
        r = replay(run / "series.csv", warmup, k, window)
        if r["S"] is None:
            lines.append(
                f"| {run.name} | - | - | still in its warm-up at step {r['last_step']:,} | - | - |"
            )
            continue
        if r["reached_at"] is not None:
            episode, step = r["reached_at"]
            where = f"episode {episode:,}, step {step:,}"
            reached.append(step)
        else:
            where = f"not by step {r['last_step']:,}"
        lines.append(
            f"| {run.name} | {r['IS']:.1f} | {r['S']:.1f} | {where} | {r['best']:.1f} | "
            f"{r['progress']:.2f} |"
        )
    lines.append("")
    return lines, reached


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", type=Path, help="inference folders or records")
    parser.add_argument("--out", type=Path, default=None, help="also write the tables here")
    args = parser.parse_args(argv)
    for folder in args.folders:
        if not (folder / "spec.resolved.yaml").is_file() or not (folder / "traces").is_dir():
            parser.error(f"{folder}: no spec.resolved.yaml and traces/ (not an inference folder)")
    lines: list[str] = []
    steps: list[int] = []
    for folder in args.folders:
        part, reached = report(folder)
        lines += part
        steps += reached
    runs = sum(len(list((f / "traces").glob("run_*"))) for f in args.folders)
    summary = f"{len(steps)} of {runs} runs reached S"
    if steps:
        summary += f"; steps to S: median {statistics.median(steps):,.0f}, max {max(steps):,}"
    lines += [summary + ".", ""]
    text = "\n".join(lines)
    print(text)
    if args.out is not None:
        args.out.write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
