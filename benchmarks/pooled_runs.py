"""How many stage-1 runs an inference needs: the recorded runs of several inferences of one
spec pooled, and random subsets of ``n`` of them clustered as one inference each.

    python benchmarks/pooled_runs.py benchmarks/results/table5/Walker2d-v5/q/seed_* \\
        --runs 3 5 6 9 --trials 30 --out benchmarks/results/pooled_runs_walker_q.md

The runs of one inference differ only in their seed (each derived from the spec's seed and
the run's index), so runs recorded under several seeds of the same spec are draws from one
population, and any ``n`` of them form an inference with ``probe.runs: n``. Each subset is
clustered by the same DTW k-means, elbow and separation rule that ``infer`` runs (the first
folder's ``cluster`` section and seed), from the series alone. For each ``n`` the table
says how often the top level is the paper's (alone, with at least one level below it), how
often the whole answer is the paper's, and how often the top level is the one that all the
pooled runs give together: the last is the question ``n`` answers (does a stage 1 of ``n``
runs find what more runs would). Subsets of a small pool overlap, so at ``n`` near the pool's
size the agreement with the pooled answer is too high; read the small ``n``. Reads the
records; trains no agent.
"""

from __future__ import annotations

import argparse
import csv
import random
import sys
from collections import Counter
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path


def pooled_runs(folders: Sequence[Path]) -> tuple[list[str], list[tuple[str, object]]]:
    """The module names and every recorded run's series, labelled ``<folder>/run_<i>``.
    Refuses folders whose specs differ in anything but the seed, ``probe.runs`` (and
    ``probe.max_steps`` where the stop rule ended every run): their runs are not one
    population."""
    from posetsearch.errors import PosetsearchError
    from posetsearch.probing.run_files import read_series
    from posetsearch.running.records import clustered_spec
    from posetsearch.running.summaries import ProbeRunSummary

    names: list[str] | None = None
    first, guards, cut = None, set(), False
    runs: list[tuple[str, object]] = []
    for folder in folders:
        paths = sorted((folder / "traces").glob("run_*/series.csv"))
        if not paths:
            raise PosetsearchError("holds no traces/run_*/series.csv", where=str(folder))
        spec = clustered_spec(folder).model_dump(mode="json")
        spec.pop("seed")
        # how many runs an inference made changes none of them (run i's seed is the spec's
        # seed and i): a grown inference pools with the ones it was grown beside
        spec["probe"].pop("runs")
        guards.add(spec["probe"].pop("max_steps"))
        cut = cut or any(
            ProbeRunSummary.read(s).at_step_guard
            for s in (folder / "traces").glob("run_*/summary.json")
        )
        if first is None:
            first = spec
        elif spec != first:
            changed = sorted(k for k in set(spec) | set(first) if spec.get(k) != first.get(k))
            raise PosetsearchError(
                f"its spec differs from {folders[0]}'s in {', '.join(changed)} (not the seed "
                "alone), so its runs cannot be pooled with them",
                where=str(folder),
            )
        # the guard shapes only the runs it ended: runs that their stop rule ended pool
        # across guards, runs cut at different guards do not
        if len(guards) > 1 and cut:
            raise PosetsearchError(
                f"its probe.max_steps differs from {folders[0]}'s and some of these runs "
                "ended at their guard, so they cannot be pooled",
                where=str(folder),
            )
        with paths[0].open(encoding="utf-8", newline="") as fh:
            mine = next(csv.reader(fh))[3:]  # episode, step, return, u per module
        names = names or mine
        runs += [(f"{folder}/{p.parent.name}", read_series(p, names)) for p in paths]
    assert names is not None
    return names, runs


def answer(series: Sequence[object], spec, names: Sequence[str]) -> list[list[str]]:
    """The levels (top first) one inference of these runs' series gives."""
    from posetsearch.clustering.cluster import infer_from_runs

    found = infer_from_runs(list(series), spec.cluster, spec.seed, spec.highest_u_on_top)[0]
    return [sorted(names[i] for i in level) for level in found.levels]


def study(
    folders: Sequence[Path], sizes: Sequence[int], trials: int, seed: int = 0
) -> tuple[dict, list[dict]]:
    """The pooled answer (every run together), then one row per subset size."""
    from posetsearch.errors import PosetsearchError
    from posetsearch.running.records import clustered_spec

    names, runs = pooled_runs(folders)
    spec = clustered_spec(folders[0])
    paper = spec.reference_structures.get(f"paper_{spec.probe.estimator}")
    paper = [sorted(level) for level in paper] if paper else None
    everything = answer([s for _, s in runs], spec, names)
    pooled = {"runs": len(runs), "levels": everything}
    rng = random.Random(seed)
    rows = []
    for n in sizes:
        if not 1 <= n <= len(runs):
            raise PosetsearchError(f"{n} is not 1 to {len(runs)}, the runs pooled", where="--runs")
        answers = []
        for _ in range(trials):
            pick = rng.sample(range(len(runs)), n)
            answers.append(answer([runs[i][1] for i in pick], spec, names))
        rows.append(
            {
                "n": n,
                "trials": trials,
                "paper_top": sum(
                    paper is not None and a[0] == paper[0] and len(a) > 1 for a in answers
                ),
                "paper": sum(a == paper for a in answers),
                "pooled_top": sum(a[0] == everything[0] for a in answers),
                "commonest": Counter(_text(a) for a in answers).most_common(3),
            }
        )
    return pooled, rows


def _text(levels: Sequence[Sequence[str]]) -> str:
    return " > ".join("{" + ", ".join(level) + "}" for level in levels)


def markdown(pooled: dict, rows: Sequence[dict], command: str) -> str:
    lines = [
        f"Made by `{command}` on {datetime.now(UTC):%Y-%m-%d} (clustering only, no stage 1).",
        "",
        f"All {pooled['runs']} runs together: {_text(pooled['levels'])}.",
        "",
        "| runs per inference | subsets | paper's top level alone | paper's answer "
        "| top level of all runs together | commonest answers |",
        "|---:|---:|---:|---:|---:|---|",
    ]
    for r in rows:
        common = "; ".join(f"{text} ({count})" for text, count in r["commonest"])
        lines.append(
            f"| {r['n']} | {r['trials']} | {r['paper_top']} | {r['paper']} | "
            f"{r['pooled_top']} | {common} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folders", nargs="+", type=Path, help="inference folders or records")
    parser.add_argument("--runs", type=int, nargs="+", default=[3], help="subset sizes n")
    parser.add_argument("--trials", type=int, default=30, help="random subsets per n")
    parser.add_argument("--seed", type=int, default=0, help="seed of the subset draws")
    parser.add_argument("--out", type=Path, help="also write the Markdown here")
    args = parser.parse_args(argv)
    from posetsearch.errors import PosetsearchError

    try:
        pooled, rows = study(args.folders, args.runs, args.trials, args.seed)
    except PosetsearchError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    from posetsearch.running.runs import atomic_write_text

    shown = " ".join(sys.argv[1:] if argv is None else argv)
    text = markdown(pooled, rows, f"python benchmarks/pooled_runs.py {shown}")
    if args.out:  # whole or not at all: a stopped run leaves the last table as it was
        atomic_write_text(args.out, text)
    sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
