"""What the training loop's recording callbacks cost: steps/s with and without them.

``--what tensorboard``: ``log.tensorboard``'s logger. ``--what dead-units``: stage 1's
dead-unit probe beside the u_q probe, against the u_q probe alone (one forward pass over
each episode's observations at its end). Hopper-v5 at the paper's network sizes, the same
seed, trained in one process with the callback on and off in alternation (so both see the
same machine load); prints the median steps/s of each and their ratio. Goal: at most 2%
(ratio >= 0.98).

    python benchmarks/bench_logging.py [--what tensorboard|dead-units] [--steps 4000]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
from pathlib import Path


def steps_per_second(spec, modules, steps: int, callbacks) -> float:
    """Training steps/s past the warm-up with ``callbacks(names)`` attached."""
    from posetsearch.agent.trainer import Trainer
    from posetsearch.planning.trainer_plan import plan_trainer
    from posetsearch.structure import parallel

    names = [m.name for m in modules]
    trainer = Trainer(plan_trainer(spec, modules, parallel(names), seed=0, threads=1))
    trainer.run(1500, [])  # past learning_starts: every measured step updates
    attached = callbacks(names)
    stats = trainer.run(steps, attached)
    for cb in attached:
        cb.close()
    return steps / stats.train_seconds


def cases(what: str, tmp: Path, every: int):
    """(without, with): each a function of the module names to the callbacks."""
    if what == "tensorboard":
        from posetsearch.outputs.tensorboard_log import TensorBoardLogger

        runs = iter(range(10**6))
        return (
            lambda names: [],
            lambda names: [TensorBoardLogger(tmp / f"r{next(runs)}", names, every)],
        )
    from posetsearch.probing.dead_units import DeadUnitProbe
    from posetsearch.probing.probes import UncertaintyProbe

    return (
        lambda names: [UncertaintyProbe("q", names)],
        lambda names: [UncertaintyProbe("q", names), DeadUnitProbe(names, None)],
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--what", choices=["tensorboard", "dead-units"], default="tensorboard")
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    from posetsearch.planning.planner import make_plan
    from posetsearch.spec import load_spec

    spec = load_spec("hopper", overrides=["agent.learning_starts=1000"])
    modules = make_plan(spec).modules
    off, on = [], []
    with tempfile.TemporaryDirectory() as tmp:
        without, with_it = cases(args.what, Path(tmp), spec.log.every)
        for _ in range(args.repeats):
            off.append(steps_per_second(spec, modules, args.steps, without))
            on.append(steps_per_second(spec, modules, args.steps, with_it))
    a, b = statistics.median(off), statistics.median(on)
    print(f"Hopper-v5, paper sizes, {args.steps} steps x {args.repeats} (median steps/s):")
    print(f"  without {args.what:<12} {a:8.1f}")
    print(f"  with {args.what:<15} {b:8.1f}   ratio {b / a:.3f} (goal >= 0.98)")


if __name__ == "__main__":
    main()
