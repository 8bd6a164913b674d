"""Would training K seeds in lockstep (one batched product per layer) pay on this machine?

    python benchmarks/bench_batched_products.py [--members 3] [--threads 1 2]

Lockstep training stacks the K members' weights and runs each layer as one batched product
(``torch.bmm``) instead of K products. That saves Python and dispatch work per product; it
pays only where the products themselves are not already running at the machine's speed.
This measures, for the update's products at the paper's Hopper-v5 sizes (batch 64: the
online pass over ``2B + 1`` rows, the trunk 512-256, three modules of 128 units), K
separate ``torch.mm`` against one ``torch.bmm`` of K, forward and the two backward products
(the gradient sent down and the weight gradient), side by side in one process, alternating,
median of ``--rounds``. A ratio above 1 means the batched product is faster.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

# (rows, inputs, outputs) of the update's largest products on Hopper-v5's paper network
SHAPES = {
    "trunk 2 (online s, s', acting)": (129, 512, 256),
    "first module layer": (129, 256, 384),
    "trunk 1 (11 inputs)": (129, 11, 512),
    "trunk 2 backward (64 rows)": (64, 512, 256),
}


def per_call_us(fn, calls: int) -> float:
    start = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - start) / calls * 1e6


def product_cases(x: list, w: list, g: list) -> dict:
    """Per part of a layer's update, (K separate products, one batched product)."""
    X, W, G = torch.stack(x), torch.stack(w), torch.stack(g)
    return {
        "forward": (
            lambda: [a @ b for a, b in zip(x, w, strict=True)],
            lambda: torch.bmm(X, W),
        ),
        "grad down": (
            lambda: [a @ b.T for a, b in zip(g, w, strict=True)],
            lambda: torch.bmm(G, W.transpose(1, 2)),
        ),
        "weight grad": (
            lambda: [a.T @ b for a, b in zip(x, g, strict=True)],
            lambda: torch.bmm(X.transpose(1, 2), G),
        ),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--members", type=int, default=3)
    p.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    p.add_argument("--rounds", type=int, default=15)
    p.add_argument("--calls", type=int, default=100)
    args = p.parse_args()
    k = args.members
    print(f"torch {torch.__version__}; {k} members; median of {args.rounds} rounds")
    print(f"{'threads':>7}  {'product':<44}{'K x mm us':>10}{'bmm us':>9}{'mm / bmm':>9}")
    for threads in args.threads:
        torch.set_num_threads(threads)
        for name, (n, i, o) in SHAPES.items():
            x = [torch.randn(n, i) for _ in range(k)]
            w = [torch.randn(i, o) for _ in range(k)]
            g = [torch.randn(n, o) for _ in range(k)]
            cases = product_cases(x, w, g)
            for part, (separate, batched) in cases.items():
                for fn in (separate, batched):  # warm-up
                    per_call_us(fn, 10)
                ratios, mm, bmm = [], [], []
                for r in range(args.rounds):
                    order = (separate, batched) if r % 2 == 0 else (batched, separate)
                    times = {fn: per_call_us(fn, args.calls) for fn in order}
                    mm.append(times[separate])
                    bmm.append(times[batched])
                    ratios.append(times[separate] / times[batched])
                print(
                    f"{threads:>7}  {name + ', ' + part:<44}{statistics.median(mm):>10.0f}"
                    f"{statistics.median(bmm):>9.0f}{statistics.median(ratios):>9.2f}"
                )


if __name__ == "__main__":
    main()
