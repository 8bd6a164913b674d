"""Learning quality beside a peer: posetsearch's parallel learner and Tianshou 2.x's BDQN,
trained at the same settings, evaluated at the same fixed steps.

    python benchmarks/bench_learning.py --steps 100000 --seeds 3
    python benchmarks/bench_learning.py --out DIR        # re-run: finished runs are kept

Both sides take their settings from one shipped spec (default ``hopper``): the network
(trunk, module hidden layers, bins), batch, buffer, lr, gamma, target period (env steps; one
update per env step on both sides, so it is the same count of updates), warm-up (uniformly
random actions, no updates, for ``agent.learning_starts`` steps) and the per-module epsilon
schedule. Tianshou's side is its own ``BDQN`` algorithm with the parallel
``StructuredBranchingNet`` of ``examples/tianshou_adapter.py`` (no dueling value head, like
ours), and two settings made to match ours, since Tianshou's defaults differ:

- exploration per module: Tianshou's epsilon replaces the whole action vector with
  probability eps; the paper's authors (and posetsearch) explore each module on its own, so
  this script's policy subclass draws one coin per module;
- the eps schedule is set before every step from the spec's points.

What stays Tianshou's own, and is named in the output: its target is the mean over branches
of the next-state Double-DQN values (posetsearch: each module's own, ``target_reduction:
module``), its layers keep torch's default initialisation, and it clips no gradient (the
shipped specs clip at 10). Both bootstrap through time limits.

Every evaluation is ``--games`` greedy games on an evaluation env seeded ``seed +
1_000_003`` at the steps ``--every, 2 --every, ...``. Each run writes ``seeds/<side>_seed<s>.json``
into ``--out``; the table (mean and 95% bootstrap interval over seeds at every step, and the
difference with its p-value), ``learning.csv`` and ``learning.png`` are made from those files,
so a copied folder re-renders (``--render``) or continues on another machine.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import time
from datetime import date
from pathlib import Path
from typing import Any

import numpy as np

from posetsearch.running.provenance import machine_description

ROOT = Path(__file__).resolve().parents[1]
SIDES = ("posetsearch", "tianshou")


# --- the two learners ------------------------------------------------------------------------


def _posetsearch_run(
    spec_name: str, overrides: list[str], seed: int, steps: int, every: int, games: int
) -> list[tuple[int, float]]:
    from posetsearch.agent.trainer import Trainer
    from posetsearch.planning.choices import resolve_structure
    from posetsearch.planning.planner import make_plan
    from posetsearch.planning.trainer_plan import plan_trainer
    from posetsearch.spec import load_spec

    spec = load_spec(spec_name, overrides=overrides)
    plan = make_plan(spec, command="train")
    structure = resolve_structure("parallel", plan)
    trainer = Trainer(plan_trainer(spec, plan.modules, structure, seed, threads=1))
    evaluations: list[tuple[int, float]] = []

    class EvaluateAtSteps:
        def on_step(self, trainer: Any, info: Any) -> None:
            if info.step % every == 0:
                evaluations.append((info.step, trainer.evaluate(games)))

        def on_episode_end(self, trainer: Any, info: Any) -> bool:
            return False

    trainer.run(steps, [EvaluateAtSteps()])
    return evaluations


def _tianshou_run(
    spec_name: str, overrides: list[str], seed: int, steps: int, every: int, games: int
) -> list[tuple[int, float]]:
    import gymnasium as gym
    import torch
    from tianshou.algorithm import BDQN
    from tianshou.algorithm.modelfree.bdqn import BDQNPolicy
    from tianshou.algorithm.optim import AdamOptimizerFactory
    from tianshou.data import Collector, VectorReplayBuffer
    from tianshou.env import ContinuousToDiscrete, DummyVectorEnv
    from tianshou.utils.torch_utils import policy_within_training_step, torch_train_mode

    sys.path.insert(0, str(ROOT))
    from examples.tianshou_adapter import StructuredBranchingNet
    from posetsearch.agent.trainer import EpsilonSchedule
    from posetsearch.spec import load_spec

    class PerModuleEpsilonBDQNPolicy(BDQNPolicy):
        """Epsilon per branch (each module takes a random bin with probability eps)."""

        def add_exploration_noise(self, act: Any, batch: Any) -> Any:
            eps = self.eps_training if self.is_within_training_step else self.eps_inference
            if np.isclose(eps, 0.0):
                return act
            explore = np.random.rand(*act.shape) < eps
            act[explore] = np.random.randint(self.model.action_per_branch, size=act.shape)[explore]
            return act

    spec = load_spec(spec_name, overrides=overrides)
    agent, net_spec = spec.agent, spec.network
    torch.set_num_threads(1)
    torch.manual_seed(seed)
    np.random.seed(seed)
    bins = int(spec.actions.bins)
    kwargs = dict(spec.env.kwargs or {})

    def make() -> gym.Env:
        return ContinuousToDiscrete(gym.make(spec.env.id, **kwargs), bins)

    probe = make()
    m = probe.action_space.shape[0]
    structure = {
        "modules": [{"index": i, "name": f"a{i}", "bins": bins} for i in range(m)],
        "edges": [],
        "levels": [[f"a{i}" for i in range(m)]],
    }
    net = StructuredBranchingNet(
        probe.observation_space.shape[0],
        structure,
        trunk=list(net_spec.trunk),
        hidden=list(net_spec.module_hidden),
    )
    policy = PerModuleEpsilonBDQNPolicy(
        model=net, action_space=probe.action_space, eps_training=1.0, eps_inference=0.0
    )
    algorithm = BDQN(
        policy=policy,
        optim=AdamOptimizerFactory(lr=agent.lr),
        gamma=agent.gamma,
        target_update_freq=agent.target_update,
        is_double=True,
    )
    train_envs, test_envs = DummyVectorEnv([make]), DummyVectorEnv([make])
    train_envs.seed(seed)
    test_envs.seed(seed + 1_000_003)
    buffer = VectorReplayBuffer(min(agent.buffer_size, steps), 1)
    collector = Collector(algorithm, train_envs, buffer, exploration_noise=True)
    collector.reset()
    tester = Collector(algorithm, test_envs)
    schedule = EpsilonSchedule(agent.epsilon)
    evaluations: list[tuple[int, float]] = []
    # the warm-up: every module a uniform bin (eps 1 per module; Tianshou's random=True
    # collect hands the discretising wrapper float actions), no updates
    with policy_within_training_step(policy), torch_train_mode(policy):
        policy.set_eps_training(1.0)
        collector.collect(n_step=agent.learning_starts)
    step = agent.learning_starts
    while step < steps:
        chunk_end = min(steps, (step // every + 1) * every)
        with policy_within_training_step(policy), torch_train_mode(policy):
            while step < chunk_end:
                policy.set_eps_training(schedule(step))
                collector.collect(n_step=1)
                step += 1
                if step % agent.train_every == 0:
                    algorithm.update(buffer, sample_size=agent.batch_size)
        if step % every == 0:
            policy.eval()
            result = tester.collect(n_episode=games, reset_before_collect=True)
            evaluations.append((step, float(result.returns.mean())))
    return evaluations


RUNNERS = {"posetsearch": _posetsearch_run, "tianshou": _tianshou_run}


def _job(args: tuple) -> tuple[str, int, float]:
    side, spec_name, overrides, seed, steps, every, games, out = args
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    t0 = time.perf_counter()
    evaluations = RUNNERS[side](spec_name, overrides, seed, steps, every, games)
    wall = time.perf_counter() - t0
    record = {
        "side": side,
        "seed": seed,
        "steps": steps,
        "every": every,
        "games": games,
        "spec": spec_name,
        "overrides": overrides,
        "wall_seconds": round(wall, 1),
        "evaluations": [[s, r] for s, r in evaluations],
    }
    path = Path(out) / "seeds" / f"{side}_seed{seed}.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(record, indent=1), encoding="utf-8")
    tmp.replace(path)
    return side, seed, wall


# --- the report --------------------------------------------------------------------------------


def render(out: Path) -> str:
    from posetsearch.training.seed_stats import difference, interval

    records = [json.loads(p.read_text()) for p in sorted((out / "seeds").glob("*.json"))]
    if not records:
        raise SystemExit(f"{out}/seeds holds no finished run yet")
    by_side: dict[str, dict[int, dict[int, float]]] = {s: {} for s in SIDES}
    for r in records:
        by_side[r["side"]][r["seed"]] = {int(s): float(v) for s, v in r["evaluations"]}
    steps = sorted({s for side in by_side.values() for run in side.values() for s in run})
    meta = json.loads((out / "bench.json").read_text()) if (out / "bench.json").exists() else {}
    rows, table = [], []
    for step in steps:
        cells: dict[str, Any] = {}
        for side in SIDES:
            vals = [run[step] for run in by_side[side].values() if step in run]
            cells[side] = interval(vals) if vals else None
        common = sorted(
            s
            for s in by_side["posetsearch"]
            if s in by_side["tianshou"]
            and step in by_side["posetsearch"][s]
            and step in by_side["tianshou"][s]
        )
        diff = None
        if len(common) >= 2:
            diff = difference(
                [by_side["posetsearch"][s][step] for s in common],
                [by_side["tianshou"][s][step] for s in common],
                paired=False,  # same seed numbers, but the two libraries draw differently
            )
        ps, ts = cells["posetsearch"], cells["tianshou"]
        verdict = ""
        if ps and ts:
            verdict = "above" if ps.mean > ts.high else ("within" if ps.mean >= ts.low else "BELOW")
        table.append(
            f"| {step:,} | {ps.text() if ps else '-'} | {ts.text() if ts else '-'} | "
            f"{diff.text() if diff else '-'} | {verdict} |"
        )
        rows.append(
            [
                step,
                *(c.mean if c else "" for c in (ps, ts)),
                *(x for c in (ps, ts) for x in ((c.low, c.high) if c else ("", ""))),
            ]
        )
    walls = {side: [r["wall_seconds"] for r in records if r["side"] == side] for side in SIDES}
    seeds = {side: sorted(by_side[side]) for side in SIDES}
    lines = [
        f"# Learning beside a peer: posetsearch parallel vs Tianshou BDQN ({meta.get('env', '?')})",
        "",
        f"Command: `{meta.get('command', 'python benchmarks/bench_learning.py')}`; "
        f"{meta.get('date', '?')}; machine: {meta.get('machine', '?')}; torch "
        f"{meta.get('torch', '?')}, Tianshou {meta.get('tianshou', '?')}.",
        "",
        f"Settings from spec `{meta.get('spec', '?')}` "
        f"(overrides: {meta.get('overrides') or 'none'}): "
        f"{meta.get('settings', '')}. Seeds: posetsearch {seeds['posetsearch']}, Tianshou "
        f"{seeds['tianshou']}. Evaluation: {meta.get('games', '?')} greedy games every "
        f"{meta.get('every', '?'):,} steps.",
        "",
        "Tianshou's own choices kept: mean-over-branches target, torch's default init, no "
        "gradient clipping (posetsearch: per-module target, its init, the spec's clip).",
        "",
        "Mean evaluation return over seeds, [95% bootstrap interval]; the difference is "
        "posetsearch - Tianshou (unpaired permutation p-value); the last column says where "
        "posetsearch's mean lies against Tianshou's interval.",
        "",
        "| step | posetsearch | Tianshou BDQN | difference | posetsearch vs interval |",
        "|---:|---:|---:|---:|:---|",
        *table,
        "",
        "Wall seconds per run (median): "
        + ", ".join(f"{s} {np.median(w):.0f}" for s, w in walls.items() if w),
        "",
        "![learning curves](learning.png)",
    ]
    text = "\n".join(lines) + "\n"
    (out / "bench_learning.md").write_text(text, encoding="utf-8")
    header = (
        "step,posetsearch_mean,tianshou_mean,posetsearch_low,posetsearch_high,"
        "tianshou_low,tianshou_high"
    )
    (out / "learning.csv").write_text(
        header + "\n" + "\n".join(",".join(str(x) for x in r) for r in rows) + "\n",
        encoding="utf-8",
    )
    _plot(by_side, steps, meta, out / "learning.png")
    return text


def _plot(by_side: dict, steps: list[int], meta: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for side, runs in by_side.items():
        if not runs:
            continue
        xs = [s for s in steps if all(s in r for r in runs.values())]
        ys = np.array([[r[s] for s in xs] for r in runs.values()])
        line = ax.plot(xs, ys.mean(0), "o-", ms=3, label=f"{side} ({len(runs)} seeds)")[0]
        ax.fill_between(
            xs, ys.mean(0) - ys.std(0), ys.mean(0) + ys.std(0), alpha=0.2, color=line.get_color()
        )
    ax.set_xlabel("environment steps")
    ax.set_ylabel("greedy evaluation return (mean, band = std over seeds)")
    ax.set_title(
        f"parallel branching DDQN on {meta.get('env', '?')}: posetsearch vs Tianshou BDQN",
        fontsize=9,
    )
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    from posetsearch.outputs.reporting import save_figure

    save_figure(fig, path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spec", default="hopper", help="a shipped spec or a spec file")
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        help="a spec override, as the CLI's --set",
    )
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--every", type=int, default=10_000, help="evaluate every N steps")
    parser.add_argument("--games", type=int, default=10, help="greedy games per evaluation")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "learning")
    parser.add_argument("--render", action="store_true", help="only re-render from --out")
    parser.add_argument(
        "--sides",
        default=",".join(SIDES),
        help="which learners to run (comma-separated; a side already in --out/seeds is kept): "
        "e.g. posetsearch alone, with --set overrides that Tianshou's side does not read "
        "(agent.target_reduction, agent.grad_clip) and its finished runs copied in",
    )
    args = parser.parse_args()
    sides = [x for x in args.sides.split(",") if x]
    if not sides or set(sides) - set(SIDES):
        parser.error(f"--sides: choose from {', '.join(SIDES)}")
    for name in ("steps", "seeds", "every", "games", "workers"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be at least 1")
    if args.steps < args.every:
        parser.error("--steps must be at least --every (one evaluation)")
    out: Path = args.out
    if args.render:
        print(render(out))
        return
    (out / "seeds").mkdir(parents=True, exist_ok=True)
    from posetsearch.spec import load_spec

    spec = load_spec(args.spec, overrides=args.overrides)
    if args.steps <= spec.agent.learning_starts:
        parser.error(
            f"--steps must exceed the warm-up (agent.learning_starts = "
            f"{spec.agent.learning_starts})"
        )
    import tianshou
    import torch

    a, n = spec.agent, spec.network
    meta = {
        "command": "python benchmarks/bench_learning.py " + " ".join(sys.argv[1:]),
        "date": date.today().isoformat(),
        "machine": machine_description(),
        "torch": torch.__version__,
        "tianshou": tianshou.__version__,
        "env": spec.env.id,
        "spec": args.spec,
        "overrides": args.overrides,
        "every": args.every,
        "games": args.games,
        "settings": (
            f"bins {spec.actions.bins}, trunk {list(n.trunk)}, module hidden "
            f"{list(n.module_hidden)}, batch {a.batch_size}, buffer {a.buffer_size:,}, lr {a.lr}, "
            f"gamma {a.gamma}, target every {a.target_update} steps, warm-up "
            f"{a.learning_starts} steps, epsilon points {a.epsilon.points}, {args.steps:,} steps"
        ),
    }
    (out / "bench.json").write_text(json.dumps(meta, indent=1), encoding="utf-8")
    seeds = list(range(args.seeds))
    jobs = [
        (side, args.spec, args.overrides, seed, args.steps, args.every, args.games, str(out))
        for seed in seeds
        for side in sides
        if not (out / "seeds" / f"{side}_seed{seed}.json").exists()
    ]
    print(f"bench_learning: {len(jobs)} runs on {args.workers} workers into {out}", flush=True)
    with mp.get_context("spawn").Pool(min(args.workers, max(1, len(jobs)))) as pool:
        for side, seed, wall in pool.imap_unordered(_job, jobs):
            print(f"  done {side} seed {seed} in {wall:.0f} s", flush=True)
    print(render(out))


if __name__ == "__main__":
    main()
