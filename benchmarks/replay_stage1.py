"""Replay recorded stage 1s under other stop rules: what each rule would have spent and
answered, with no training.

    python benchmarks/replay_stage1.py benchmarks/results/table5/HalfCheetah-v5/q/seed_* \\
        --rule score:1.5 --rule fraction:0.25 --rule joint:every=1,stable=4,from=10 \\
        --design-seeds 11 12 13 --out benchmarks/results/replay/stop_rules_HalfCheetah-v5.md

    python benchmarks/replay_stage1.py benchmarks/results/table5/*/q/seed_* --tables \\
        --out benchmarks/results/replay/tables_3_4.md       # the paper's Tables 3 and 4

A recorded inference (a ``benchmarks/results/table5/<env>/<u>/seed_<s>`` folder) holds each
stage-1 run's series (episode, step, return and u per module, one row per episode) and the
answer of all of them together (its ``structure.json``). Run ``i`` of a spec is the same
run whatever rule stops it (its seed is the spec's and ``i``; a resumed run is the same run),
so a rule that would have stopped a run earlier than its record ends is replayed exactly by
cutting the run's series there; a rule that would have gone on past the record cannot be
replayed and is reported as ``beyond record``. Every answer comes from the same clustering
``infer`` runs (``infer_from_runs``, the record's own ``cluster`` section and seed).

Rules (``--rule``, repeatable):

- ``score:K``: Algorithm 1 with ``k = K``: each run stops at the first episode whose moving
  mean return reaches ``S = IS + (K - 1) |IS|`` (``probe.warmup_episodes``,
  ``probe.score_window`` of the record); ``score:1.5`` is the shipped rule and gives back
  the record's own answer.
- ``fraction:F``: each run cut at the fraction ``F`` of its recorded episodes (not a rule a
  live stage 1 could follow; it says how early the answer was there).
- ``runs:N``: the first ``N`` runs as recorded: exactly the inference ``probe.runs: N``
  would have made.
- ``joint:every=E,stable=R,runs=MIN-MAX,from=W`` (each part optional; defaults 10, 3, 3-3
  and the record's warm-up): ``probe.stop: joint`` (:mod:`posetsearch.probing.joint`): the
  runs advance together, checked first after ``W`` episodes each and then every ``E``,
  stopping once ``R`` checks in a row were decided with the same levels; ``MIN-MAX`` other
  than one count is ``probe.runs: auto`` from ``MIN`` to ``MAX`` runs.

Each check's answer is kept in ``--checks`` (a records folder: one JSON file per recorded
inference, each check under the fingerprint of what decided it: the record's series, its
cluster section, seed and orientation), so a rule is replayed again without clustering again.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import math
import statistics
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from types import SimpleNamespace

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CHECKS = ROOT / "benchmarks" / "results" / "replay" / "checks"
# Humanoid-v5's leg actuators: "the legs above the rest" (the paper's Humanoid answer) is a
# top level of knees, with or without the hips' y joints, over at least one level more
LEGS = {"right_knee", "left_knee", "right_hip_y", "left_hip_y"}
TABLE_KS = (1.0, 1.25, 1.5)
TABLE_NS = (1, 2, 3, 4, 5, 6)


@dataclass(frozen=True)
class RunSeries:
    """One recorded stage-1 run: per episode its step count, return and u per module."""

    steps_E: np.ndarray
    returns_E: np.ndarray
    u_ME: np.ndarray
    digest: str  # of its series.csv

    @property
    def episodes(self) -> int:
        return len(self.steps_E)


@dataclass(frozen=True)
class Recorded:
    """A recorded inference, read from its folder."""

    folder: Path
    env: str
    estimator: str
    seed: int
    names: tuple[str, ...]
    runs: tuple[RunSeries, ...]
    spec: object
    levels: tuple[tuple[str, ...], ...]  # the record's answer, top first

    @property
    def label(self) -> str:
        return f"{self.env} {self.estimator} seed {self.seed}"


def read_record(folder: Path) -> Recorded:
    from posetsearch.running.records import clustered_spec

    folder = Path(folder)
    spec = clustered_spec(folder)
    paths = sorted(
        (folder / "traces").glob("run_*/series.csv"),
        key=lambda p: int(p.parent.name.removeprefix("run_")),
    )
    if not paths:
        raise SystemExit(f"{folder}: no traces/run_*/series.csv (not a recorded inference)")
    runs, names = [], None
    for path in paths:
        text = path.read_bytes()
        with path.open(encoding="utf-8", newline="") as fh:
            reader = csv.reader(fh)
            header = next(reader)
            rows = [[float(x) for x in row] for row in reader]
        names = names or tuple(header[3:])
        data = np.array(rows, dtype=np.float64).reshape(len(rows), len(header))
        runs.append(
            RunSeries(
                steps_E=data[:, 1].astype(np.int64),
                returns_E=data[:, 2],
                u_ME=data[:, 3:].T.copy(),
                digest=hashlib.sha256(text).hexdigest()[:16],
            )
        )
    structure = json.loads((folder / "structure.json").read_text(encoding="utf-8"))
    return Recorded(
        folder=folder,
        env=spec.env.id,
        estimator=spec.probe.estimator,
        seed=spec.seed,
        names=names,
        runs=tuple(runs),
        spec=spec,
        levels=tuple(tuple(level) for level in structure["levels"]),
    )


# --- the checks' record ----------------------------------------------------------------------


class CheckBook:
    """The checks of one recorded inference, kept in a JSON file under the fingerprint of
    what decided them."""

    def __init__(self, record: Recorded, folder: Path) -> None:
        self.record = record
        spec = record.spec
        self.key = hashlib.sha256(
            json.dumps(
                {
                    "cluster": spec.cluster.model_dump(mode="json"),
                    "seed": spec.seed,
                    "highest_on_top": spec.highest_u_on_top,
                    "series": [r.digest for r in record.runs],
                },
                sort_keys=True,
            ).encode()
        ).hexdigest()[:16]
        rel = _relative(record.folder).replace("/", "__")
        self.path = Path(folder) / f"{rel}.json"
        data = {}
        if self.path.is_file():
            data = json.loads(self.path.read_text(encoding="utf-8"))
        same = data.get("key") == self.key
        self.checks: dict[str, dict] = data.get("checks", {}) if same else {}
        # the answers of cut runs (score:K, fraction:F, runs:N), by their cut episodes
        self.answers: dict[str, list[list[int]]] = data.get("answers", {}) if same else {}
        self.changed = False

    def answer(self, cuts: Sequence[int]) -> tuple[tuple[str, ...], ...]:
        """The levels of the first ``len(cuts)`` runs, each cut at its episode count."""
        from posetsearch.clustering.cluster import infer_from_runs

        name = ",".join(map(str, cuts))
        if name not in self.answers:
            spec, record = self.record.spec, self.record
            series = [r.u_ME[:, :e] for r, e in zip(record.runs, cuts, strict=False)]
            found = infer_from_runs(series, spec.cluster, spec.seed, spec.highest_u_on_top)[0]
            self.answers[name] = [list(level) for level in found.levels]
            self.changed = True
        return _names(self.record, self.answers[name])

    def check(self, runs: int, episodes: int):
        """The check of the first ``runs`` runs cut at ``episodes`` episodes each."""
        from posetsearch.probing.joint import JointCheck, check_runs

        name = f"{runs}:{episodes}"
        if name in self.checks:
            return JointCheck.from_json(self.checks[name])
        spec, chosen = self.record.spec, self.record.runs[:runs]
        steps = int(sum(r.steps_E[episodes - 1] for r in chosen))
        found = check_runs(
            [r.u_ME[:, :episodes] for r in chosen],
            spec.cluster,
            spec.seed,
            spec.highest_u_on_top,
            steps,
        )
        self.checks[name] = found.to_json()
        self.changed = True
        return found

    def save(self) -> None:
        if not self.changed:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        data = {
            "record": _relative(self.record.folder),
            "key": self.key,
            "written": datetime.now(UTC).isoformat(timespec="seconds"),
            "checks": dict(sorted(self.checks.items(), key=lambda kv: _check_order(kv[0]))),
            "answers": dict(sorted(self.answers.items())),
        }
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_text(json.dumps(data, indent=0) + "\n", encoding="utf-8")
        tmp.replace(self.path)
        self.changed = False


def _check_order(name: str) -> tuple[int, int]:
    runs, episodes = name.split(":")
    return int(runs), int(episodes)


def _relative(path: Path) -> str:
    try:
        return Path(path).resolve().relative_to(ROOT).as_posix()
    except ValueError:
        return str(path)


# --- rules -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Outcome:
    """What a rule would have done on one recorded inference."""

    rule: str
    levels: tuple[tuple[str, ...], ...] | None  # None: beyond the record, no answer
    runs: int
    episodes: tuple[int, ...]  # per run, where the rule stopped it
    steps: int  # all runs together
    beyond_record: bool = False
    checks: int = 0
    weakest_p: float | None = None
    note: str = ""


def _names(record: Recorded, levels) -> tuple[tuple[str, ...], ...]:
    return tuple(tuple(record.names[i] for i in level) for level in levels)


def replay_score(record: Recorded, book: CheckBook, k: float) -> Outcome:
    """Algorithm 1 at ``k``, through the score rule's own code."""
    from posetsearch.probing.probes import ScoreStopRule

    probe = record.spec.probe
    cuts = []
    for run in record.runs:
        rule = ScoreStopRule(probe.warmup_episodes, k, probe.score_window)
        cut = None
        for i, ret in enumerate(run.returns_E, start=1):
            if rule.on_episode_end(None, SimpleNamespace(episode=i, ret=float(ret))):
                cut = i
                break
        if cut is None:
            return Outcome(f"score:{k:g}", None, len(record.runs), (), 0, beyond_record=True)
        cuts.append(cut)
    steps = int(sum(r.steps_E[c - 1] for r, c in zip(record.runs, cuts, strict=True)))
    return Outcome(f"score:{k:g}", book.answer(cuts), len(cuts), tuple(cuts), steps)


