"""Fill the measured blocks of README.md, docs/reproducing.md and docs/performance.md from
the studies' and benchmarks' own outputs in ``benchmarks/results/``, so that no figure is
typed by hand.

    python benchmarks/update_docs.py

- ``<!-- learning:start/end -->``: ``bench_learning.py``'s runs (``results/learning/`` with
  the shipped spec, ``results/learning-matched/`` with Tianshou's target and no clipping):
  the evaluation return at a few steps, mean [95% bootstrap interval] over seeds;
- ``<!-- figure8:start/end -->``: ``reproduce_figure8.py``'s ``figure8.md`` (the README gets
  its per-structure tables, the reproduction page all of it and the figure, copied to
  ``docs/images/``);
- ``<!-- table5:start/end -->``: ``reproduce_table5.py``'s ``table5.md`` (written into
  ``results/table5/`` by the study; the reproduction page gets it);
  ``<!-- table5-counts:start/end -->``: the README's and the reproduction page's counts, per
  robot, of the recorded seeds that give the paper's answer (from ``table5.csv``);
- ``<!-- figure8-1m:start/end -->``: the 1M-step study's ``results/figure8-1m/figure8.md``,
  as the Figure 8 blocks;
- ``<!-- stop-rules:start/end -->``, ``<!-- tables-3-4:start/end -->``:
  ``replay_stage1.py``'s ``results/replay/stop_rules_<env>.md`` (one per robot) and
  ``tables_3_4.md`` (the reproduction page);
- ``<!-- bench:start/end -->``: ``bench_train.py --markdown results/bench_train.md``;
- ``<!-- threads:start/end -->``: ``bench_threads.py --markdown results/bench_threads.md``;
- ``<!-- rounds:start/end -->``: ``bench_rounds.py``'s output, ``results/bench_rounds.txt``.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
STEPS = (20_000, 50_000, 80_000, 100_000)
SIDES = (
    ("learning", "posetsearch", "posetsearch (shipped spec)"),
    ("learning-noclip", "posetsearch", "posetsearch (per-module target, no clip)"),
    ("learning-matched", "posetsearch", "posetsearch (Tianshou's mean target, no clip)"),
    ("learning", "tianshou", "Tianshou BDQN"),
)


def _replace(text: str, name: str, block: str) -> str:
    start, end = f"<!-- {name}:start -->", f"<!-- {name}:end -->"
    if start not in text:
        return text
    i, j = text.index(start) + len(start), text.index(end)
    return text[:i] + "\n" + block.strip("\n") + "\n" + text[j:]


def learning_block() -> str:
    from posetsearch.training.seed_stats import interval

    rows = []
    for folder, side, label in SIDES:
        runs = [json.loads(p.read_text()) for p in (RESULTS / folder / "seeds").glob(f"{side}_*")]
        if not runs:
            continue
        cells = []
        for step in STEPS:
            values = [r for run in runs for s, r in run["evaluations"] if s == step]
            cells.append(interval(values).text(0) if values else "-")
        rows.append(f"| {label} | {len(runs)} | " + " | ".join(cells) + " |")
    head = "| learner | seeds | " + " | ".join(f"{s // 1000}k steps" for s in STEPS) + " |"
    return "\n".join([head, "|---|---:|" + "---:|" * len(STEPS), *rows])


def figure8_blocks(folder: str = "figure8") -> tuple[str, str]:
    """The README's and the reproduction page's blocks of a Figure 8 study's ``figure8.md``
    (``folder`` under ``benchmarks/results``; its figure is copied to ``docs/images/``)."""
    md = RESULTS / folder / "figure8.md"
    if not md.exists():
        return "Not measured yet.", "Not measured yet."
    text = md.read_text()
    body = text[text.index("\n## ") + 1 :] if "\n## " in text else text
    body = body.replace("![Figure 8](figure8.png)", f"![Figure 8](images/{folder}.png)")
    # the README: each env's heading, command, budget line and per-structure table, and
    # whether the paper's order held
    short = []
    for section in re.split(r"\n(?=## )", body):
        lines = section.strip().splitlines()
        if not lines or not lines[0].startswith("## "):
            continue
        command = [ln for ln in lines if ln.startswith("Command:")]
        tables: list[list[str]] = []  # each run of consecutive table rows
        for k, ln in enumerate(lines):
            if ln.startswith("|"):
                if k == 0 or not lines[k - 1].startswith("|"):
                    tables.append([])
                tables[-1].append(ln)
        order = [ln for ln in lines if ln.startswith("Paper's order")]
        paired = []
        differences = [t for t in tables if t and "| best eval | p |" in t[0]]  # 2+ seeds
        for row in differences[0] if differences else []:
            if row.startswith("| inferred |"):
                best, p_best, final, p_final = (c.strip() for c in row.split("|")[3:7])
                paired.append(
                    f"Inferred - parallel, paired by seed: best eval {best}, p = {p_best}; "
                    f"final eval {final}, p = {p_final}."
                )
        table = tables[0] if tables else []
        # the "total steps" view: its heading line, the table after it or its one sentence
        total: list[str] = []
        if any(ln.startswith("### Total steps") for ln in lines):
            k = next(i for i, ln in enumerate(lines) if ln.startswith("### Total steps"))
            rest = [ln for ln in lines[k + 1 :] if ln.strip()]
            rows = [ln for ln in rest if ln.startswith("|")]
            total = [lines[k].removeprefix("### ") + ":", "", *(rows or rest[1:2])]
        short += [f"**{lines[0][3:]}**", "", *command, "", *table, "", *paired, "", *order, ""]
        if total and folder != "figure8":  # the first study's are on the reproduction page
            short += [*total, ""]
    header = text.splitlines()[2] if len(text.splitlines()) > 2 else ""
    page = re.sub(r"(?m)^(#+) ", r"#\1 ", body)  # one heading level down on the page
    return "\n".join([header, "", *short]), "\n".join([header, "", page])


def table5_claims() -> str:
    """The README's sentence of counts under Table 5, counted from the table's records (a
    count in prose comes from its table)."""
    import csv

    path = RESULTS / "table5" / "table5.csv"
    if not path.exists():
        return "Not measured yet."
    with path.open(encoding="utf-8", newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["estimator"] == "q"]

    def count(env: str, test) -> str:
        mine = [r for r in rows if r["env"] == env]
        return f"{sum(bool(test(r)) for r in mine)} of {len(mine)}"

    exact = lambda r: r["paper_exact"] == "True"  # noqa: E731
    top = lambda r: r["paper_top"] == "True"  # noqa: E731
    knees = {"right_knee", "left_knee"}
    legs = knees | {"right_hip_y", "left_hip_y"}

    def top_level(r: dict) -> set[str]:
        return set(r["levels"].split(" > ")[0].strip("{}").split(", "))

    knees_alone = lambda r: int(r["level_count"]) > 1 and top_level(r) == knees  # noqa: E731
    legs_top = lambda r: (  # noqa: E731
        int(r["level_count"]) > 1 and knees <= top_level(r) <= legs
    )
    return (
        "With `replicates` (a level boundary is kept only where the runs agree on the gap), "
        f"u_q gives the paper's answer on HalfCheetah-v5 in {count('HalfCheetah-v5', exact)} "
        f"seeds and on Hopper-v5 in {count('Hopper-v5', exact)}. Walker2d-v5 u_q, at the 6 "
        "stage-1 runs its spec ships with, puts both hips alone on top (the paper's top "
        f"level) in {count('Walker2d-v5', top)} seeds. Humanoid-v5 u_q puts both knees alone "
        f"on top (the paper's top level) in {count('Humanoid-v5', knees_alone)} seeds, and "
        "the legs (both knees, with or without the y hips) above the rest in "
        f"{count('Humanoid-v5', legs_top)}."
    )


def table5_counts() -> str:
    """The reproduction page's opening table: per robot, the paper's Table 5 answer (the
    shipped spec's ``paper_q`` and ``paper_sigma``) and how many recorded seeds give it, and
    its top level, counted from ``table5/table5.csv``."""
    import csv

    import posetsearch

    path = RESULTS / "table5" / "table5.csv"
    if not path.exists():
        return "Not measured yet."
    with path.open(encoding="utf-8", newline="") as fh:
        rows = list(csv.DictReader(fh))
    specs = {"Hopper-v5": "hopper", "Walker2d-v5": "walker", "HalfCheetah-v5": "halfcheetah",
             "Humanoid-v5": "humanoid"}  # fmt: skip
    head = (
        "| env | the paper's u_q answer | u_q seeds giving it | u_q seeds with its top "
        "level on top | u_sigma seeds giving the paper's u_sigma answer | u_sigma seeds "
        "with its top level on top |"
    )
    lines = [head, "|---|---|---:|---:|---:|---:|"]
    for env, name in specs.items():
        refs = posetsearch.load_spec(name).reference_structures
        levels = refs["paper_q"]
        words = ["{" + ", ".join(level) + "}" for level in levels]
        if len(levels) > 1 and len(levels[-1]) > 4:  # Humanoid's arms and trunk: no wide table
            words[-1] = "the rest"
        answer = " > ".join(words)
        cells = []
        for u in ("q", "sigma"):
            mine = [r for r in rows if r["env"] == env and r["estimator"] == u]
            for column in ("paper_exact", "paper_top"):
                n = sum(r[column] == "True" for r in mine)
                cells.append(f"{n} of {len(mine)}" if mine else "-")
        lines.append(f"| {env} | {answer} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def stop_rules_block() -> str:
    """Each robot's replay of stop rules (``results/replay/stop_rules_<env>.md``), under a
    heading of its own."""
    parts = []
    for path in sorted((RESULTS / "replay").glob("stop_rules_*.md")):
        text = path.read_text(encoding="utf-8")
        env = path.stem.removeprefix("stop_rules_")
        body = re.sub(r"(?m)^## ", "#### ", _without_title(text))
        parts.append(f"### {env}\n\n{body}")
    return "\n".join(parts) if parts else "Not measured yet."


def joint_live_claims() -> str:
    """One sentence per robot from the live joint-rule records (``table5-joint/table5.csv``):
    how many new seeds gave the paper's answer (Humanoid-v5: the legs alone on top), their
    median stage-1 steps and how many were firm."""
    import csv
    import statistics

    path = RESULTS / "table5-joint" / "table5.csv"
    if not path.exists():
        return "No live runs recorded yet."
    with path.open(encoding="utf-8", newline="") as fh:
        rows = list(csv.DictReader(fh))
    lines = []
    for env in sorted({r["env"] for r in rows}):
        mine = [r for r in rows if r["env"] == env]
        if env == "Humanoid-v5":
            good = sum(set(_top(r)) <= LEGS and any("knee" in m for m in _top(r)) for r in mine)
            goal = "the legs alone on top"
        else:
            good = sum(r["paper_exact"] == "True" for r in mine)
            goal = "the paper's answer"
        steps = statistics.median(int(r["steps"]) for r in mine)
        firm = sum(r["firm"] == "True" for r in mine)
        seeds = ", ".join(r["seed"] for r in mine)
        lines.append(
            f"- **{env}** (seeds {seeds}): {goal} in {good} of {len(mine)}, median "
            f"{steps:,.0f} stage-1 steps (all runs), firm in {firm} of {len(mine)}."
        )
    return "\n".join(lines)


LEGS = {"right_knee", "left_knee", "right_hip_y", "left_hip_y"}


def _top(row: dict) -> list[str]:
    """The top level's modules of a table row's ``levels`` text (``{a, b} > {c}``)."""
    first = row["levels"].split(" > ")[0].strip("{}")
    return [m.strip() for m in first.split(",")]


def recorded(name: str) -> str:
    """A tracked Markdown output, as it was written."""
    path = RESULTS / name
    return path.read_text(encoding="utf-8") if path.exists() else "Not measured yet."


def _without_title(text: str) -> str:
    """A study's Markdown output below its ``# `` title (the page has its own headings)."""
    lines = text.splitlines()
    return "\n".join(lines[2:] if lines and lines[0].startswith("# ") else lines) + "\n"


def rendered() -> dict[Path, str]:
    """Each page's text with its measured blocks filled from the records (nothing written;
    a test checks the pages equal it)."""
    learning = learning_block()
    readme_f8, page_f8 = figure8_blocks()
    readme_1m, page_1m = figure8_blocks("figure8-1m")
    table5 = recorded("table5/table5.md")
    pages = (
        (
            ROOT / "README.md",
            {
                "learning": learning,
                "figure8": readme_f8,
                "figure8-1m": readme_1m,
                "table5-counts": table5_counts(),
                "table5-claims": table5_claims(),
            },
        ),
        (
            ROOT / "docs" / "reproducing.md",
            {
                "learning": learning,
                "figure8": page_f8,
                "table5-counts": table5_counts(),
                "table5": _without_title(table5),
                "table5-first": recorded("table5/table5-2026-12-15.md"),
                "figure8-1m": page_1m,
                "stop-rules": stop_rules_block(),
                "joint-live": _without_title(recorded("table5-joint/table5.md")),
                "joint-live-claims": joint_live_claims(),
                "tables-3-4": _without_title(recorded("replay/tables_3_4.md")),
            },
        ),
        (
            ROOT / "docs" / "performance.md",
            {
                "bench": recorded("bench_train.md"),
                "threads": recorded("bench_threads.md"),
                "rounds": recorded("bench_rounds.txt"),
            },
        ),
    )
    out = {}
    for path, blocks in pages:
        text = path.read_text(encoding="utf-8")
        for name, block in blocks.items():
            text = _replace(text, name, block)
        out[path] = text
    return out


def main() -> None:
    for folder in ("figure8", "figure8-1m"):
        png = RESULTS / folder / "figure8.png"
        if png.exists():
            shutil.copyfile(png, ROOT / "docs" / "images" / f"{folder}.png")
    for path, text in rendered().items():
        path.write_text(text, encoding="utf-8")
        print(f"updated {path.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
