"""Reading and checking a structure file grows linearly with its modules.

``posetsearch show`` on files of one level of 5,000, 10,000 and 20,000 modules, each timed in
a fresh process (median of 3), with the ratio to the previous size: about 2 for a linear check,
about 4 for a quadratic one (an earlier build took 24 s at 20,000).

    python benchmarks/bench_structure.py
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def write_file(folder: Path, m: int) -> Path:
    from posetsearch.envs.make import ModuleInfo
    from posetsearch.structure import build_file, from_levels

    modules = [ModuleInfo(f"m{i}", i, 3, -1.0, 1.0) for i in range(m)]
    data = build_file(from_levels([[x.name for x in modules]]), "X-v0", modules)
    path = folder / f"s{m}.json"
    path.write_text(json.dumps(data.model_dump(mode="json")))
    return path


def time_show(path: Path) -> float:
    code = f"from posetsearch.render import render_structure; render_structure({str(path)!r})"
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], check=True)
    return time.perf_counter() - start


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        base = time_show(write_file(Path(tmp), 3))  # import time, subtracted below
        previous = None
        for m in (5_000, 10_000, 20_000):
            path = write_file(Path(tmp), m)
            seconds = statistics.median(time_show(path) for _ in range(3)) - base
            ratio = f"  x{seconds / previous:.2f} of the half size" if previous else ""
            print(f"{m:>6} modules: {seconds:.3f} s beyond the import{ratio}")
            previous = seconds


if __name__ == "__main__":
    main()
