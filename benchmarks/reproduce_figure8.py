"""Does the inferred structure train a better agent? The paper's Figure 8 and Table 2 at a
budget this machine can afford.

    python benchmarks/reproduce_figure8.py --spec hopper --steps 300000 --seeds 5
    python benchmarks/reproduce_figure8.py --spec walker --steps 200000 --seeds 3
    python benchmarks/reproduce_figure8.py --render      # the tables and figure only

For each spec, ``posetsearch compare`` trains (into ``--work/<spec name>/``, a compare folder)
the structures the paper compares: ``inferred`` (the structure ``infer`` writes for that
spec, inferred first into ``<spec name>/infer/``), ``parallel``, the spec's ``skeleton``
reference structure, ``inverse`` (of the inferred) and ``sequential`` where it differs from
the skeleton, every one for the same seeds and budget. Seeds are added one at a time (compare
with 1, 2, ... seeds: the same seed stream), so an interrupted study holds whole seeds.

After every seed the small outputs are copied into ``--out`` (a folder meant to be kept in
version control): each spec's ``spec.resolved.yaml``, the inference's ``structure.json`` and
stage-1 series and summaries, and every finished run's ``summary.json`` and ``curve.csv``
under ``<spec name>/seeds/<structure>/seed_<s>/``. Re-running restores those into the work
folder first, so a study copied to a new machine (or a fresh clone) continues there: finished
runs are never repeated, the inference is not rerun, and an interrupted run on the same
machine resumes from its ``resume.pt``. The inference is run, and recorded, before the first
seed's training, so a study stopped at any point after stage 1 keeps it.

Written into ``--out`` from every spec found there:

- ``figure8.png``: evaluation return against steps and against episodes, mean over seeds
  with a band of one std over seeds, smoothed over ``--smooth`` evaluations (trailing, as the
  paper's 20), one row of panels per environment;
- ``figure8.csv``: per env and structure, the Table-2 figures with their intervals;
- ``figure8.md``: the same as tables, the paired differences against ``parallel`` with
  p-values, whether the paper's order (inferred >= skeleton > inverse) held, and the budget,
  seeds, command, date and machine.
"""

from __future__ import annotations

import argparse
import json
import sys
from datetime import date
from pathlib import Path

import numpy as np

from posetsearch.running.provenance import machine_description
from posetsearch.training.scores import DEFINITIONS, TABLE_COLUMNS, episodes_grid

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "benchmarks" / "results" / "figure8"
PAPER_ORDER = ("inferred", "skeleton", "inverse")
# figure8.csv: its column name -> the table row's field
CSV_COLUMNS = {
    "max_mean": "max_mean_eval_return",
    "max_mean_low": "max_mean_low",
    "max_mean_high": "max_mean_high",
    "max_at_episode": "max_at_episode",
    "max_mean_steps": "max_mean_steps_return",
    "max_mean_steps_low": "max_mean_steps_low",
    "max_mean_steps_high": "max_mean_steps_high",
    "final": "final_mean_eval_return",
    "final_low": "final_low",
    "final_high": "final_high",
    "auc": "auc_mean",
    "auc_low": "auc_low",
    "auc_high": "auc_high",
}
CSV_NAMES, CSV_FIGURES = tuple(CSV_COLUMNS), tuple(CSV_COLUMNS.values())


def structures_for(spec) -> list[str]:
    """The paper's set for ``spec``: inferred, parallel, skeleton (when the spec names one),
    inverse, and sequential unless the skeleton is the sequential order."""
    from posetsearch.planning.planner import make_plan
    from posetsearch.structure import from_levels, sequential

    labels = ["inferred", "parallel"]
    plan = make_plan(spec, command="compare")
    skeleton = spec.reference_structures.get("skeleton")
    if skeleton is not None:
        labels.append("skeleton")
    labels.append("inverse")
    seq = sequential(plan.names)
    if skeleton is None or from_levels(skeleton).levels != seq.levels:
        labels.append("sequential")
    return labels


RECORDED = ("spec.resolved.yaml", "provenance.json")


