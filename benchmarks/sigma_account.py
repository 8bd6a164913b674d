"""Why u_sigma finds no order: the measured account, from u_sigma inferences' records.

    python benchmarks/sigma_account.py benchmarks/results/table5/Hopper-v5/sigma/seed_11
    python benchmarks/sigma_account.py FOLDER [FOLDER ...] --window 0.17 0.83 --out account.md

A module's u_sigma is the spread (std) of its noisy layers' weight sigmas, which all start
equal. Under Adam, a parameter whose gradient is mostly noise moves by about ``lr`` per update
in a random direction, so after ``U`` updates the sigmas of one layer have spread by about
``lr * sqrt(U)``, the same for every module: a diffusion that carries no order. What can tell
modules apart is what is not diffusion: sigmas that never get a gradient (their hidden unit
never fires, or their input is always zero) keep their initial value, and drift. For each
inference folder (``infer``'s output, or its record) this prints, per module:

- u_sigma at the end of the runs (the mean over each run's last 10% of episodes, then over
  runs) and its range over runs;
- ``lr * sqrt(U)`` with ``U`` the run's updates (steps after ``agent.learning_starts``; the
  mean over runs), and the ratio of the two (per run, then the mean): near 1, diffusion
  accounts for the level;
- the fraction of the module's hidden units that never fired over the last episode, and of
  its sigma entries still at their initial value (the probe's ``dead_units.csv``);

then the spread of the modules' end levels (max - min over their mean), the same over the
episode window ``--window`` (fractions of each run: the authors' Walker2d window is 0.17-0.83),
and how many runs put the same module lowest and highest; last, ``torch.optim.Adam`` on
pure-noise gradients beside ``lr * sqrt(U)``, the diffusion alone. ``--lengths 1000 2000 ...``
adds, per folder, the structure the spec's own clustering infers from only the first L
episodes of every run (stage 1 as if it had stopped there), with the spread and the
separation statistic it reports: whether a longer stage 1 (the authors ran Hopper for 4000
episodes) would have told the modules apart. Reads the records; trains no agent.
"""

from __future__ import annotations

import argparse
import csv
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import yaml

END = 0.1  # the last fraction of a run's episodes that makes its end level


