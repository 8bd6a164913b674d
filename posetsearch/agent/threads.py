"""How many torch threads a run uses when the spec leaves it open (``train.threads: null``).

Why: the math library's threads spin while they wait for work. On a machine where another
process keeps a core busy, two spinning threads fight it for that core and a run slows down
several times over (``benchmarks/bench_threads.py`` measures it), while one thread would run
at nearly its idle speed. So a run takes at most its share of the cores (the cap: the cores
split among the workers of one command) and no more than the cores other processes leave
free, measured from the kernel's CPU counters (``/proc/stat``) minus this process's own time
over the same interval. It looks again every ``every`` seconds (at episode ends) and
changes the count when the other load changes. Where the counters cannot be read (not
Linux), it keeps the cap.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field

import torch


def _cpu_counters(path: str = "/proc/stat") -> tuple[float, float] | None:
    """(busy, total) jiffies over every core since boot, or None where the file is missing
    or its first line is not the kernel's ``cpu`` line of numbers (the caller keeps the cap)."""
    try:
        with open(path, encoding="ascii") as f:
            fields = f.readline().split()
    except (OSError, UnicodeDecodeError):
        return None
    if len(fields) < 8 or fields[0] != "cpu":
        return None
    try:
        values = [float(v) for v in fields[1:8]]  # user nice system idle iowait irq softirq
    except ValueError:
        return None
    if not all(math.isfinite(v) and v >= 0 for v in values):
        return None
    total = sum(values)
    return total - values[3] - values[4], total


def _own_cpu_seconds() -> float:
    """This process's CPU time (all its threads), user and system."""
    t = os.times()
    return t.user + t.system


@dataclass
class Sample:
    """The counters at one moment, to measure the load between two moments."""

    busy: float
    total: float
    own: float
    wall: float

    @classmethod
    def now(cls) -> Sample | None:
        counters = _cpu_counters()
        if counters is None:
            return None
        return cls(counters[0], counters[1], _own_cpu_seconds(), time.monotonic())


def busy_elsewhere(start: Sample, end: Sample, cores: int) -> float:
    """Cores kept busy by other processes between two samples (0 to ``cores``)."""
    span = end.total - start.total
    if span <= 0:
        return 0.0
    all_busy = cores * (end.busy - start.busy) / span  # cores busy, this process included
    wall = end.wall - start.wall
    own = (end.own - start.own) / wall if wall > 0 else 0.0
    return min(float(cores), max(0.0, all_busy - own))


def threads_for(cap: int, cores: int, busy: float) -> int:
    """At most ``cap`` threads, and no more than the cores the others leave free (rounded:
    a process that takes 40% of a core leaves it to us), at least one."""
    free = math.floor(cores - busy + 0.5)
    return max(1, min(cap, free))


@dataclass
class ThreadChooser:
    """Sets torch's thread count from the load and keeps what it chose (``changes``)."""

    cap: int
    every: float = 10.0
    cores: int = field(default_factory=lambda: os.cpu_count() or 1)
    threads: int = 0
    busy: float | None = None
    changes: list[tuple[int, int]] = field(default_factory=list)  # (step, threads)
    _last: Sample | None = None

    def __post_init__(self) -> None:
        self.cap = max(1, min(self.cap, self.cores))
        self._last = Sample.now()

    def start(self, step: int, min_span: float = 0.1) -> int:
        """Choose at the start of a run, over the time since construction or the last choice
        (at least ``min_span`` s); the count is set again even where it has not changed."""
        self.threads = 0  # a run after another (evaluation between them) sets it anew
        if self._last is not None:
            wait = min_span - (time.monotonic() - self._last.wall)
            if wait > 0:
                time.sleep(wait)
        return self._choose(step)

    def check(self, step: int) -> None:
        """Choose again if ``every`` seconds have passed since the last choice."""
        if self._last is not None and time.monotonic() - self._last.wall >= self.every:
            self._choose(step)

    def _choose(self, step: int) -> int:
        now = Sample.now()
        if now is None or self._last is None:
            threads = self.cap
        else:
            self.busy = busy_elsewhere(self._last, now, self.cores)
            threads = threads_for(self.cap, self.cores, self.busy)
        self._last = now
        if threads != self.threads:
            torch.set_num_threads(threads)
            self.threads = threads
            self.changes.append((step, threads))
        return threads

    def describe(self) -> str:
        """What it chose and why, for a run's log."""
        seen = "" if self.busy is None else f", {self.busy:.1f} of {self.cores} busy elsewhere"
        return f"{self.threads} torch thread(s) (train.threads: null; at most {self.cap}{seen})"