def _record_pairs(work: Path, records: Path):
    """(work file, record file) for every finished run's small outputs (the inference is
    recorded by ``posetsearch.running.records``, the compare folder's header apart)."""
    from posetsearch.running.records import TRAINING_RECORD

    for summary in work.glob("runs/*/seed_*/summary.json"):
        run = summary.parent
        for name in TRAINING_RECORD:
            yield run / name, records / "seeds" / run.parent.name / run.name / name


def record(work: Path, records: Path) -> None:
    """Copy the study's small outputs from the compare folder into the records folder."""
    from posetsearch.running.records import copy_missing, record_inference

    copy_missing(_record_pairs(work, records), roots=(work, records))
    # the header describes the compare folder as its latest command left it (the seeds
    # asked so far, that command's commit): renewed each time, where a run's files never are
    header = [(work / name, records / name) for name in RECORDED]
    copy_missing(header, replace=True, roots=(work, records))
    record_inference(work / "infer", records / "infer")


def restore(records: Path, work: Path) -> None:
    """Seed a compare folder from the records (a new machine, a fresh clone)."""
    from posetsearch.running.records import TRAINING_RECORD, copy_missing, restore_inference

    pairs = [(records / name, work / name) for name in RECORDED]
    for summary in records.glob("seeds/*/seed_*/summary.json"):
        run = summary.parent
        for name in TRAINING_RECORD:
            pairs.append((run / name, work / "runs" / run.parent.name / run.name / name))
    copy_missing(pairs, roots=(records, work))
    restore_inference(records / "infer", work / "infer")


ADOPTED = "inferred_from.json"


def adopt_inference(record: Path, spec, records: Path, infer_dir: Path) -> None:
    """Make the recorded inference ``record`` (a Table 5 record, say) the study's
    ``inferred``: its ``structure.json`` is copied into the study's records and compare
    folder, and ``inferred_from.json`` names the record, its levels and its stage-1 cost
    (the steps of all its runs, the "total steps" view's offset). Refused when the record's
    inference was made under other settings than the study's spec, or when the study
    already adopted another record."""
    from posetsearch.errors import PosetsearchError
    from posetsearch.running.records import check_inference_reusable, copy_missing
    from posetsearch.running.summaries import ProbeRunSummary

    record = Path(record)
    if not (record / "structure.json").is_file():
        raise PosetsearchError("holds no structure.json: give a recorded inference", str(record))
    # the sections that decide an inference must equal the study's (its seed, name and
    # training budget may differ)
    check_inference_reusable(
        spec,
        record,
        what=f"the inference {record}",
        hint=f"give one inferred under spec {spec.name!r}'s settings",
        any_seed=True,
    )
    runs = [ProbeRunSummary.read(p) for p in sorted(record.glob("traces/run_*/summary.json"))]
    data = json.loads((record / "structure.json").read_text(encoding="utf-8"))
    adopted = {
        "record": _relative(record),
        "levels": data["levels"],
        "stage1_runs": len(runs),
        "stage1_steps": sum(r.steps for r in runs),
    }
    path = records / ADOPTED
    if path.exists():
        earlier = json.loads(path.read_text(encoding="utf-8"))
        if earlier.get("record") != adopted["record"]:
            raise PosetsearchError(
                f"this study's inferred structure is {earlier.get('record')}'s; a study does "
                "not change it midway (use a new --out)",
                where=f"--inferred {record}",
            )
    records.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(adopted, indent=1) + "\n", encoding="utf-8")
    copy_missing(
        [
            (record / "structure.json", records / "infer" / "structure.json"),
            (record / "structure.json", infer_dir / "structure.json"),
        ]
    )


def _relative(path: Path) -> str:
    """``path`` relative to the repository where it lies inside it (records name records by
    their place in the clone)."""
    try:
        return Path(path).resolve().relative_to(ROOT).as_posix()
    except ValueError:
        return str(path)