def _read_csv(path: Path) -> tuple[list[str], np.ndarray]:
    with path.open(encoding="utf-8", newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.array(rows[1:], dtype=np.float64).reshape(len(rows) - 1, len(rows[0]))


def _tail(values: np.ndarray, fraction: float = END) -> np.ndarray:
    """Mean over the last ``fraction`` of the rows (at least one)."""
    n = max(1, int(round(len(values) * fraction)))
    return values[-n:].mean(axis=0)


def _window(values: np.ndarray, start: float, end: float) -> np.ndarray:
    lo, hi = int(len(values) * start), max(int(len(values) * start) + 1, int(len(values) * end))
    return values[lo:hi].mean(axis=0)


def _spread(levels: np.ndarray) -> float:
    return float((levels.max() - levels.min()) / abs(levels.mean()))


def adam_on_noise(lr: float, updates: int, size: int = 4096, seed: int = 0) -> float:
    """The spread that ``torch.optim.Adam`` gives ``size`` equal parameters after ``updates``
    steps on pure-noise gradients (the diffusion alone, to set beside ``lr * sqrt(U)``)."""
    import torch

    g = torch.Generator().manual_seed(seed)
    w = torch.nn.Parameter(torch.zeros(size))
    opt = torch.optim.Adam([w], lr=lr)
    for _ in range(updates):
        w.grad = torch.randn(size, generator=g)
        opt.step()
    return float(w.detach().std(correction=0))


def diffusion_check(lr: float) -> str:
    cells = [
        f"{u:,} updates: {adam_on_noise(lr, u):.5f} against {lr * np.sqrt(u):.5f}"
        for u in (5_000, 20_000)
    ]
    return (
        f"The diffusion alone (`torch.optim.Adam`, lr {lr:g}, 4,096 equal parameters, "
        "pure-noise gradients), std after " + "; ".join(cells) + " (lr sqrt(U))."
    )


def account(folder: Path, window: tuple[float, float]) -> str:
    """The account of one u_sigma inference folder, as Markdown."""
    spec = yaml.safe_load((folder / "spec.resolved.yaml").read_text(encoding="utf-8"))
    if spec.get("probe", {}).get("estimator") != "sigma":
        raise SystemExit(f"{folder}: not a u_sigma inference (probe.estimator is not sigma)")
    lr, starts = float(spec["agent"]["lr"]), int(spec["agent"]["learning_starts"])
    runs = sorted((folder / "traces").glob("run_*"))
    if not runs:
        raise SystemExit(f"{folder}: no traces/run_*/ (an inference folder or its record)")
    names: list[str] = []
    end_levels, window_levels, dead, at_init, diffusion, steps = [], [], [], [], [], []
    for run in runs:
        header, series = _read_csv(run / "series.csv")
        names = header[3:]
        u = series[:, 3:]
        end_levels.append(_tail(u))
        window_levels.append(_window(u, *window))
        steps.append(int(series[-1, 1]))
        diffusion.append(lr * np.sqrt(max(0, steps[-1] - starts)))
        dead_path = run / "dead_units.csv"
        if dead_path.exists():
            dead_header, counts = _read_csv(dead_path)
            last = dict(zip(dead_header, counts[-1], strict=True))
            dead.append([last[f"{n}_dead"] for n in names])
            at_init.append([last[f"{n}_sigma_at_init"] for n in names])
    end = np.array(end_levels)
    mean_end = end.mean(axis=0)
    predicted = float(np.mean(diffusion))
    ratios = (end / np.array(diffusion)[:, None]).mean(axis=0)  # per run, then over runs
    lines = [
        f"### {folder}",
        "",
        f"{spec['env']['id']}, seed {spec.get('seed')}, {len(runs)} runs, "
        f"{min(steps):,}-{max(steps):,} steps; lr {lr:g}, updates from step {starts:,}; "
        f"network.module_bias {spec.get('network', {}).get('module_bias', True)}.",
        "",
        "| module | u_sigma at end | over runs | lr sqrt(U) | ratio | dead units | "
        "sigmas at init |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for j, name in enumerate(names):
        d = f"{np.mean([r[j] for r in dead]):.2f}" if dead else "-"
        a = f"{np.mean([r[j] for r in at_init]):.3f}" if at_init else "-"
        lines.append(
            f"| {name} | {mean_end[j]:.5f} | {end[:, j].min():.5f}-{end[:, j].max():.5f} | "
            f"{predicted:.5f} | {ratios[j]:.2f} | {d} | {a} |"
        )
    lowest = [names[int(np.argmin(r))] for r in end]
    highest = [names[int(np.argmax(r))] for r in end]
    top_low = max(set(lowest), key=lowest.count)
    top_high = max(set(highest), key=highest.count)
    lines += [
        "",
        f"Spread of the modules' end levels (max - min over their mean): "
        f"{_spread(mean_end):.4f}; over episodes {window[0]:g}-{window[1]:g} of each run: "
        f"{_spread(np.array(window_levels).mean(axis=0)):.4f} (`cluster.min_spread` is 0.01). "
        f"Lowest at the end: {top_low} in {lowest.count(top_low)} of {len(runs)} runs; "
        f"highest: {top_high} in {highest.count(top_high)} of {len(runs)}.",
        "",
    ]
    return "\n".join(lines)


def by_length(folder: Path, lengths: list[int], sets: Sequence[str] = ()) -> str:
    """The structure inferred from the first L episodes of every run, for each L, as Markdown
    (``sets``: spec overrides for the clustering, e.g. ``cluster.separation=replicates``)."""
    from posetsearch.clustering.cluster import infer_from_runs
    from posetsearch.probing.run_files import read_series
    from posetsearch.running.records import clustered_spec

    spec = clustered_spec(folder, sets)
    runs = sorted((folder / "traces").glob("run_*"))
    with (runs[0] / "series.csv").open(encoding="utf-8", newline="") as fh:
        names = next(csv.reader(fh))[3:]  # episode, step, return, u per module
    # each run read once, as infer reads it: its steps row, then one row per module
    read = [read_series(run / "series.csv", ["step", *names]) for run in runs]
    steps, series = [r[0] for r in read], [r[1:] for r in read]
    shortest = min(u.shape[1] for u in series)
    lines = [
        f"Inferred from the first L episodes of each of the {len(runs)} runs "
        f"(the spec's clustering{''.join(', ' + x for x in sets)}; cluster.separation "
        f"{spec.cluster.separation}; the shortest run has {shortest:,} episodes):",
        "",
        "| L episodes | steps (mean over runs) | levels (top first) | spread | rule |",
        "|---:|---:|---|---:|---|",
    ]
    for length in lengths:
        if length > shortest:
            lines.append(f"| {length:,} | - | (a run has only {shortest:,} episodes) | | |")
            continue
        found = infer_from_runs(
            [u[:, :length] for u in series], spec.cluster, spec.seed, spec.highest_u_on_top
        )[0]
        levels = " > ".join(
            "{" + ", ".join(names[i] for i in level) + "}" for level in found.levels
        )
        mean_steps = np.mean([s[length - 1] for s in steps])
        lines.append(
            f"| {length:,} | {mean_steps:,.0f} | {levels} | {found.spread:.4f} | {found.rule} |"
        )
    return "\n".join([*lines, ""])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", type=Path, help="u_sigma inference folders")
    parser.add_argument(
        "--window",
        nargs=2,
        type=float,
        default=(0.17, 0.83),
        metavar=("START", "END"),
        help="an episode window as fractions of each run (default: the authors' Walker2d one)",
    )
    parser.add_argument(
        "--lengths",
        nargs="+",
        type=int,
        default=[],
        metavar="L",
        help="also infer each folder's structure from the first L episodes of every run",
    )
    parser.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="PATH=VALUE",
        help="a spec override for the --lengths re-inference (cluster.separation=replicates)",
    )
    parser.add_argument("--out", type=Path, default=None, help="also write the account here")
    args = parser.parse_args(argv)
    if any(length < 2 for length in args.lengths):
        parser.error("--lengths: each L must be at least 2 episodes")
    if not 0 <= args.window[0] < args.window[1] <= 1:
        parser.error("--window: need 0 <= START < END <= 1")
    for folder in args.folders:
        if not (folder / "spec.resolved.yaml").is_file():
            parser.error(f"{folder}: no spec.resolved.yaml (not an inference folder or record)")
    from posetsearch.errors import PosetsearchError

    try:
        text = "\n".join(
            account(folder, tuple(args.window))
            + (("\n" + by_length(folder, args.lengths, args.sets)) if args.lengths else "")
            for folder in args.folders
        )
    except PosetsearchError as exc:  # a bad --set, or a record's spec no longer valid
        print(f"error: {exc}", file=sys.stderr)
        return 2
    lrs = sorted(
        {
            float(yaml.safe_load((f / "spec.resolved.yaml").read_text())["agent"]["lr"])
            for f in args.folders
        }
    )
    text += "\n" + "\n\n".join(diffusion_check(lr) for lr in lrs) + "\n"
    print(text)
    if args.out is not None:
        args.out.write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
