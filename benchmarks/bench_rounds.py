"""What running stage 1 in rounds costs (``probe.stop: joint``): the same runs trained to the
same episode count without a pause, and paused every ``--every`` episodes (each round
continues from the checkpoint the last one saved, replay included), side by side.

    python benchmarks/bench_rounds.py                      # Hopper-v5, small network
    python benchmarks/bench_rounds.py --episodes 200 --every 10 --repeats 3

Rounds go through the executor ``infer`` uses: with one worker in this process; with two in
worker processes, either one pool kept for every round (``Executor.session``, as stage 1
runs them) or a new pool each round (what a round costs when the workers, their imports and
the trainer are started again every time). Prints the median wall time of each way and its
ratio to the straight run with as many workers; the series are checked equal (rounds change
no result).
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import tempfile
import time
from pathlib import Path

SPEC = {
    "name": "bench-rounds",
    "env": {"id": "Hopper-v5"},
    "network": {"trunk": [64, 64], "module_hidden": [32]},
    "agent": {"learning_starts": 500, "buffer_size": 50_000, "target_update": 500},
    "probe": {
        "runs": 2,
        "warmup_episodes": 10,
        "score_window": 10,
        "max_steps": 200_000,
        "stop": "episodes",
        "episodes": 100,
    },
    "cluster": {"smooth": 10, "length": 20},
}


def straight(plan, out: Path, workers: int) -> float:
    """Every run to the episode count in one job each."""
    from posetsearch.inference.stage1_driver import run_stage1
    from posetsearch.running.executors import make_executor

    executor = make_executor("local", workers, quiet=True, threads=1)
    t0 = time.perf_counter()
    run_stage1(plan, out, executor, threads=1, resume=False, quiet=True)
    return time.perf_counter() - t0


def in_rounds(plan, out: Path, workers: int, every: int, episodes: int, kept: bool) -> float:
    """Every run paused and continued every ``every`` episodes up to the count; ``kept``: one
    pool of workers for every round, else a new pool each round."""
    from posetsearch.probing.stage1 import finish_paused, stage1_job, stage1_payload
    from posetsearch.running.executors import make_executor
    from posetsearch.running.jobs import Job

    executor = make_executor("local", workers, quiet=True, threads=1)
    t0 = time.perf_counter()
    results = []
    with executor.session() if kept else contextlib.nullcontext():
        for pause in range(every, episodes + 1, every):
            payload = {"resume": True, "pause_at": pause}
            jobs = [
                Job(f"run {j.run}", stage1_job, stage1_payload(plan, j, out, 1, **payload), 0)
                for j in plan.probe_jobs
            ]
            results = executor.run(jobs)
    for r in results:
        finish_paused(out, r, "joint")
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--every", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    from posetsearch.planning.planner import make_plan
    from posetsearch.spec.loading import validate_spec_data

    data = {**SPEC, "probe": {**SPEC["probe"], "episodes": args.episodes}}
    plan = make_plan(validate_spec_data(data, source="bench_rounds"))
    rounds = (args.every, args.episodes)
    ways = {
        "straight, 1 worker": lambda out: straight(plan, out, 1),
        f"rounds of {args.every}, 1 worker": lambda out: in_rounds(plan, out, 1, *rounds, True),
        "straight, 2 workers": lambda out: straight(plan, out, 2),
        f"rounds of {args.every}, 2 workers, one pool": lambda out: in_rounds(
            plan, out, 2, *rounds, True
        ),
        f"rounds of {args.every}, 2 workers, a pool a round": lambda out: in_rounds(
            plan, out, 2, *rounds, False
        ),
    }
    times: dict[str, list[float]] = {name: [] for name in ways}
    for _ in range(args.repeats):
        first = None
        for name, way in ways.items():
            with tempfile.TemporaryDirectory() as folder:
                times[name].append(way(Path(folder)))
                series = [
                    (Path(folder) / "traces" / f"run_{run}" / "series.csv").read_bytes()
                    for run in range(len(plan.probe_jobs))
                ]
            first = first or series
            assert series == first, f"{name}: the series differ from the straight run's"
    med = {k: statistics.median(v) for k, v in times.items()}
    import sys
    from datetime import date

    from posetsearch.running.provenance import machine_description, source_revision

    source = source_revision() or {}
    print(
        f"python benchmarks/bench_rounds.py {' '.join(sys.argv[1:])}; {date.today()}; "
        f"{machine_description()}; commit {source.get('commit', 'unknown')[:12]}"
        f"{' (with uncommitted changes)' if source.get('dirty') else ''}"
    )
    print(
        f"{len(plan.probe_jobs)} Hopper-v5 runs of {args.episodes} episodes, median of "
        f"{args.repeats} (series equal in every way and repeat):"
    )
    for k, v in med.items():
        print(f"  {k:<44} {v:7.1f} s")
    for name in list(ways)[1:]:
        if name.startswith("straight"):
            continue
        base = "straight, 1 worker" if "1 worker" in name else "straight, 2 workers"
        print(f"  {name} / {base}: {med[name] / med[base]:.2f}")


if __name__ == "__main__":
    main()