def commands(out: Path) -> dict[str, str]:
    """The command that made each spec's records in ``out`` (``study.json``)."""
    path = out / "study.json"
    meta = json.loads(path.read_text(encoding="utf-8")) if path.exists() else {}
    if "command" in meta and "commands" not in meta:  # a study.json of one command for all
        return {p.parent.name: meta["command"] for p in out.glob("*/seeds")}
    return dict(meta.get("commands", {}))


def run(args: argparse.Namespace, command: str) -> None:
    import posetsearch
    from posetsearch.training.compare_structures import check_compare_args

    specs = [posetsearch.load_spec(name, overrides=args.overrides) for name in args.spec]
    chosen = [args.structures or structures_for(spec) for spec in specs]
    for spec, labels in zip(specs, chosen, strict=True):
        check_compare_args(spec, labels, args.seeds, args.steps)
    args.out.mkdir(parents=True, exist_ok=True)
    made_by = commands(args.out) | {spec.name: command for spec in specs}
    study = {"commands": made_by, "machine": machine_description()}
    (args.out / "study.json").write_text(json.dumps(study, indent=1) + "\n", encoding="utf-8")
    for name, spec, labels in zip(args.spec, specs, chosen, strict=True):
        work, records = args.work / spec.name, args.out / spec.name
        restore(records, work)
        print(
            f"reproduce_figure8: {spec.name} ({spec.env.id}): {', '.join(labels)}; "
            f"{args.seeds} seeds x {args.steps:,} steps in {work}, records in {records}",
            flush=True,
        )
        infer_dir = work / "infer"
        adopted = None
        if args.inferred is not None:
            adopt_inference(args.inferred, spec, records, infer_dir)
            adopted = Path(args.inferred) / "structure.json"
        if {"inferred", "inverse"} & set(labels) and not (infer_dir / "structure.json").exists():
            # the inference first, recorded at once: a study stopped in its first seed's
            # training still hands its stage 1 to the next machine
            from posetsearch.running.records import record_inference

            posetsearch.infer(
                spec,
                out=infer_dir,
                workers=args.workers,
                quiet=args.quiet,
                resume=(infer_dir / "traces").exists(),
                argv=["posetsearch", "infer", name, "--out", str(infer_dir)],
            )
            record_inference(infer_dir, records / "infer")
        for seeds in range(1, args.seeds + 1):  # one seed at a time: whole seeds recorded
            result = posetsearch.compare(
                spec,
                labels,
                seeds=seeds,
                steps=args.steps,
                workers=args.workers,
                out=work,
                # an adopted inference (made with another seed) is read as a structure
                # file; only the comparison's own inference is checked against the spec
                structure_file=adopted,
                quiet=args.quiet,
                argv=["posetsearch", "compare", name, "--out", str(work)]
                + ["--structures", ",".join(labels), "--seeds", str(seeds)]
                + ["--steps", str(args.steps), "--workers", str(args.workers)]
                + [arg for o in args.overrides for arg in ("--set", o)]
                + (["--structure-file", str(adopted)] if adopted else []),
            )
            record(work, records)
            render(args.out, args.smooth)
            print(result.render(), flush=True)


# --- the tables and the figure, from the compare folders ------------------------------------


def _smooth(y: np.ndarray, window: int) -> np.ndarray:
    from posetsearch.clustering.series import moving_mean

    return moving_mean(y[None, :], window)[0] if len(y) else y


def _study(folder: Path):
    from posetsearch.running.summaries import TrainSummary
    from posetsearch.training.comparison import aggregate, differences

    header = (
        json.loads((folder / "provenance.json").read_text())
        if (folder / "provenance.json").exists()
        else {}
    )
    summaries = {}
    found = [
        *folder.glob("seeds/*/seed_*/summary.json"),
        *folder.glob("runs/*/seed_*/summary.json"),
    ]
    paths = {}
    for path in sorted(found):
        label, seed = path.parent.parent.name, int(path.parent.name.removeprefix("seed_"))
        summaries[(label, seed)] = checked_run(TrainSummary.read(path), label, seed, path)
        paths[(label, seed)] = path
    _check_one_structure_a_label(summaries, folder, paths)
    _check_one_fingerprint(summaries, paths)
    labels = [
        lab
        for lab in (*PAPER_ORDER[:1], "parallel", *PAPER_ORDER[1:], "sequential")
        if any(k[0] == lab for k in summaries)
    ]
    labels += sorted({k[0] for k in summaries} - set(labels))
    # the table and the differences only over seeds every structure finished
    seeds = sorted(set.intersection(*({s for (lab, s) in summaries if lab == x} for x in labels)))
    complete = {k: v for k, v in summaries.items() if k[1] in seeds}
    table = aggregate(labels, complete) if seeds else []
    diffs = differences(labels, complete) if len(seeds) >= 2 else []
    return header, summaries, labels, seeds, table, diffs


