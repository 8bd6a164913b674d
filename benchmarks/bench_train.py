"""Training speed at the paper setting, measured side by side in one run.

    python benchmarks/bench_train.py                 # Hopper-v5, Walker2d-v5, Humanoid-v5
    python benchmarks/bench_train.py --envs Hopper-v5 --steps 1500 --repeats 3

For each environment (17 bins, trunk 512-256, module hidden 128, batch 64, one update per
env step, 2 threads) it prints the median steps/s over blocks of:
1. posetsearch's Trainer, parallel and a 3-level structure, with each update engine
   (``agent.engine``: manual, the hand-written passes; autograd, the reference) and the
   noisy network (u_sigma's stage 1) with each, and the autograd update under
   ``torch.compile`` (``agent.compile: inductor``; leave it out with ``--no-compile``);
2. a plain reference a user would write by hand: an nn.ModuleList of heads looped in
   Python, a replay that stores next observations too, separate forward passes;
3. the update-only rate of both against this CPU's compute limit (FLOPs per update over
   measured matmul FLOP/s).
Every implementation is built once per repeat and then run in blocks (``--block`` steps), one
block of each per round, the order rotated every round; "x plain" is the median over rounds
of a block's rate over the plain reference's block of the same round, and the range column
gives those ratios' quartiles. On a shared machine whose speed drifts by tens of percent
within minutes, pairing blocks seconds apart keeps the drift out of the ratio.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from posetsearch.envs.make import resolve_modules
from posetsearch.spec import ActionsSpec, Spec
from posetsearch.structure import from_levels, parallel

BINS, TRUNK, HIDDEN, BATCH = 17, (512, 256), 128, 64


# --- the plain reference -------------------------------------------------------------------
class PlainBranchingQ(nn.Module):
    def __init__(self, obs_dim: int, m: int):
        super().__init__()
        self.trunk = nn.Sequential(
            nn.Linear(obs_dim, TRUNK[0]), nn.ReLU(), nn.Linear(TRUNK[0], TRUNK[1]), nn.ReLU()
        )
        self.heads = nn.ModuleList(
            nn.Sequential(nn.Linear(TRUNK[1], HIDDEN), nn.ReLU(), nn.Linear(HIDDEN, BINS))
            for _ in range(m)
        )

    def forward(self, x):
        h = self.trunk(x)
        return torch.stack([head(h) for head in self.heads], dim=1)


class PlainReplay:
    def __init__(self, cap, obs_dim, m):
        self.o = np.zeros((cap, obs_dim), np.float32)
        self.o2 = np.zeros((cap, obs_dim), np.float32)
        self.a = np.zeros((cap, m), np.int64)
        self.r = np.zeros(cap, np.float32)
        self.d = np.zeros(cap, np.float32)
        self.n, self.i, self.cap = 0, 0, cap

    def add(self, o, a, r, o2, d):
        self.o[self.i], self.a[self.i], self.r[self.i], self.o2[self.i], self.d[self.i] = (
            o,
            a,
            r,
            o2,
            d,
        )
        self.i = (self.i + 1) % self.cap
        self.n = min(self.n + 1, self.cap)

    def sample(self, b):
        idx = np.random.randint(0, self.n, b)
        t = torch.as_tensor
        return t(self.o[idx]), t(self.a[idx]), t(self.r[idx]), t(self.o2[idx]), t(self.d[idx])


class PlainAgent:
    def __init__(self, env):
        obs_dim, self.m = env.observation_space.shape[0], env.action_space.shape[0]
        self.q = PlainBranchingQ(obs_dim, self.m)
        self.qt = PlainBranchingQ(obs_dim, self.m)
        self.qt.load_state_dict(self.q.state_dict())
        self.opt = torch.optim.Adam(self.q.parameters(), lr=1e-4)
        self.buf = PlainReplay(100_000, obs_dim, self.m)
        self.low, self.high = env.action_space.low, env.action_space.high
        self.env = env

    def act(self, o, eps=0.1):
        with torch.no_grad():
            a = self.q(torch.as_tensor(o, dtype=torch.float32)[None])[0].argmax(-1).numpy()
        rnd = np.random.rand(self.m) < eps
        a[rnd] = np.random.randint(0, BINS, rnd.sum())
        return a

    def update(self):
        o, a, r, o2, d = self.buf.sample(BATCH)
        q = self.q(o).gather(-1, a[..., None]).squeeze(-1)
        with torch.no_grad():
            a2 = self.q(o2).argmax(-1, keepdim=True)
            y = r[:, None] + 0.99 * (1 - d[:, None]) * self.qt(o2).gather(-1, a2).squeeze(-1)
        loss = ((q - y) ** 2).mean()
        self.opt.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(self.q.parameters(), 10.0)
        self.opt.step()

    def start(self) -> None:
        self.obs, _ = self.env.reset(seed=0)
        self.t = 0

    def steps(self, n: int) -> float:
        """``n`` more steps from where the last call stopped; returns their steps/s."""
        env, o = self.env, self.obs
        start = time.perf_counter()
        for _ in range(n):
            a = self.act(o)
            cont = self.low + (self.high - self.low) * a / (BINS - 1)
            o2, r, term, trunc, _ = env.step(cont)
            self.buf.add(o, a, r, o2, float(term))
            if self.t >= 200:
                self.update()
            self.t += 1
            o = o2
            if term or trunc:
                o, _ = env.reset()
        self.obs = o
        return n / (time.perf_counter() - start)


# --- posetsearch ----------------------------------------------------------------------------
def make_trainer(
    env_id: str, levels, engine: str = "manual", algorithm: str = "ddqn", compile: str = "none"
):
    from posetsearch.agent.trainer import Trainer
    from posetsearch.planning.trainer_plan import plan_trainer

    spec = Spec.model_validate(
        {
            "name": "bench",
            "env": {"id": env_id},
            "device": "cpu",
            "agent": {
                "learning_starts": 200,
                "buffer_size": 100_000,
                "engine": engine,
                "algorithm": algorithm,
                "compile": compile,
            },
        }
    )
    env = gym.make(env_id)
    modules = resolve_modules(env, ActionsSpec())
    names = [m.name for m in modules]
    structure = parallel(names) if levels is None else from_levels(levels(names))
    return Trainer(plan_trainer(spec, modules, structure, seed=0))


def three_levels(names):
    k = len(names)
    return [
        names[: max(1, k // 3)],
        names[max(1, k // 3) : max(2, 2 * k // 3)],
        names[max(2, 2 * k // 3) :],
    ]


class Implementation:
    """One row of the table: a steps/s block and an update-only block, each continuing where
    the last one stopped."""

    def __init__(self, env_id: str, variant: tuple | None) -> None:
        if variant is None:  # the plain reference
            self.agent = PlainAgent(gym.make(env_id))
            self.agent.start()
        else:
            levels, engine, algorithm, compile = variant
            self.trainer = make_trainer(env_id, levels, engine, algorithm, compile)

    def steps(self, n: int) -> float:
        if hasattr(self, "agent"):
            return self.agent.steps(n)
        t0 = time.perf_counter()
        self.trainer.run(n)
        return n / (time.perf_counter() - t0)

    def updates(self, n: int) -> float:
        if hasattr(self, "agent"):
            update = self.agent.update
        else:
            learner, buffer = self.trainer.learner, self.trainer.buffer

            def update() -> None:
                learner.update(buffer.sample(BATCH))

        t0 = time.perf_counter()
        for _ in range(n):
            update()
        return n / (time.perf_counter() - t0)


def interleaved(impls: dict, measure: str, n: int, rounds: int) -> dict[str, list[float]]:
    """``rounds`` rounds of one ``n``-step (or ``n``-update) block per implementation, the
    order rotated every round: a slow spell of the machine hits every implementation of a
    round alike, so the ratio within a round measures the implementations, not the moment."""
    rates: dict[str, list[float]] = {label: [] for label in impls}
    labels = list(impls)
    for r in range(rounds):
        shift = r % len(labels)
        for label in labels[shift:] + labels[:shift]:
            rates[label].append(getattr(impls[label], measure)(n))
    return rates


def flops_per_update(obs_dim: int, m: int) -> float:
    """Matmul FLOPs of one update: forward on s (B), s' online and target (2B), backward
    of the s pass (~2x its forward)."""
    macs = obs_dim * TRUNK[0] + TRUNK[0] * TRUNK[1] + m * (TRUNK[1] * HIDDEN + HIDDEN * BINS)
    per_sample_fwd = 2 * macs
    return BATCH * per_sample_fwd * (1 + 2 + 2)


def matmul_flops() -> float:
    a, b = torch.randn(1024, 1024), torch.randn(1024, 1024)
    for _ in range(3):
        a @ b
    times = []
    for _ in range(10):
        t0 = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - t0)
    return 2 * 1024**3 / statistics.median(times)


def positive(text: str) -> int:
    """An argparse type: a whole number above zero (argparse names the flag on refusal)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} is not above zero")
    return value


