"""The one-minute first run: wall time of ``posetsearch infer specs/tiny.yaml`` in a fresh
process (imports, numba's DTW from its cache, stage 1, clustering, the figures), median of
``--repeats``, each into a new folder. The goal: under 60 s on a 2-core machine.

    python benchmarks/bench_first_run.py --repeats 3
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import date
from pathlib import Path

from posetsearch.running.provenance import machine_description


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    if args.repeats < 1:
        parser.error("--repeats must be at least 1")
    seconds, answers = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeats):
            out = Path(tmp) / f"run{i}"
            start = time.perf_counter()
            subprocess.run(
                [sys.executable, "-m", "posetsearch", "infer", "tiny", "--out", str(out), "-q"],
                check=True,
                capture_output=True,
            )
            seconds.append(time.perf_counter() - start)
            data = json.loads((out / "structure.json").read_text())
            answers.append(" > ".join("{" + ", ".join(lv) + "}" for lv in data["levels"]))
    print(
        f"posetsearch infer specs/tiny.yaml: median {statistics.median(seconds):.1f} s "
        f"(runs {', '.join(f'{s:.1f}' for s in seconds)}), structure {answers[0]}"
        f"{'' if len(set(answers)) == 1 else ' (runs differ: ' + '; '.join(answers) + ')'}; "
        f"{date.today().isoformat()}, {machine_description()}"
    )


if __name__ == "__main__":
    main()
