"""Wall time of a stage that may be interrupted and resumed on another day.

A run's own clock lives in its checkpoint (``PeriodicCheckpoint``), but a stage of several
runs on several workers has no checkpoint of its own: without this file, an inference
resumed after an interruption would count only the time since its last start.
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType

from posetsearch.running.runs import atomic_write_json

CLOCK_FILE = "stage1_clock.json"


def least_stage_seconds(run_seconds: Sequence[float], workers: int | None) -> float:
    """The least wall time a stage can have taken: each run's own (resume-proof) wall time
    ran on one of ``workers`` processes, so the stage took at least the longest run and at
    least their sum over the workers (exact, bar start-up, on one worker)."""
    if not run_seconds:
        return 0.0
    longest = max(run_seconds)
    if not workers:
        return float(longest)
    return float(max(longest, sum(run_seconds) / workers))


class StageClock:
    """Counts a stage's wall time across invocations: the running total is written to
    ``path`` every ``every`` seconds (a hand-rolled ticker: a stage waits on worker
    processes, so nothing else in it wakes up on a schedule), and a resume adds what the
    file holds. An interruption loses at most ``every`` seconds of the time before it."""

    def __init__(self, path: Path, resume: bool, earlier: float = 0.0, every: float = 15.0):
        self.path, self.every = Path(path), float(every)
        self.earlier = max(float(earlier), self._read()) if resume else 0.0
        self._started = time.monotonic()
        self._stop = threading.Event()
        self._ticker = threading.Thread(target=self._tick, name="stage-clock", daemon=True)

    def _read(self) -> float:
        try:
            return float(json.loads(self.path.read_text(encoding="utf-8"))["wall_seconds"])
        except (OSError, ValueError, TypeError, KeyError):
            return 0.0

    def seconds(self) -> float:
        """The stage's wall time so far, the invocations before a resume included."""
        return self.earlier + time.monotonic() - self._started

    def write(self) -> None:

        atomic_write_json(self.path, {"wall_seconds": round(self.seconds(), 3)})

    def _tick(self) -> None:
        while not self._stop.wait(self.every):
            # a full disk must not end the stage; the next tick tries again
            with contextlib.suppress(OSError):
                self.write()

    def __enter__(self) -> StageClock:
        self.write()
        self._ticker.start()
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self._stop.set()
        self._ticker.join()
        self.write()