def replay_fraction(record: Recorded, book: CheckBook, fraction: float) -> Outcome:
    cuts = [max(2, math.ceil(fraction * r.episodes)) for r in record.runs]
    steps = int(sum(r.steps_E[c - 1] for r, c in zip(record.runs, cuts, strict=True)))
    return Outcome(f"fraction:{fraction:g}", book.answer(cuts), len(cuts), tuple(cuts), steps)


def replay_runs(record: Recorded, book: CheckBook, n: int) -> Outcome:
    if n > len(record.runs):
        return Outcome(f"runs:{n}", None, n, (), 0, beyond_record=True, note="fewer runs recorded")
    chosen = record.runs[:n]
    cuts = [r.episodes for r in chosen]
    steps = int(sum(r.steps_E[-1] for r in chosen))
    return Outcome(f"runs:{n}", book.answer(cuts), n, tuple(cuts), steps)


def replay_joint(
    record: Recorded,
    book: CheckBook,
    every: int,
    stable: int,
    min_runs: int,
    max_runs: int,
    start: int | None,
    label: str,
) -> Outcome:
    """``probe.stop: joint`` on the recorded runs (see the module docstring)."""
    from posetsearch.probing.joint import decide

    probe = record.spec.probe
    runs = min(min_runs, len(record.runs))
    if runs < min_runs:
        return Outcome(label, None, min_runs, (), 0, beyond_record=True, note="fewer runs")
    episodes = probe.warmup_episodes if start is None else start
    history = []
    while True:
        chosen = record.runs[:runs]
        if any(r.episodes < episodes for r in chosen):
            last = history[-1] if history else None
            return Outcome(
                label,
                None,
                runs,
                (episodes,) * runs,
                int(sum(r.steps_E[min(episodes, r.episodes) - 1] for r in chosen)),
                beyond_record=True,
                checks=len(history),
                weakest_p=last.weakest_p if last else None,
                note="a run's record ends before the rule would stop"
                + (f"; last check {_text(_names(record, last.levels))}" if last else ""),
            )
        found = book.check(runs, episodes)
        history.append(found)
        decision = decide(history, stable, can_add=runs < max_runs)
        if decision.settled:
            return Outcome(
                label,
                _names(record, found.levels),
                runs,
                (episodes,) * runs,
                found.steps,
                checks=len(history),
                weakest_p=found.weakest_p,
            )
        if decision.add_run:
            if runs + 1 > len(record.runs):
                return Outcome(
                    label,
                    None,
                    runs + 1,
                    (episodes,) * runs,
                    found.steps,
                    beyond_record=True,
                    checks=len(history),
                    weakest_p=found.weakest_p,
                    note=f"would add run {runs}, not recorded",
                )
            runs += 1
        episodes += every


