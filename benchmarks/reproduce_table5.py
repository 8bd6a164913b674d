"""Reproduce the paper's Table 5: how often posetsearch infers the paper's structures.

Runs ``posetsearch infer`` on the paper specs for every env x estimator x seed (resumable:
a finished inference is read back, an interrupted one continues with ``--resume``), then
writes ``table5.csv`` (one row per inference) and ``table5.md`` (the rows and, per env x
estimator, the counts and the calibration of the "firm" verdicts) into ``--out``.

    python benchmarks/reproduce_table5.py                      # the whole plan: 4 envs, q and sigma
    python benchmarks/reproduce_table5.py --status             # what is recorded, what is left
    python benchmarks/reproduce_table5.py --envs Hopper-v5 --seeds 11 12 13
    python benchmarks/reproduce_table5.py --table-only         # rebuild the tables from --out

Every finished inference's record (its structure file, resolved spec, provenance and each
run's series and summary: kilobytes, ``posetsearch.running.records``) is copied into
``--record/<env>/<u>/seed_<s>/``, kept in version control, and restored from there before
each inference: a fresh clone or a new machine rebuilds the tables (``--table-only``) and
clusters the runs again (``--recluster``) without a new stage 1, and an inference the
records already hold is not rerun. A study with other settings (``--set``) takes its own
``--record`` folder (or ``--no-record``): a record's stage 1 is refused by ``infer --resume``
under settings that stage 1 depends on.

Seeds 11-15 are used nowhere else in the repository. Each inference runs its ``n`` stage-1
runs in ``--workers`` processes (the local executor); what each inference cost on this
project's machine is in its row of the table (``docs/reproducing.md``).
"""

from __future__ import annotations

import argparse
import collections
import csv
import io
import json
import sys
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SPECS = {
    "Hopper-v5": "hopper.yaml",
    "Walker2d-v5": "walker.yaml",
    "HalfCheetah-v5": "halfcheetah.yaml",
    "Humanoid-v5": "humanoid.yaml",
}
SEEDS = (11, 12, 13, 14, 15)
# The study's plan when --seeds is not given: five seeds a row, except Humanoid-v5, whose
# inferences cost several times a Walker2d one: three of u_q and one of u_sigma.
PLAN_SEEDS = {("Humanoid-v5", "q"): (11, 12, 13), ("Humanoid-v5", "sigma"): (11,)}
COLUMNS = [
    "env",
    "estimator",
    "seed",
    "levels",
    "level_count",
    "agree_paper",
    "agree_skeleton",
    "paper_exact",
    "paper_top",
    "runs_reached_S",
    "runs",
    "steps",
    "wall_seconds",  # stage 1's wall time (the runs on --workers processes)
    "firm",
    "failed_checks",
    "confirmed_by_other_seeds",
    "contradicted_by_other_seeds",
    "commit",  # the code that made the inference (short; "+dirty" when the tree differed)
]


def planned_seeds(env: str, estimator: str, seeds: Sequence[int] | None) -> Sequence[int]:
    """The seeds of one row: ``--seeds`` when given, else the study's plan."""
    if seeds is not None:
        return seeds
    return PLAN_SEEDS.get((env, estimator), SEEDS)


def recorded_runs(folder: Path) -> int:
    """How many runs the finished inference in ``folder`` (or its record) was clustered from."""
    from posetsearch.structure.file_io import read_structure_file

    stage1 = read_structure_file(folder / "structure.json").stage1  # refused by name if damaged
    return int(stage1.runs) if stage1 is not None and stage1.runs else 0


def state_of(out: Path, record: Path | None, runs: int, env: str, estimator: str, seed: int) -> str:
    """Where one planned inference stands: kept in the records, finished or interrupted in
    the study folder, or not begun; a record that fails its checks is "refused", with why.
    ``runs`` is the spec's ``probe.runs``: a finished inference of fewer runs resumes,
    keeping them."""
    from posetsearch.errors import PosetsearchError
    from posetsearch.running.records import check_inference_record

    if record is not None and (record / "spec.resolved.yaml").exists():
        finished = len(list(record.glob("traces/run_*/summary.json")))
        if not (record / "structure.json").exists():
            return f"partly recorded ({finished} finished run(s); resumes)"
        try:
            check_inference_record(record, env=env, seed=seed, estimator=estimator)
        except PosetsearchError as exc:
            return f"refused: {exc}"
        made = recorded_runs(record)
        if made >= runs:
            return "recorded"
        # a grown inference that was interrupted keeps its new finished runs beside the
        # smaller inference's structure file until it is clustered again
        more = f", {finished} finished" if finished > made else ""
        return f"recorded with {made} runs of {runs}{more} (resumes)"
    if (out / "structure.json").exists():
        return "finished (not recorded)"
    if (out / "traces").exists():
        return "interrupted (resumes)"
    return "to run"


