"""What TensorBoard logging costs: training steps/s with and without ``log.tensorboard``.

Hopper-v5 at the paper's network sizes, the same seed, trained in one process with the
logger on and off in alternation (so both see the same machine load); prints the median
steps/s of each and their ratio. Goal: logging costs at most 2% (ratio >= 0.98).

    python benchmarks/bench_logging.py [--steps 4000] [--repeats 5]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
from pathlib import Path


def steps_per_second(spec, modules, steps: int, log_dir: Path | None) -> float:
    from posetsearch.agent.trainer import Trainer
    from posetsearch.structure import parallel
    from posetsearch.tensorboard_log import TensorBoardLogger
    from posetsearch.trainer_plan import plan_trainer

    names = [m.name for m in modules]
    trainer = Trainer(plan_trainer(spec, modules, parallel(names), seed=0, threads=1))
    trainer.run(1500, [])  # past learning_starts: every measured step updates
    loggers = [] if log_dir is None else [TensorBoardLogger(log_dir, names, spec.log.every)]
    stats = trainer.run(steps, loggers)
    for logger in loggers:
        logger.close()
    return steps / stats.train_seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    from posetsearch.planner import make_plan
    from posetsearch.spec import load_spec

    spec = load_spec("hopper", ["agent.learning_starts=1000"])
    modules = make_plan(spec).modules
    off, on = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeats):
            off.append(steps_per_second(spec, modules, args.steps, None))
            on.append(steps_per_second(spec, modules, args.steps, Path(tmp) / f"r{i}"))
    a, b = statistics.median(off), statistics.median(on)
    print(f"Hopper-v5, paper sizes, {args.steps} steps x {args.repeats} (median steps/s):")
    print(f"  without logging {a:8.1f}")
    print(f"  with TensorBoard {b:7.1f}   ratio {b / a:.3f} (goal >= 0.98)")


if __name__ == "__main__":
    main()
