"""One draw of a noisy network's factorised noise against a draw per layer, side by side.

    python benchmarks/bench_noise.py

``BranchingQNetwork.reset_noise`` fills every noisy layer's noise buffers (views of one flat
tensor) with one ``randn`` and one ``sign(x) sqrt(|x|)``; the per-layer path is each layer's
own ``reset_noise``, what the network did before. Paper network (17 bins, trunk 512-256,
module hidden 128), one thread, Hopper-v5 (3 modules) and Humanoid-v5 (17); the median of 7
repeats of 500 draws each, the two paths alternating.
"""

from __future__ import annotations

import statistics
import time

import torch

from posetsearch.agent.network import BranchingQNetwork, Dense, SoftmaxRows


def per_layer(net: BranchingQNetwork, g: torch.Generator) -> None:
    for module in net.modules():
        if isinstance(module, Dense | SoftmaxRows):
            module.reset_noise(g)


def one_draw(net: BranchingQNetwork, g: torch.Generator) -> None:
    net.reset_noise(g)


def us_per_draw(draw, net: BranchingQNetwork, n: int = 500) -> float:
    g = torch.Generator().manual_seed(0)
    t0 = time.perf_counter()
    for _ in range(n):
        draw(net, g)
    return (time.perf_counter() - t0) / n * 1e6


def main() -> None:
    torch.set_num_threads(1)
    print(f"torch {torch.__version__}, 1 thread, median of 7 x 500 draws per network\n")
    print(f"{'env':<13}{'noisy layers':>13}{'per layer us':>14}{'one draw us':>13}{'ratio':>8}")
    for env, obs_dim, m in [("Hopper-v5", 11, 3), ("Humanoid-v5", 348, 17)]:
        net = BranchingQNetwork(obs_dim, [17] * m, [list(range(m))], noisy=True)
        layers = sum(1 for x in net.modules() if isinstance(x, Dense | SoftmaxRows) and x.noisy)
        for draw in (per_layer, one_draw):  # warm up both
            us_per_draw(draw, net, 50)
        times: dict[str, list[float]] = {"per_layer": [], "one_draw": []}
        for _ in range(7):
            times["per_layer"].append(us_per_draw(per_layer, net))
            times["one_draw"].append(us_per_draw(one_draw, net))
        a, b = (statistics.median(times[k]) for k in ("per_layer", "one_draw"))
        print(f"{env:<13}{layers:>13}{a:>14.1f}{b:>13.1f}{a / b:>7.2f}x")


if __name__ == "__main__":
    main()