JOINT_DEFAULTS = {"every": 10, "stable": 3, "runs": "3-3", "from": None}


def parse_rule(text: str) -> tuple[str, tuple]:
    """``score:K``, ``fraction:F``, ``runs:N`` or ``joint[:every=E,stable=R,runs=MIN-MAX,
    from=W]`` (``from``: the first check's episode, default the record's warm-up)."""
    kind, _, rest = text.partition(":")
    try:
        if kind == "score":
            return kind, (float(rest),)
        if kind == "fraction" and 0 < float(rest) <= 1:
            return kind, (float(rest),)
        if kind == "runs" and int(rest) >= 1:
            return kind, (int(rest),)
        if kind == "joint":
            given = dict(item.split("=", 1) for item in rest.split(",")) if rest else {}
            if set(given) - set(JOINT_DEFAULTS):
                raise ValueError(given)
            values = {**JOINT_DEFAULTS, **given}
            lo, hi = (int(x) for x in str(values["runs"]).split("-"))
            every, stable = int(values["every"]), int(values["stable"])
            start = None if values["from"] is None else int(values["from"])
            if every >= 1 and stable >= 1 and 1 <= lo <= hi and (start is None or start >= 2):
                return kind, (every, stable, lo, hi, start)
    except ValueError:
        pass
    raise SystemExit(
        f"error: --rule {text!r}: give score:K, fraction:F (0 < F <= 1), runs:N or "
        "joint:every=E,stable=R,runs=MIN-MAX,from=W (E, R >= 1, MIN <= MAX, W >= 2)"
    )