def checked_run(summary, label: str, seed: int, path: Path):
    """A run's record read as untrusted input: it is the run its folder names (structure
    label, seed), and every evaluation is a finite return."""
    import math

    from posetsearch.errors import RunFolderError

    if path.is_symlink() or path.parent.is_symlink() or path.parent.parent.is_symlink():
        raise RunFolderError(
            "is (or lies in) a symbolic link: records are read in place", str(path)
        )
    made = summary.structure.label
    if made != label or summary.seed != seed:
        raise RunFolderError(
            f"is the record of structure {made!r} seed {summary.seed}; its folder says "
            f"{label!r} seed {seed}",
            where=str(path),
        )
    for e in summary.evaluations:
        if e.ret is not None and not math.isfinite(e.ret):
            raise RunFolderError(
                f"evaluation at episode {e.episode} has return {e.ret}, not a finite number",
                where=str(path),
            )
    return summary


def _check_one_structure_a_label(summaries: dict, folder: Path, paths: dict) -> None:
    """Every seed of a label trained the same levels, and ``inferred`` those of the study's
    inference (where its structure file is there)."""
    from posetsearch.errors import RunFolderError
    from posetsearch.structure.file_io import read_structure_file

    infer = folder / "infer" / "structure.json"
    expected = {}
    if infer.is_file():
        expected["inferred"] = [list(level) for level in read_structure_file(infer).levels]
    for (label, seed), summary in sorted(summaries.items()):
        levels = [sorted(level) for level in summary.structure.levels]
        want = expected.setdefault(label, summary.structure.levels)
        if levels != [sorted(level) for level in want]:
            raise RunFolderError(
                f"trained {summary.structure.description}, not the {label!r} structure of "
                "the study's other records",
                where=str(paths[(label, seed)]),
            )


def _check_one_fingerprint(summaries: dict, paths: dict) -> None:
    """Every run of a study trained under the same settings and step budget (a table that
    averages runs of 500 and 900 steps, or of two learning rates, measures nothing); the
    first run in label and seed order is the reference, a differing run is named with the
    fields that differ."""
    from posetsearch.errors import RunFolderError
    from posetsearch.running.fingerprint import differing, training_fingerprint
    from posetsearch.spec import Spec

    reference = None
    for key, summary in sorted(summaries.items()):
        try:  # through today's model, so a field added since a record was made has its default
            spec = Spec.model_validate(summary.spec).model_dump(mode="json")
        except Exception as exc:
            raise RunFolderError(
                f"its spec no longer validates ({type(exc).__name__}): not a record of this "
                "posetsearch",
                where=str(paths[key]),
            ) from None
        mine = training_fingerprint(spec, summary.steps)
        if reference is None:
            reference = (key, mine)
            continue
        (label, seed), theirs = reference
        names = differing(theirs, mine)
        if names:
            shown = "; ".join(f"{n} {mine.get(n)!r} (there {theirs.get(n)!r})" for n in names[:4])
            raise RunFolderError(
                f"was trained otherwise than {label} seed {seed} of this study: {shown}; a "
                "study tables only runs made alike (train the odd one again, or keep it in "
                "another --out)",
                where=str(paths[key]),
            )


