"""FastAdam (the private fused kernel, called with lists built once over one flat tensor)
against the public ``torch.optim.Adam(fused=True)``, side by side in one run.

    python benchmarks/bench_adam.py                # the Hopper-v5 paper network's parameters
    python benchmarks/bench_adam.py --repeats 9 --steps 2000

Both optimise the same parameters (a BranchingQNetwork at the paper's sizes) with the same
gradients; runs alternate between the two so that machine noise hits both alike. Prints the
median microseconds per step of each and their ratio: the figure that decides
whether the private op is worth its risk (it falls back to the public optimiser where torch
lacks it; ``tests/test_learner.py`` checks both give the same weights).
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from posetsearch.agent.adam import FastAdam
from posetsearch.agent.config import NetworkConfig
from posetsearch.agent.network import BranchingQNetwork


def network(obs_dim: int, modules: int) -> BranchingQNetwork:
    torch.manual_seed(0)
    return BranchingQNetwork(obs_dim, [17] * modules, [list(range(modules))], NetworkConfig())


def time_public(net: BranchingQNetwork, grads: list[torch.Tensor], steps: int) -> float:
    params = list(net.parameters())
    opt = torch.optim.Adam(params, lr=1e-4, fused=True)
    for p, g in zip(params, grads, strict=True):
        p.grad = g
    opt.step()  # its state made before timing, as FastAdam's first step makes its own
    start = time.perf_counter()
    for _ in range(steps):
        opt.step()
    return (time.perf_counter() - start) / steps * 1e6


def time_fast(net: BranchingQNetwork, grads: list[torch.Tensor], steps: int) -> float:
    params = list(net.parameters())
    opt = FastAdam(params, lr=1e-4)
    flat = torch.cat([g.reshape(-1) for g in grads])
    views, offset = [], 0
    for p in params:  # the gradients as views of one flat tensor, as the manual update has them
        views.append(flat[offset : offset + p.numel()].view(p.shape))
        offset += p.numel()
    opt.step(views, flat)
    start = time.perf_counter()
    for _ in range(steps):
        opt.step(views, flat)
    return (time.perf_counter() - start) / steps * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--obs-dim", type=int, default=11, help="Hopper-v5: 11")
    parser.add_argument("--modules", type=int, default=3, help="Hopper-v5: 3")
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if not hasattr(torch, "_fused_adam_"):
        raise SystemExit("this torch has no torch._fused_adam_: FastAdam uses torch.optim.Adam")
    grads = [0.01 * torch.randn_like(p) for p in network(args.obs_dim, args.modules).parameters()]
    public, fast = [], []
    for _ in range(args.repeats):
        public.append(time_public(network(args.obs_dim, args.modules), grads, args.steps))
        fast.append(time_fast(network(args.obs_dim, args.modules), grads, args.steps))
    n = sum(p.numel() for p in network(args.obs_dim, args.modules).parameters())
    pub, fst = statistics.median(public), statistics.median(fast)
    print(f"torch {torch.__version__}, {args.threads} threads, {n:,} parameters")
    print(f"torch.optim.Adam(fused=True).step  {pub:8.1f} us  (median of {args.repeats})")
    print(f"FastAdam.step (one flat tensor)     {fst:8.1f} us")
    ratio = [p / f for p, f in zip(public, fast, strict=True)]
    print(f"FastAdam is {pub / fst:.2f}x as fast (range {min(ratio):.2f}-{max(ratio):.2f})")


if __name__ == "__main__":
    main()