def replay(record: Recorded, book: CheckBook, text: str) -> Outcome:
    kind, args = parse_rule(text)
    if kind == "score":
        return replay_score(record, book, *args)
    if kind == "fraction":
        return replay_fraction(record, book, *args)
    if kind == "runs":
        return replay_runs(record, book, *args)
    return replay_joint(record, book, *args, label=text)


# --- judging an answer -----------------------------------------------------------------------


def _text(levels) -> str:
    return " > ".join("{" + ", ".join(level) + "}" for level in levels)


def _same(a, b) -> bool:
    return [sorted(x) for x in a] == [sorted(x) for x in b]


def judge(record: Recorded, outcome: Outcome, design: Sequence[int] = ()) -> dict:
    """The row of one outcome: its answer against the record's and the paper's; ``role``
    says whether the seed is one a rule was chosen on (``design``) or a check."""
    paper = record.spec.reference_structures.get(f"paper_{record.estimator}")
    levels = outcome.levels
    row = {
        "env": record.env,
        "u": record.estimator,
        "seed": record.seed,
        "role": ("design" if record.seed in design else "check") if design else "",
        "rule": outcome.rule,
        "runs": outcome.runs,
        "episodes": "-".join(map(str, sorted(set(outcome.episodes)))) or "",
        "steps": outcome.steps,
        "recorded_steps": int(sum(r.steps_E[-1] for r in record.runs)),
        "levels": _text(levels) if levels else "",
        "beyond_record": outcome.beyond_record,
        "same_as_record": bool(levels) and _same(levels, record.levels),
        "paper_answer": bool(levels) and paper is not None and _same(levels, paper),
        "paper_top": bool(levels)
        and paper is not None
        and len(levels) > 1
        and sorted(levels[0]) == sorted(paper[0]),
        "legs_top": bool(levels) and len(levels) > 1 and set(levels[0]) <= LEGS,
        "checks": outcome.checks,
        "weakest_p": "" if outcome.weakest_p is None else round(outcome.weakest_p, 4),
        "note": outcome.note,
    }
    return row


# --- output ----------------------------------------------------------------------------------


