"""How much an inferred structure owes to the clustering choices: recorded inferences
clustered again under other ``cluster`` settings, from their series alone.

    python benchmarks/clustering_variants.py benchmarks/results/table5/Walker2d-v5/q/seed_* \\
        --variant "cluster.episodes=[0.17,0.83]" --variant "cluster.smooth=20" \\
        --out benchmarks/results/clustering_variants_walker_q.md

Each folder (an ``infer`` output or its record) is clustered as it was recorded (the spec in
its ``structure.json``) and then once per ``--variant`` (spec overrides, several separated by
spaces), by the same DTW k-means, elbow and separation rule that ``infer`` runs, without the
bootstrap and settling checks (those assess a structure; they do not change it). Each line
says whether the paper's structure (the spec's ``reference_structures`` entry
``paper_<estimator>``) came out, and whether its top level did, alone; the last table counts
them per variant. A variant that moves the answer toward the paper's in most seeds is a
candidate default, to be measured on new stage-1 runs. Reads the records; trains no agent.
"""

from __future__ import annotations

import argparse
import csv
import sys
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path

RECORDED = "as recorded"


def _levels(names: Sequence[str], levels: Sequence[Sequence[int]]) -> list[list[str]]:
    return [[names[i] for i in level] for level in levels]


def variants_of(folder: Path, variants: Sequence[Sequence[str]]) -> list[dict]:
    """One row per variant (the recorded clustering first) for one inference folder."""
    from posetsearch.clustering.cluster import infer_from_runs
    from posetsearch.probing.run_files import read_series
    from posetsearch.running.records import clustered_spec

    runs = sorted((folder / "traces").glob("run_*/series.csv"))
    if not runs:
        raise SystemExit(f"{folder}: no traces/run_*/series.csv (an inference folder or record)")
    base = clustered_spec(folder)
    with runs[0].open(encoding="utf-8", newline="") as fh:
        names = next(csv.reader(fh))[3:]  # episode, step, return, u per module
    series = [read_series(path, names) for path in runs]  # each run read once
    paper = base.reference_structures.get(f"paper_{base.probe.estimator}")
    rows = []
    for sets in [(), *variants]:
        spec = clustered_spec(folder, sets) if sets else base
        found = infer_from_runs(series, spec.cluster, spec.seed, spec.highest_u_on_top)[0]
        levels = _levels(names, found.levels)
        rows.append(
            {
                "folder": str(folder),
                "seed": spec.seed,
                "variant": " ".join(sets) or RECORDED,
                "levels": levels,
                "paper": paper is not None and _same(levels, paper),
                "paper_top": paper is not None and sorted(levels[0]) == sorted(paper[0]),
            }
        )
    return rows


def _same(levels: Sequence[Sequence[str]], other: Sequence[Sequence[str]]) -> bool:
    return [sorted(lv) for lv in levels] == [sorted(lv) for lv in other]


def markdown(rows: Sequence[dict], command: str) -> str:
    """The per-folder lines and the count per variant."""
    from posetsearch.structure import from_levels

    lines = [
        f"Made by `{command}` on {datetime.now(UTC):%Y-%m-%d} (clustering only, no stage 1).",
        "",
        "| inference | seed | clustering | levels (top first) | paper answer | paper top |",
        "|---|---:|---|---|---|---|",
    ]
    yes = {True: "yes", False: "no"}
    for r in rows:
        levels = from_levels(r["levels"]).describe()
        lines.append(
            f"| {r['folder']} | {r['seed']} | {r['variant']} | {levels} | "
            f"{yes[r['paper']]} | {yes[r['paper_top']]} |"
        )
    lines += ["", "| clustering | paper answer | paper top |", "|---|---:|---:|"]
    for variant in dict.fromkeys(r["variant"] for r in rows):
        mine = [r for r in rows if r["variant"] == variant]
        exact, top = sum(r["paper"] for r in mine), sum(r["paper_top"] for r in mine)
        lines.append(f"| {variant} | {exact} of {len(mine)} | {top} of {len(mine)} |")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folders", nargs="+", type=Path, help="inference folders or records")
    parser.add_argument(
        "--variant",
        action="append",
        default=[],
        help='spec overrides to cluster under, e.g. "cluster.smooth=20" (repeatable; several '
        "overrides in one variant separated by spaces)",
    )
    parser.add_argument("--out", type=Path, help="also write the Markdown here")
    args = parser.parse_args(argv)
    from posetsearch.errors import PosetsearchError

    folders = [f for f in args.folders if (f / "traces").is_dir()]
    missing = sorted(set(args.folders) - set(folders))
    for folder in missing:
        print(f"skipped {folder}: no traces/ (not an inference folder)", file=sys.stderr)
    if not folders:
        print("error: none of the folders holds an inference", file=sys.stderr)
        return 2
    try:
        rows = [r for f in folders for r in variants_of(f, [v.split() for v in args.variant])]
    except PosetsearchError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    argv_text = " ".join(sys.argv[1:] if argv is None else argv)
    text = markdown(rows, f"python benchmarks/clustering_variants.py {argv_text}")
    print(text, end="")
    if args.out:
        args.out.write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
