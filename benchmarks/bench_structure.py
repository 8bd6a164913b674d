"""Reading and checking a structure file grows linearly with its modules.

``posetsearch show`` on files of one level of 5,000, 10,000 and 20,000 modules, each timed in
a fresh process (median of 3), with the ratio to the previous size: about 2 for a linear check,
about 4 for a quadratic one (an earlier build took 24 s at 20,000). Then ``posetsearch show``
on a chain of 20,000 modules (one per level, no edges listed: 1.7 MB that imply 2e8 edges),
which must be refused without building the implied edges: its wall time and peak resident
memory (the goal: under 2 s and 500 MB; an earlier build used over 6 GB).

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
    from posetsearch.envs.discretise import ModuleInfo
    from posetsearch.structure import build_file, from_levels

    modules = [ModuleInfo(f"m{i}", i, 3, -1.0, 1.0) for i in range(m)]
    data = build_file(from_levels([[x.name for x in modules]]), "X-v0", modules)
    path = folder / f"s{m}.json"
    path.write_text(json.dumps(data.model_dump(mode="json")))
    return path


def write_chain(folder: Path, m: int) -> Path:
    data = json.loads(write_file(folder, 3).read_text())
    data["modules"] = [
        {"name": f"m{i}", "index": i, "bins": 3, "low": -1.0, "high": 1.0} for i in range(m)
    ]
    data["levels"] = [[f"m{i}"] for i in range(m)]
    data["edges"] = []
    path = folder / f"chain{m}.json"
    path.write_text(json.dumps(data))
    return path


def show_cli(path: Path) -> tuple[float, float, int]:
    """Wall seconds, peak resident MB and exit code of ``posetsearch show PATH``."""
    import resource

    start = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "posetsearch", "show", str(path)], capture_output=True
    )
    seconds = time.perf_counter() - start
    peak_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss  # the largest child so far
    return seconds, peak_kb / 1024, proc.returncode


def time_show(path: Path) -> float:
    code = (
        "from posetsearch.structure.render import render_structure; "
        f"render_structure({str(path)!r})"
    )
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
        chain = write_chain(Path(tmp), 20_000)
        runs = [show_cli(chain) for _ in range(3)]
        seconds = statistics.median(r[0] for r in runs)
        print(
            f"chain of 20,000 modules ({chain.stat().st_size / 1e6:.1f} MB, no edges): "
            f"posetsearch show exits {runs[0][2]} in {seconds:.2f} s (median of 3, with the "
            f"import), peak resident {max(r[1] for r in runs):.0f} MB"
        )


if __name__ == "__main__":
    main()