def summary_rows(rows: Sequence[dict]) -> list[dict]:
    """Per env x u x rule: seeds, median steps, and the counts of each verdict."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["env"], r["u"], r["rule"], r["role"]), []).append(r)
    out = []
    for (env, u, rule, role), g in groups.items():
        answered = [r for r in g if not r["beyond_record"]]
        out.append(
            {
                "env": env,
                "u": u,
                "rule": rule,
                "role": role,
                "seeds": len(g),
                "answered": len(answered),
                "median_steps": int(statistics.median(r["steps"] for r in answered))
                if answered
                else None,
                "median_recorded_steps": int(statistics.median(r["recorded_steps"] for r in g)),
                "same_as_record": sum(r["same_as_record"] for r in g),
                "paper_answer": sum(r["paper_answer"] for r in g),
                "paper_top": sum(r["paper_top"] for r in g),
                "legs_top": sum(r["legs_top"] for r in g),
            }
        )
    return out


def _made() -> str:
    """When, where and from which commit a table was made."""
    from posetsearch.running.provenance import machine_description, source_revision

    source = source_revision() or {}
    dirty = ", with uncommitted changes" if source.get("dirty") else ""
    return (
        f"on {datetime.now(UTC).date().isoformat()} ({machine_description()}; commit "
        f"{source.get('commit', 'unknown')[:12]}{dirty})"
    )


def markdown(rows: Sequence[dict], command: str) -> str:
    lines = [
        "# Stage-1 stop rules replayed on the recorded runs",
        "",
        f"Made by `{command}` {_made()}. No agent was trained:"
        " every answer is the clustering of the recorded series cut where the rule stops. "
        "*steps*: env steps of all runs together; *same*: the levels of all recorded runs "
        "(the record's answer); *paper top*: the paper's top level alone on top; *legs top*: "
        "a top level of Humanoid-v5's knees and y hips; *beyond*: the rule would have gone "
        "past the record (no answer).",
        "",
        "## Per env and rule",
        "",
        "| env | u | rule | seeds | answered | median steps | median steps recorded | same "
        "as record | paper answer | paper top | legs top |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for s in summary_rows(rows):
        steps = "" if s["median_steps"] is None else f"{s['median_steps']:,}"
        seeds = f"{s['seeds']} ({s['role']})" if s["role"] else f"{s['seeds']}"
        lines.append(
            f"| {s['env']} | {s['u']} | `{s['rule']}` | {seeds} | {s['answered']} | "
            f"{steps} | {s['median_recorded_steps']:,} | {s['same_as_record']} | "
            f"{s['paper_answer']} | {s['paper_top']} | {s['legs_top']} |"
        )
    lines += [
        "",
        "## Per seed",
        "",
        "| env | u | seed | rule | runs | episodes per run | steps | levels | same | paper top "
        "| checks | weakest p | note |",
        "|---|---|---:|---|---:|---|---:|---|:-:|:-:|---:|---:|---|",
    ]
    for r in rows:
        levels = r["levels"] or "(beyond record)"
        seed = f"{r['seed']} ({r['role']})" if r["role"] else f"{r['seed']}"
        lines.append(
            f"| {r['env']} | {r['u']} | {seed} | `{r['rule']}` | {r['runs']} | "
            f"{r['episodes']} | {r['steps']:,} | {levels} | "
            f"{'yes' if r['same_as_record'] else 'no'} | {'yes' if r['paper_top'] else 'no'} | "
            f"{r['checks']} | {r['weakest_p']} | {r['note']} |"
        )
    return "\n".join(lines) + "\n"


def tables_markdown(rows: Sequence[dict], command: str) -> str:
    """The paper's Tables 3 and 4 from the replays: success (the record's answer in at least
    4 of 5 seeds, 80%) of each k and each n."""
    lines = [
        "# The paper's Tables 3 and 4, replayed on the recorded runs",
        "",
        f"Made by `{command}` {_made()}. Success, as the paper's: the structure of "
        "the shortened stage 1 equals that of the full one (here: the record's answer, all "
        "its runs to S at k = 1.5) in at least 80% of seeds (4 of 5). Each cell: yes/no, "
        "(seeds with the "
        "record's answer of seeds answered). k = 2.0 would need runs longer than the "
        "records (new runs); n above the recorded runs is not replayed.",
        "",
    ]
    envs = sorted({(r["env"], r["u"]) for r in rows})
    for title, prefix, values in (
        ("Table 3: k (n as recorded)", "score:", TABLE_KS),
        ("Table 4: n (k = 1.5)", "runs:", TABLE_NS),
    ):
        lines += [
            f"## {title}",
            "",
            "| env | u | " + " | ".join(f"{v:g}" for v in values) + " |",
            "|---|---|" + "---|" * len(values),
        ]
        for env, u in envs:
            cells = []
            for v in values:
                g = [
                    r
                    for r in rows
                    if (r["env"], r["u"]) == (env, u) and r["rule"] == f"{prefix}{v:g}"
                ]
                answered = [r for r in g if not r["beyond_record"]]
                if not answered:
                    cells.append("n/a")
                    continue
                same = sum(r["same_as_record"] for r in answered)
                ok = same >= 0.8 * len(answered)
                cells.append(f"{'yes' if ok else 'no'} ({same}/{len(answered)})")
            lines.append(f"| {env} | {u} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def _short(argv: Sequence[str]) -> list[str]:
    """The command line relative to the repository, with the record folders of one env and
    estimator written as ``.../seed_*`` when they are all of that folder's seeds."""
    out: list[str] = []
    groups: dict[Path, list[Path]] = {}
    for arg in argv:
        path = Path(arg)
        if (path / "structure.json").is_file():
            if path.parent not in groups:
                out.append(str(path.parent))  # a place holder, filled below
            groups.setdefault(path.parent, []).append(path)
        else:
            out.append(arg)
    for parent, given in groups.items():
        every = sorted(p for p in parent.glob("seed_*") if (p / "structure.json").is_file())
        names = (
            [_relative(parent) + "/seed_*"]
            if sorted(given) == every
            else [_relative(p) for p in given]
        )
        i = out.index(str(parent))
        out[i : i + 1] = names
    return out