def render(out: Path, smooth: int) -> str:
    folders = sorted({p.parent for p in (*out.glob("*/seeds"), *out.glob("*/runs"))})
    if not folders:
        raise SystemExit(f"{out} holds no study records or compare folder with runs yet")
    meta = json.loads((out / "study.json").read_text()) if (out / "study.json").exists() else {}
    made = commands(out)
    lines = [
        "# Figure 8 and Table 2 at this machine's budget",
        "",
        f"Last rendered {date.today().isoformat()}; machine: "
        f"{meta.get('machine', machine_description())}.",
        "",
        f"Per structure: {DEFINITIONS} Only seeds that every structure finished enter the "
        "tables. Differences are paired by "
        "seed (the runs of one seed share env and exploration seeds), with a two-sided "
        "sign-flip permutation p-value (its smallest value with n seeds is 2 / 2^n).",
        "",
    ]
    csv_rows = []
    panels = []
    for folder in folders:
        header, summaries, labels, seeds, table, diffs = _study(folder)
        any_run = next(iter(summaries.values()))
        env = any_run.spec.get("env", {}).get("id", folder.name)
        budget = max(s.steps for s in summaries.values())
        eval_every = any_run.spec.get("train", {}).get("eval_every")
        eval_games = any_run.spec.get("train", {}).get("eval_games")
        started = {lab: sorted(s for (x, s) in summaries if x == lab) for lab in labels}
        made_by = made.get(folder.name, "python benchmarks/reproduce_figure8.py")
        lines += [
            f"## {env} (spec `{folder.name}`)",
            "",
            f"Command: `{made_by}`.",
            "",
            f"Budget {budget:,} steps per run; evaluation every {eval_every} episodes over "
            f"{eval_games} greedy games. Seeds finished per structure: "
            + "; ".join(f"{lab} {len(v)}" for lab, v in started.items())
            + f". Tables over the {len(seeds)} seeds all finished: {seeds}.",
            "",
        ]
        infer = folder / "infer" / "structure.json"
        if infer.exists():
            data = json.loads(infer.read_text())
            levels = " > ".join("{" + ", ".join(level) + "}" for level in data["levels"])
            verdict = (data.get("confidence") or {}).get("verdict", "?")
            lines += [
                f"Inferred structure (`{folder.name}/infer/structure.json`): {levels}; "
                f"verdict {verdict}.",
                "",
            ]
        if table:
            lines += [
                "| structure | seeds | " + " | ".join(TABLE_COLUMNS) + " |",
                "|---|---:|" + "---:|" * len(TABLE_COLUMNS),
            ]
            for r in table:
                lines.append(f"| {r.structure} | {r.seeds} | " + " | ".join(r.cells()) + " |")
                figures = [getattr(r, k) for k in CSV_FIGURES]
                csv_rows.append([env, r.structure, r.seeds, budget, *map(_csv_value, figures)])
            lines.append("")
        from posetsearch.training.compare_report import difference_table

        lines += ["#" + ln if ln.startswith("## ") else ln for ln in difference_table(diffs)]
        lines += _order_lines(table)
        lines += total_steps_lines(folder, summaries, seeds, budget)
        panels.append((env, folder.name, budget, summaries, labels))
    lines += ["![Figure 8](figure8.png)", ""]
    text = "\n".join(lines)
    _plot(panels, smooth, out / "figure8.png")  # first: tables never sit beside an old figure
    (out / "figure8.md").write_text(text, encoding="utf-8")
    head = "env,structure,seeds,budget," + ",".join(CSV_NAMES)
    (out / "figure8.csv").write_text(
        head + "\n" + "".join(",".join(map(str, r)) + "\n" for r in csv_rows), encoding="utf-8"
    )
    return text


def stage1_steps(folder: Path) -> int | None:
    """The env steps of the stage 1 that found the study's inferred structure (all its runs):
    the adopted record's (``inferred_from.json``), else the study's own inference's runs."""
    from posetsearch.running.summaries import ProbeRunSummary

    adopted = folder / ADOPTED
    if adopted.is_file():
        return int(json.loads(adopted.read_text(encoding="utf-8"))["stage1_steps"])
    runs = sorted((folder / "infer").glob("traces/run_*/summary.json"))
    return sum(ProbeRunSummary.read(p).steps for p in runs) if runs else None


