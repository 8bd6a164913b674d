"""Replay memory for Humanoid-v5 (348-dim observations, 17 modules) at capacity 1,000,000.

    python benchmarks/bench_replay_memory.py

Prints posetsearch's ring (every observation stored once, uint8 actions) beside the plain
layout a user would write (obs and next_obs float32, int64 actions, float32 reward and done),
measured by allocating both and touching every page (resident memory, not a formula).
Goal: at most 1.6 GB.
"""

from __future__ import annotations

import subprocess
import sys

CAPACITY, OBS, MODULES = 1_000_000, 348, 17

CHILD = """
import resource, sys
import numpy as np
from posetsearch.agent.replay import ReplayBuffer  # imports (torch) before measuring
kind = sys.argv[1]
cap, obs, m = {cap}, {obs}, {m}
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
if kind == "posetsearch":
    buf = ReplayBuffer(cap, obs, m, seed=0)
    arrays = [buf.obs, buf.actions, buf.outcomes, buf.starts]
else:
    arrays = [np.zeros((cap, obs), np.float32), np.zeros((cap, obs), np.float32),
              np.zeros((cap, m), np.int64), np.zeros(cap, np.float32), np.zeros(cap, np.float32)]
for a in arrays:
    a.fill(1)  # touch every page
after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print((after - before) * 1024, sum(a.nbytes for a in arrays))
"""


def measure(kind: str) -> tuple[int, int]:
    code = CHILD.format(cap=CAPACITY, obs=OBS, m=MODULES)
    out = subprocess.run(
        [sys.executable, "-c", code, kind], capture_output=True, text=True, check=True
    ).stdout.split()
    return int(out[0]), int(out[1])


def main() -> None:
    # measured in child processes, so each starts from a clean slate
    rows = [(kind, *measure(kind)) for kind in ("plain", "posetsearch")]
    plain_rss = rows[0][1]
    print(f"Humanoid-v5 replay at capacity {CAPACITY:,} ({OBS}-dim obs, {MODULES} modules)")
    print(f"{'layout':<14}{'resident GB':>13}{'array GB':>10}{'x plain':>9}")
    for kind, rss, nbytes in rows:
        print(f"{kind:<14}{rss / 1e9:>13.3f}{nbytes / 1e9:>10.3f}{rss / plain_rss:>9.2f}")
    ok = rows[1][1] <= 1.6e9
    print(f"goal <= 1.6 GB: {'met' if ok else 'NOT met'}")


if __name__ == "__main__":
    main()