#: the implementations' names on the docs' Performance page
DOC_LABELS = {
    "plain": "plain reference",
    "parallel": "manual, parallel",
    "parallel autograd": "autograd, parallel",
    "3 levels": "manual, 3 levels",
    "3 levels autograd": "autograd, 3 levels",
    "noisy parallel": "noisy, manual",
    "noisy parallel autograd": "noisy, autograd",
    "parallel autograd+inductor": "autograd + inductor, parallel",
}


def write_markdown(path: Path, rows: list[str], threads: int, peak: float) -> None:
    """The table as the docs show it, headed by what produced it."""
    from posetsearch.running.provenance import machine_description
    from posetsearch.running.runs import atomic_write_text

    command = "python benchmarks/bench_train.py " + " ".join(sys.argv[1:])
    head = (
        f"`{command.strip()}` on {time.strftime('%Y-%m-%d')}, {machine_description()}, torch "
        f"{torch.__version__}, {threads} threads, flush-denormal on for both sides, matmul peak "
        f"{peak / 1e9:.0f} GFLOP/s. Every implementation runs in interleaved blocks, one block "
        'of each per round, the order rotated every round; "x plain" is the median over '
        "rounds of a block's steps/s over the plain reference's block of the same round, the "
        "quartiles those ratios' quartiles; % of FLOP peak is the update-only rate x matmul "
        "FLOPs per update over the measured matmul FLOP/s."
    )
    table = [
        "| env | implementation | steps/s | x plain | quartiles | updates/s | % of FLOP peak |",
        "|---|---|---:|---:|---:|---:|---:|",
        *rows,
    ]
    atomic_write_text(path, "\n".join([head, "", *table]) + "\n")
    print(f"wrote {path}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--envs", nargs="+", default=["Hopper-v5", "Walker2d-v5", "Humanoid-v5"])
    p.add_argument("--steps", type=positive, default=2000)
    p.add_argument("--warm", type=int, default=500)
    p.add_argument(
        "--repeats", type=positive, default=3, help="fresh builds of every implementation"
    )
    p.add_argument(
        "--block", type=positive, default=250, help="steps per block; --steps is split into blocks"
    )
    p.add_argument("--threads", type=positive, default=2)
    p.add_argument(
        "--no-compile",
        action="store_true",
        help="leave out the torch.compile row (its first update compiles for ~15 s)",
    )
    p.add_argument(
        "--markdown",
        type=Path,
        default=None,
        help="also write the table as Markdown (with the command, date and machine) to this "
        "file, e.g. benchmarks/results/bench_train.md, which benchmarks/update_docs.py puts "
        "on the docs' Performance page",
    )
    args = p.parse_args()
    for env_id in args.envs:
        try:
            gym.spec(env_id)
        except gym.error.Error as err:
            p.error(f"--envs: {err}")
    torch.set_num_threads(args.threads)
    # posetsearch's Trainer flushes denormals (process-wide); set it for both sides so the
    # ratio measures the implementations, not that setting.
    torch.set_flush_denormal(True)
    peak = matmul_flops()
    print(
        f"torch {torch.__version__}, {args.threads} threads, flush-denormal on, "
        f"matmul peak {peak / 1e9:.0f} GFLOP/s"
    )
    print(
        f"{args.steps} measured steps per repeat after {args.warm} warm-up steps, in blocks of "
        f"{args.block}, {args.repeats} repeats\n"
    )
    header = (
        f"{'env':<13}{'implementation':<38}{'steps/s':>9}{'x plain':>9}{'range':>12}"
        f"{'upd/s':>8}{'% peak':>8}"
    )
    print(header)
    print("-" * len(header))
    md_rows: list[str] = []
    for env_id in args.envs:
        env = gym.make(env_id)
        obs_dim, m = env.observation_space.shape[0], env.action_space.shape[0]
        fl = flops_per_update(obs_dim, m)
        variants = {
            "parallel": (None, "manual", "ddqn", "none"),
            "parallel autograd": (None, "autograd", "ddqn", "none"),
            "3 levels": (three_levels, "manual", "ddqn", "none"),
            "3 levels autograd": (three_levels, "autograd", "ddqn", "none"),
            "noisy parallel": (None, "manual", "noisy-ddqn", "none"),
            "noisy parallel autograd": (None, "autograd", "noisy-ddqn", "none"),
        }
        if not args.no_compile:
            variants["parallel autograd+inductor"] = (None, "autograd", "ddqn", "inductor")
        rates: dict[str, list[float]] = {"plain": [], **{k: [] for k in variants}}
        upd: dict[str, list[float]] = {"plain": [], **{k: [] for k in variants}}
        paired: dict[str, list[float]] = {k: [] for k in variants}
        for _ in range(args.repeats):
            torch.manual_seed(0)
            impls = {"plain": Implementation(env_id, None)}
            impls |= {label: Implementation(env_id, v) for label, v in variants.items()}
            for impl in impls.values():
                impl.steps(args.warm)
            rounds = max(1, args.steps // args.block)
            block = interleaved(impls, "steps", args.block, rounds)
            for label in variants:
                paired[label] += [a / p for a, p in zip(block[label], block["plain"], strict=True)]
            for label, r in block.items():
                rates[label] += r
            for label, u in interleaved(impls, "updates", 100, 5).items():
                upd[label] += u
            del impls
        for label in rates:
            name = "plain reference" if label == "plain" else f"posetsearch {label}"
            r = statistics.median(rates[label])
            u = statistics.median(upd[label])
            if label == "plain":
                ratio, spread = "1.00", ""
            else:
                q1, med, q3 = statistics.quantiles(paired[label], n=4, method="inclusive")
                ratio, spread = f"{med:.2f}", f"{q1:.2f}-{q3:.2f}"
            print(
                f"{env_id:<13}{name:<38}{r:>9.0f}{ratio:>9}{spread:>12}{u:>8.0f}"
                f"{100 * u * fl / peak:>7.1f}%"
            )
            md_rows.append(
                f"| {env_id} | {DOC_LABELS.get(label, name)} | {r:.0f} | {ratio} | {spread} | "
                f"{u:.0f} | {100 * u * fl / peak:.1f}% |"
            )
    if args.markdown is not None:
        write_markdown(args.markdown, md_rows, args.threads, peak)
    print(
        "\nx plain: median over blocks of a block's steps/s over the plain reference's block "
        "in the same round; range: their quartiles"
    )
    print("% peak: update-only rate x matmul FLOPs per update / measured matmul FLOP/s")


if __name__ == "__main__":
    main()