def total_steps_lines(folder: Path, summaries: dict, seeds: list[int], budget: int) -> list[str]:
    """The "total steps" view: a structure found by a stage 1 of S1 steps, at T - S1 steps of
    its own training, against parallel at T (the budget): what the search and training cost
    together, against parallel trained for the same steps. Paired by seed."""
    from posetsearch.training.scores import returns_at
    from posetsearch.training.seed_stats import difference

    cost = stage1_steps(folder)
    searched = [lab for lab in ("inferred", "inferred+stage1") if (lab, seeds[0]) in summaries]
    if cost is None or not searched or ("parallel", seeds[0]) not in summaries or not seeds:
        return []
    lines = [
        f"### Total steps: stage 1 ({cost:,} steps, all its runs) plus training, against parallel",
        "",
        f"At a total of {budget:,} steps, each structure found by the search has had "
        f"{budget:,} - {cost:,} steps of its own training; parallel has had all {budget:,}. "
        "Returns are each seed's evaluations joined by straight lines at that step; the "
        "difference is paired by seed.",
        "",
    ]
    own = budget - cost
    if own <= 0:
        return [
            *lines,
            f"Stage 1 alone spent more than {budget:,} steps: at this total the searched "
            "structures have had no training of their own, and parallel wins by default.",
            "",
        ]
    parallel_at = returns_at([summaries[("parallel", s)] for s in seeds], budget)
    lines += [
        f"| structure | its training | return there | parallel at {budget:,} | difference | p |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for label in searched:
        mine = returns_at([summaries[(label, s)] for s in seeds], own)
        ok = np.isfinite(mine) & np.isfinite(parallel_at)
        if ok.sum() < 2:  # one seed: the returns, and no interval or p
            if ok.any():
                lines.append(
                    f"| {label} | {own:,} | {np.mean(mine[ok]):.1f} | "
                    f"{np.mean(parallel_at[ok]):.1f} | needs 2 seeds | |"
                )
            continue
        d = difference(mine[ok], parallel_at[ok], paired=True)
        lines.append(
            f"| {label} | {own:,} | {np.mean(mine[ok]):.1f} | {np.mean(parallel_at[ok]):.1f} | "
            f"{d.interval.text()} | {d.p_value:.3f} |"
        )
    return [*lines, ""]


def _csv_value(value: float | int | None) -> str:
    """A figure as figure8.csv writes it: rounded to 0.01, empty where there is none."""
    if value is None or (isinstance(value, float) and np.isnan(value)):
        return ""
    return str(round(value, 2))


def _order_lines(table: list[dict]) -> list[str]:
    by = {r.structure: r for r in table}
    if not all(k in by for k in PAPER_ORDER):
        return []
    inf, ske, inv = (by[k].max_mean_eval_return for k in PAPER_ORDER)
    holds = inf >= ske > inv
    return [
        f"Paper's order inferred >= skeleton > inverse (max mean eval): {inf:.1f}, {ske:.1f}, "
        f"{inv:.1f}: **{'held' if holds else 'did not hold'}** (point estimates; the "
        "intervals above say how firmly).",
        "",
    ]


def _plot(panels, smooth: int, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from posetsearch.outputs.reporting import save_figure

    fig, axes = plt.subplots(len(panels), 2, figsize=(12, 4.6 * len(panels)), squeeze=False)
    for row, (env, _name, budget, summaries, labels) in enumerate(panels):
        ax_s, ax_e = axes[row]
        grid = np.linspace(0, budget, 200)
        for label in labels:
            runs = [s for (lab, _), s in sorted(summaries.items()) if lab == label]
            by_steps = []
            for s in runs:
                x = np.array([e.step for e in s.evaluations], dtype=float)
                y = _smooth(np.array([e.ret for e in s.evaluations], dtype=float), smooth)
                by_steps.append(np.interp(grid, x, y, left=np.nan, right=np.nan))
            ys = np.array(by_steps)
            with np.errstate(invalid="ignore"), _quiet():
                mean, std = np.nanmean(ys, 0), np.nanstd(ys, 0)
            line = ax_s.plot(grid, mean, label=f"{label} ({len(runs)} seeds)")[0]
            ax_s.fill_between(grid, mean - std, mean + std, alpha=0.15, color=line.get_color())
            # the episodes every seed was evaluated at (final evaluations left out), as the
            # table's maximum reads them
            episodes, ep = episodes_grid(runs)
            ep = np.array([_smooth(row, smooth) for row in ep]).reshape(ep.shape)
            ax_e.plot(episodes, ep.mean(0), color=line.get_color(), label=label)
            ax_e.fill_between(
                episodes,
                ep.mean(0) - ep.std(0),
                ep.mean(0) + ep.std(0),
                alpha=0.15,
                color=line.get_color(),
            )
        for ax, xlabel in ((ax_s, "environment steps"), (ax_e, "training episodes")):
            ax.set_xlabel(xlabel)
            ax.set_ylabel("greedy evaluation return")
            ax.set_title(
                f"{env}, {budget:,} steps per run\nmean over seeds (band: std), trailing mean "
                f"of {smooth} evaluations",
                fontsize=9,
            )
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)


class _quiet:
    def __enter__(self):
        import warnings

        self._w = warnings.catch_warnings()
        self._w.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)  # grid points no seed reached yet

    def __exit__(self, *exc):
        return self._w.__exit__(*exc)