def recorded_rows(record: Path) -> list[dict]:
    """A row for every inference kept under ``record`` (every env, estimator and seed), so
    that the record's table covers all of them whichever subset a command ran."""
    from posetsearch.running.records import check_inference_record
    from posetsearch.spec import load_spec

    rows = []
    for env, spec_name in SPECS.items():
        if not (record / env).is_dir():
            continue
        references = load_spec(ROOT / "specs" / spec_name).reference_structures
        for est in ("q", "sigma"):
            folders = (record / env / est).glob("seed_*/structure.json")
            for seed in sorted(int(f.parent.name.removeprefix("seed_")) for f in folders):
                folder = record / env / est / f"seed_{seed}"
                data = check_inference_record(folder, env=env, seed=seed, estimator=est)
                rows.append(row_of(env, est, seed, data, references, workers_of(folder)))
    calibrate(rows)
    return rows


def made_at(provenance: dict) -> str:
    """The commit an inference names (short, ``+dirty`` when its tree differed), or "" for
    one made before inferences recorded it."""
    source = provenance.get("source") or {}
    commit = str(source.get("commit") or "")[:7]
    return f"{commit}+dirty" if commit and source.get("dirty") else commit


def commits_line(rows: list[dict]) -> str:
    """Which code made the rows: each commit with its count, and the rows that name none."""
    named = collections.Counter(r["commit"] for r in rows if r.get("commit"))
    made = ", ".join(f"`{c}` ({n})" for c, n in sorted(named.items()))
    unnamed = [f"{r['env']} {r['estimator']} {r['seed']}" for r in rows if not r.get("commit")]
    line = f"Made at commit {made}." if made else ""
    if unnamed and not named:
        return f"No row names a commit: all {len(rows)} were made before inferences recorded it."
    if unnamed:
        line += (
            f" {len(unnamed)} row(s) name no commit (made before inferences recorded it): "
            + ", ".join(unnamed)
            + "."
        )
    return line.strip()


def describe(levels: Sequence[Sequence[str]]) -> str:
    """Levels as the CLI prints a structure: ``{a, b} > {c}``."""
    from posetsearch.structure import from_levels

    return from_levels(levels).describe()


def run_one(
    spec_path: Path,
    estimator: str,
    seed: int,
    out: Path,
    workers: int | None,
    sets: Sequence[str],
    quiet: bool,
    recluster: bool,
    record: Path | None = None,
    table_only: bool = False,
) -> dict:
    """One inference, or the one already in ``out`` (restored there from its record);
    returns its structure file, after recording it into ``record``. With ``recluster`` a
    finished inference is clustered and assessed again from its series (``infer --resume``
    on a finished stage 1 repeats only that part)."""
    from posetsearch.api import infer
    from posetsearch.errors import PosetsearchError
    from posetsearch.running.records import (
        check_inference_record,
        check_inference_reusable,
        record_inference,
    )
    from posetsearch.spec import load_spec

    done = out / "structure.json"
    spec = load_spec(spec_path, overrides=[f"probe.estimator={estimator}", f"seed={seed}", *sets])
    # a spec that asks for more runs than were clustered: infer --resume keeps those and
    # adds the rest (run i's seed depends only on the spec's seed and i)
    grow = not table_only and done.exists() and recorded_runs(out) < spec.probe.runs
    if recluster:  # clusters what is there: never trains a missing or added run
        check_inference_record(out, env=spec.env.id, seed=seed, estimator=estimator)
        if grow:
            raise PosetsearchError(
                f"asks for {spec.probe.runs} runs where {recorded_runs(out)} were clustered; "
                "--recluster never trains: leave it out to add the runs",
                where=f"--recluster {out}",
            )
    if done.exists() and not (recluster or grow or table_only):
        # reused only when it is what this command would make (seed, deciding settings)
        check_inference_reusable(
            spec,
            out,
            what=f"the finished {spec.env.id} u_{estimator} seed {seed} inference",
            hint="run it with the settings it was made with (--set), or record this study "
            "in another --record folder",
        )
    if recluster or grow or not done.exists():
        resume = (out / "traces").exists()
        infer(spec, out=out, workers=workers, quiet=quiet, argv=sys.argv, resume=resume)
    if record is not None:
        record_inference(out, record, reassessed=recluster or grow)
    return check_inference_record(out, env=spec.env.id, seed=seed, estimator=estimator)


