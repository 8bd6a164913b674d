"""Progress of jobs that run elsewhere (worker processes, Ray tasks): each job sends
``(index, step, return)`` updates through a queue, and the driver draws one bar per job."""

from __future__ import annotations

import queue as queue_mod
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

from posetsearch.running.progress import TaskProgress, make_progress

if TYPE_CHECKING:
    from posetsearch.running.jobs import Job


class _Episode:
    def __init__(self, ret: float) -> None:
        self.ret = ret


class QueueProgress:
    """A job's progress sent to the driver through a queue (``put((index, step, ret))``)."""

    def __init__(self, q: Any, index: int) -> None:
        self.q, self.index = q, index

    def update(self, step: int, episode: Any) -> None:
        self.q.put((self.index, step, None if episode is None else float(episode.ret)))


class Bars:
    """The driver's progress bars, one per job, fed by ``(index, step, ret)`` updates."""

    def __init__(self, jobs: Sequence[Job], quiet: bool) -> None:
        self.progress = None
        self.bars: dict[int, Any] = {}
        if quiet:
            return

        self.progress = make_progress()
        self.bars = {
            i: TaskProgress(self.progress, job.label, job.total)
            for i, job in enumerate(jobs)
            if job.total
        }

    def __enter__(self) -> Bars:
        if self.progress is not None:
            self.progress.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        if self.progress is not None:
            self.progress.__exit__(*exc)

    def update(self, index: int, step: int, ret: float | None) -> None:
        if index in self.bars:
            self.bars[index].update(step, None if ret is None else _Episode(ret))

    def drain(self, get: Callable[[float], Any], timeout: float) -> None:
        """Apply every update ``get`` yields until it raises ``queue.Empty`` (or the wait
        ``timeout`` ends)."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                index, step, ret = get(max(0.0, deadline - time.monotonic()))
            except (queue_mod.Empty, EOFError, OSError):
                return
            self.update(index, step, ret)