def write_csv(path: Path, rows: Sequence[dict]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", encoding="utf-8", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("records", nargs="+", type=Path, help="recorded inference folders")
    parser.add_argument("--rule", action="append", default=[], help="a rule (repeatable)")
    parser.add_argument(
        "--tables",
        action="store_true",
        help="the paper's Tables 3 and 4: score:1, score:1.25, score:1.5, runs:1..6",
    )
    parser.add_argument("--checks", type=Path, default=DEFAULT_CHECKS, help="the checks' record")
    parser.add_argument(
        "--design-seeds",
        type=int,
        nargs="*",
        default=[],
        help="the seeds the rules were chosen on: the tables count them apart from the others",
    )
    parser.add_argument("--out", type=Path, default=None, help="write the table here (.md)")
    parser.add_argument("-q", "--quiet", action="store_true")
    args = parser.parse_args(argv)
    from posetsearch.running.provenance import source_revision

    source_revision()  # read once, now: this command then writes records in the checkout
    rules = list(args.rule)
    if args.tables:
        rules += [f"score:{k:g}" for k in TABLE_KS] + [f"runs:{n}" for n in TABLE_NS]
    if not rules:
        parser.error("give at least one --rule, or --tables")
    for text in rules:
        parse_rule(text)
    given = sys.argv[1:] if argv is None else list(argv)
    command = "python benchmarks/replay_stage1.py " + " ".join(_short(given))
    rows = []
    for folder in args.records:
        record = read_record(folder)
        book = CheckBook(record, args.checks)
        for text in rules:
            outcome = replay(record, book, text)
            book.save()
            row = judge(record, outcome, args.design_seeds)
            rows.append(row)
            if not args.quiet:
                print(
                    f"{record.label}: {text}: {row['steps']:,} steps, "
                    f"{row['levels'] or 'beyond record'}"
                    f"{' (same as record)' if row['same_as_record'] else ''}",
                    flush=True,
                )
    text = tables_markdown(rows, command) if args.tables else markdown(rows, command)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text, encoding="utf-8")
        write_csv(args.out.with_suffix(".csv"), rows)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