def workers_of(folder: Path) -> int | None:
    """How many worker processes an inference's stage 1 ran on (its ``provenance.json``);
    None when unknown (a cluster, or no header)."""
    try:
        workers = json.loads((folder / "provenance.json").read_text(encoding="utf-8"))["workers"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return int(workers) if workers else None


def stage1_seconds(provenance: dict, workers: int | None) -> float:
    """Stage 1's wall time: what the inference counted, or, when its runs' own clocks say it
    took longer, their least possible time on its workers (an inference resumed by a version
    without ``stage1_clock.json`` counted only its last invocation)."""
    from posetsearch.running.stage_clock import least_stage_seconds

    counted = float(provenance.get("stage1_wall_seconds", provenance["wall_seconds"]))
    runs = [float(r["wall_seconds"]) for r in provenance.get("runs", [])]
    return max(counted, least_stage_seconds(runs, workers))


def row_of(
    env: str, estimator: str, seed: int, data: dict, references: dict, workers: int | None = None
) -> dict:
    """One inference's line of the table (``workers``: its stage 1's worker processes)."""
    from posetsearch.inference.confidence import agreement
    from posetsearch.structure.file_model import EARLIER_CHECK_NAMES

    levels = data["levels"]
    paper = references.get(f"paper_{estimator}")
    skeleton = references.get("skeleton")
    runs = data["provenance"]["runs"]
    confidence = data.get("confidence", {})
    failed = [
        EARLIER_CHECK_NAMES.get(c["name"], c["name"])
        for c in confidence.get("checks", [])
        if not c["ok"]
    ]
    return {
        "env": env,
        "estimator": estimator,
        "seed": seed,
        "levels": describe(levels),
        "level_count": len(levels),
        "agree_paper": round(agreement(levels, paper), 3) if paper else None,
        "agree_skeleton": round(agreement(levels, skeleton), 3) if skeleton else None,
        "paper_exact": paper is not None
        and [sorted(lv) for lv in levels] == [sorted(lv) for lv in paper],
        "paper_top": paper is not None and sorted(levels[0]) == sorted(paper[0]),
        "runs_reached_S": sum(bool(r.get("reached_target")) for r in runs),
        "runs": len(runs),
        "steps": sum(int(r["steps"]) for r in runs),
        "wall_seconds": round(stage1_seconds(data["provenance"], workers)),
        "firm": bool(confidence.get("firm", False)),
        "failed_checks": " ".join(failed),
        "confirmed_by_other_seeds": None,
        "contradicted_by_other_seeds": None,
        "commit": made_at(data["provenance"]),
    }


def calibrate(rows: list[dict]) -> None:
    """For each inference, what the other seeds (same env, estimator) say of its structure:
    the fraction that gave the same one (what a "firm" verdict promises at its strictest),
    and how many found an order of their own that differs from it. A one-level answer is
    the clustering's fallback when nothing separates the modules, not a claim that they
    are alike (``posetsearch.inference.confidence``), so it does not contradict an order;
    it is counted against the strict fraction all the same."""
    for row in rows:
        others = [
            r
            for r in rows
            if (r["env"], r["estimator"]) == (row["env"], row["estimator"])
            and r["seed"] != row["seed"]
        ]
        if others:
            same = sum(r["levels"] == row["levels"] for r in others)
            row["confirmed_by_other_seeds"] = round(same / len(others), 3)
            row["contradicted_by_other_seeds"] = sum(
                r["levels"] != row["levels"] and r["level_count"] > 1 for r in others
            )


def csv_text(rows: list[dict]) -> str:
    """The rows as ``table5.csv``."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=COLUMNS)
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


def markdown(rows: list[dict], machine: str, command: str, kept_in: Path | None = None) -> str:
    """The per-inference table and the per-row counts; ``kept_in``: the rows are every
    inference recorded there, and the command only the last one that wrote them."""
    out = io.StringIO()
    out.write("# Table 5, reproduced\n\n")
    made = f"`{command}` on {machine}, {datetime.now(UTC).strftime('%Y-%m-%d')}"
    if kept_in is None:
        out.write(f"{made}.\n\n")
    else:
        where = kept_in.resolve()
        shown = where.relative_to(ROOT) if where.is_relative_to(ROOT) else where
        out.write(
            f"Every inference recorded in `{shown}/`, as its record holds it (each row's "
            f"seed, steps and wall time are its own); last written by {made}.\n\n"
        )
    out.write(
        "| env | u | seed | levels (top first) | agree paper | paper answer | paper top "
        "| S reached | steps | wall s | verdict | other seeds agree | other orders |\n"
    )
    out.write("|---|---|---:|---|---:|:-:|:-:|:-:|---:|---:|---|---:|---:|\n")
    for r in rows:
        verdict = "firm" if r["firm"] else f"not firm ({r['failed_checks']})"
        confirmed = r["confirmed_by_other_seeds"]
        contradicted = r["contradicted_by_other_seeds"]
        out.write(
            f"| {r['env']} | {r['estimator']} | {r['seed']} | {r['levels']} | "
            f"{r['agree_paper']} | {'yes' if r['paper_exact'] else 'no'} | "
            f"{'yes' if r['paper_top'] else 'no'} | {r['runs_reached_S']}/{r['runs']} | "
            f"{r['steps']:,} | {r['wall_seconds']} | {verdict} | "
            f"{'' if confirmed is None else f'{confirmed:.0%}'} | "
            f"{'' if contradicted is None else contradicted} |\n"
        )
    out.write(
        "\n| env | u | inferences | paper answer | paper top level | every run reached S "
        "| firm | firm and every other seed agrees | firm and no other seed finds another order "
        "|\n|---|---|---:|---:|---:|---:|---:|---:|---:|\n"
    )
    groups = sorted({(r["env"], r["estimator"]) for r in rows})
    for env, est in groups:
        g = [r for r in rows if (r["env"], r["estimator"]) == (env, est)]
        firm = [r for r in g if r["firm"]]
        confirmed = sum(r["confirmed_by_other_seeds"] == 1.0 for r in firm)
        uncontradicted = sum(not r["contradicted_by_other_seeds"] for r in firm)
        out.write(
            f"| {env} | {est} | {len(g)} | {sum(r['paper_exact'] for r in g)} | "
            f"{sum(r['paper_top'] for r in g)} | "
            f"{sum(r['runs_reached_S'] == r['runs'] for r in g)} | {len(firm)} | "
            f"{confirmed} of {len(firm)} | {uncontradicted} of {len(firm)} |\n"
        )
    if rows:
        out.write(f"\n{commits_line(rows)}\n")
    return out.getvalue()


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--envs", nargs="+", default=list(SPECS), choices=sorted(SPECS), help="default: all four"
    )
    parser.add_argument("--estimators", nargs="+", default=["q", "sigma"], choices=["q", "sigma"])
    parser.add_argument(
        "--seeds",
        nargs="+",
        type=int,
        default=None,
        help="seeds for every row (default: 11-15; Humanoid-v5 u_q 11-13, u_sigma 11)",
    )
    parser.add_argument("--out", type=Path, default=Path("runs/table5"))
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument(
        "--executor",
        choices=["local", "ray"],
        default=None,
        help="where each inference's runs go (default: the spec's; ray: RAY_ADDRESS or local)",
    )
    parser.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        help="a spec override for every inference (path=value)",
    )
    parser.add_argument(
        "--table-only",
        action="store_true",
        help="only rebuild the tables from the inferences already in --out",
    )
    parser.add_argument(
        "--recluster",
        action="store_true",
        help="cluster and assess the finished inferences in --out again (no new stage 1)",
    )
    parser.add_argument(
        "--record",
        type=Path,
        default=ROOT / "benchmarks" / "results" / "table5",
        help="kept in version control: every inference's record (series, summaries, "
        "structure file) under <env>/<u>/seed_<s>/, restored from there on a new machine, "
        "and table5.md and table5.csv over every inference recorded there "
        "(benchmarks/update_docs.py puts table5.md in the README and on the reproduction page)",
    )
    parser.add_argument(
        "--no-record", action="store_true", help="neither read nor write the records"
    )
    parser.add_argument(
        "--status",
        action="store_true",
        help="list each planned inference and where it stands (recorded, finished, "
        "interrupted, to run); runs nothing",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress lines; errors still")
    args = parser.parse_args(argv)
    if args.executor is not None:
        args.sets.append(f"executor={args.executor}")

    from posetsearch.errors import PosetsearchError
    from posetsearch.running.runs import atomic_write_text
    from posetsearch.spec import load_spec

    rows: list[dict] = []
    states: list[tuple[str, str, int, str]] = []
    for env in args.envs:
        spec_path = ROOT / "specs" / SPECS[env]
        references = load_spec(spec_path).reference_structures
        try:
            runs = load_spec(spec_path, overrides=list(args.sets)).probe.runs
        except PosetsearchError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        for est in args.estimators:
            for seed in planned_seeds(env, est, args.seeds):
                out = args.out / env / est / f"seed_{seed}"
                record = None if args.no_record else args.record / env / est / f"seed_{seed}"
                if args.status:
                    states.append((env, est, seed, state_of(out, record, runs, env, est, seed)))
                    continue
                try:
                    if record is not None and (record / "spec.resolved.yaml").exists():
                        # Finished, or partial (its spec and finished runs): infer --resume
                        # reads those back and runs only what is missing.
                        from posetsearch.running.records import restore_inference

                        restore_inference(record, out)
                    if args.table_only and not (out / "structure.json").exists():
                        continue
                    data = run_one(
                        spec_path,
                        est,
                        seed,
                        out,
                        args.workers,
                        args.sets,
                        args.quiet,
                        args.recluster and (out / "structure.json").exists(),
                        record,
                        args.table_only,
                    )
                except PosetsearchError as exc:
                    print(f"error: {exc}", file=sys.stderr)
                    return 2
                except KeyboardInterrupt:
                    # Stopped mid-inference (Ctrl-C, or a machine handed back): its finished
                    # runs go into the record, so another machine resumes from them.
                    if record is not None:
                        from posetsearch.running.records import record_inference

                        record_inference(out, record)
                        print(f"recorded the finished runs of {out} into {record}", file=sys.stderr)
                    print("interrupted: run the same command again to resume", file=sys.stderr)
                    return 130
                rows.append(row_of(env, est, seed, data, references, workers_of(out)))
                if not args.quiet:
                    print(f"{env} u_{est} seed {seed}: {rows[-1]['levels']}", file=sys.stderr)
    if args.status:
        print("| env | u | seed | state |\n|---|---|---:|---|")
        for env, est, seed, state in states:
            print(f"| {env} | {est} | {seed} | {state} |")
        left = sum(state != "recorded" for *_, state in states)
        print(f"\n{len(states) - left} of {len(states)} planned inferences recorded")
        return 0
    calibrate(rows)
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out / "table5.csv", csv_text(rows))
    from posetsearch.running.provenance import machine_description

    machine = machine_description()
    command = "python benchmarks/reproduce_table5.py " + " ".join(argv or sys.argv[1:])
    table = markdown(rows, machine, command.strip())
    atomic_write_text(args.out / "table5.md", table)
    print(f"wrote {args.out / 'table5.md'} and table5.csv ({len(rows)} inferences)")
    if not args.no_record:
        # The record's tables hold every recorded inference, not only this command's.
        try:
            kept = recorded_rows(args.record)
        except PosetsearchError as exc:
            print(f"error: {exc} (the records' tables are left as they were)", file=sys.stderr)
            return 2
        args.record.mkdir(parents=True, exist_ok=True)
        atomic_write_text(
            args.record / "table5.md", markdown(kept, machine, command.strip(), args.record)
        )
        atomic_write_text(args.record / "table5.csv", csv_text(kept))
        print(f"wrote every recorded inference's row ({len(kept)}) into {args.record}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