def load_spec_name(name: str, overrides: list[str]) -> str:
    """The ``name`` of a shipped spec or spec file: the study's folder names."""
    import posetsearch

    return posetsearch.load_spec(name, overrides=overrides).name


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--spec",
        action="append",
        default=[],
        help="a shipped spec or a spec file (repeatable; default hopper)",
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        help="a spec override, as the CLI's --set",
    )
    parser.add_argument("--steps", type=int, default=300_000, help="budget per run (env steps)")
    parser.add_argument("--seeds", type=int, default=5, help="seeds per structure (>= 2)")
    parser.add_argument(
        "--structures",
        type=lambda s: s.split(","),
        default=None,
        help="comma-separated, as compare's --structures (default: the paper's)",
    )
    parser.add_argument(
        "--inferred",
        type=Path,
        default=None,
        help="a recorded inference folder (e.g. benchmarks/results/table5/Walker2d-v5/q/"
        "seed_11) whose structure is the study's inferred one: no stage 1 is run; its "
        "settings must be the spec's (one --spec)",
    )
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--smooth", type=int, default=20, help="evaluations per trailing mean")
    parser.add_argument(
        "--out",
        type=Path,
        default=DEFAULT_OUT,
        help="the records and the tables (kept in version control)",
    )
    parser.add_argument(
        "--work",
        type=Path,
        default=ROOT / "runs" / "figure8",
        help="the compare folders (checkpoints, replay: not kept)",
    )
    parser.add_argument("--render", action="store_true", help="only the tables and figure")
    parser.add_argument(
        "--record",
        action="store_true",
        help="copy every finished run's small outputs into the records now (a study still "
        "running, a machine about to go), then render; trains nothing",
    )
    parser.add_argument("-q", "--quiet", action="store_true")
    args = parser.parse_args(argv)
    args.spec = args.spec or ["hopper"]
    from posetsearch.errors import PosetsearchError

    try:
        if args.seeds < 2:
            raise PosetsearchError("an interval over seeds needs at least 2", where="--seeds")
        if args.smooth < 1:
            raise PosetsearchError("must be at least 1", where="--smooth")
        if args.inferred is not None and len(args.spec) != 1:
            raise PosetsearchError("names the inference of one spec: give one --spec", "--inferred")
        if args.record:
            for name in args.spec:
                spec_name = load_spec_name(name, args.overrides)
                record(args.work / spec_name, args.out / spec_name)
        elif not args.render:
            given = sys.argv[1:] if argv is None else argv
            run(args, "python benchmarks/reproduce_figure8.py " + " ".join(given))
        print(render(args.out, args.smooth))
    except PosetsearchError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
