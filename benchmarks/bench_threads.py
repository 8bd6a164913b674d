"""Training speed on an idle machine and beside another CPU-bound process, per thread setting.

    python benchmarks/bench_threads.py [--steps 4000] [--repeats 3] [--markdown FILE]

Each round runs ``posetsearch train specs/hopper.yaml`` (a short run in a fresh process,
warm-up 1,000 steps, no evaluation) once per setting, idle and then beside a process that
spins on one core, the settings' order rotated every round. Settings: the default
(``train.threads: null``: the run's share, fewer while cores are busy elsewhere), 1 thread,
and every core (what ``null`` meant before: torch's default). Printed: the median training
steps/s of each, and loaded / idle per setting (the goal for the default: at least 0.8x).
Run it on an otherwise idle machine; the figures are this machine's, as it was then.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def train_rate(threads: str, steps: int, out: Path) -> tuple[float, list]:
    """Training steps/s of one short run (a fresh process) and the threads it used."""
    args = [
        sys.executable,
        "-m",
        "posetsearch",
        "train",
        str(ROOT / "specs" / "hopper.yaml"),
        "--steps",
        str(steps),
        "--out",
        str(out),
        "-q",
        "--set",
        f"train.threads={threads}",
        "--set",
        "agent.learning_starts=1000",
        "--set",
        f"train.eval_every={10 * steps}",
        "--set",
        "agent.buffer_size=20000",
    ]
    subprocess.run(args, check=True, capture_output=True)
    summary = json.loads((out / "summary.json").read_text())
    return summary["steps_per_second"], summary["threads"]["chosen"]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--steps", type=int, default=4000)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--markdown", type=Path, default=None, help="also write the table here")
    args = p.parse_args()
    cores = os.cpu_count() or 1
    settings = {"default (null)": "null", "1 thread": "1", f"{cores} threads (all)": str(cores)}
    rates: dict[tuple[str, str], list[float]] = {}
    chosen: dict[tuple[str, str], list] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeats):
            names = list(settings)
            names = names[r % len(names) :] + names[: r % len(names)]
            for load in ("idle", "loaded"):
                hog = None
                if load == "loaded":
                    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"])
                    time.sleep(0.5)
                try:
                    for name in names:
                        out = Path(tmp) / f"{r}-{load}-{settings[name]}"
                        rate, used = train_rate(settings[name], args.steps, out)
                        rates.setdefault((name, load), []).append(rate)
                        chosen.setdefault((name, load), []).append(used)
                        print(f"round {r + 1} {load:<6} {name:<18} {rate:7.1f} steps/s {used}")
                finally:
                    if hog is not None:
                        hog.kill()
                        hog.wait()
    from posetsearch.running.provenance import machine_description

    head = (
        f"`python benchmarks/bench_threads.py {' '.join(sys.argv[1:])}`".replace(" `", "`")
        + f" on {time.strftime('%Y-%m-%d')}, {machine_description()}: Hopper-v5 paper network,"
        f" {args.steps:,} steps (1,000 of warm-up), median of {args.repeats} rounds; loaded: "
        "beside one process spinning on one core."
    )
    rows = [
        "| threads | idle steps/s | loaded steps/s | loaded / idle | threads chosen (loaded) |",
        "|---|---:|---:|---:|---|",
    ]
    for name in settings:
        idle = statistics.median(rates[(name, "idle")])
        loaded = statistics.median(rates[(name, "loaded")])
        used = chosen[(name, "loaded")][0]
        rows.append(
            f"| {name} | {idle:.0f} | {loaded:.0f} | {loaded / idle:.2f} | "
            f"{' -> '.join(str(n) for _, n in used) or 'fixed'} |"
        )
    default_idle = statistics.median(rates[("default (null)", "idle")])
    rows.append("")
    rows.append(
        "Default loaded / the default idle: "
        f"{statistics.median(rates[('default (null)', 'loaded')]) / default_idle:.2f} "
        "(goal: at least 0.80)."
    )
    text = "\n".join([head, "", *rows]) + "\n"
    print("\n" + text)
    if args.markdown is not None:
        from posetsearch.running.runs import atomic_write_text

        atomic_write_text(args.markdown, text)
        print(f"wrote {args.markdown}")


if __name__ == "__main__":
    main()
