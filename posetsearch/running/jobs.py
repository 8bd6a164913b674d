"""What every executor shares: a :class:`Job` (a top-level function with plain-data
arguments), the :class:`Executor` protocol that runs jobs, and the driver's helpers (whether
an optional package is installed, Ctrl-C turned into a flag while it waits). A module of its
own so that the local and the Ray executor, and the progress bars, import it without
importing each other.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol


@dataclass(frozen=True)
class Job:
    """One unit of work: ``fn(payload, progress)``; ``label`` and ``total`` (steps) draw its
    progress bar (no bar when ``total`` is 0)."""

    label: str
    fn: Callable[[dict[str, Any], Any], Any]
    payload: dict[str, Any]
    total: int = 0


class Executor(Protocol):
    kind: str

    def run(
        self,
        jobs: Sequence[Job],
        on_done: Callable[[Job, Any], None] | None = None,
        poll: Callable[[], None] | None = None,
    ) -> list[Any]:
        """Run every job; ``on_done`` is called as each finishes (any order), ``poll`` about
        every half second while they run (a driver's own progress); the results come back in
        job order."""
        ...

    def session(self) -> contextlib.AbstractContextManager[Any]:
        """A context in which several ``run`` calls share what starting jobs costs (the local
        executor's worker pool)."""
        ...


@contextlib.contextmanager
def interrupt_as_flag():
    """While the driver waits for its jobs, Ctrl-C sets a flag that its loop turns into
    KeyboardInterrupt at a safe point: raised wherever the signal lands, it can land inside
    ``concurrent.futures`` while the main thread holds a future's lock, and the pool's thread
    then waits on that lock at exit for ever (seen once in the suite as a ``tune`` that never
    ended). Outside the main thread (no signals there) Ctrl-C is left as it is."""
    if threading.current_thread() is not threading.main_thread():
        yield lambda: False
        return
    seen: list[bool] = []
    previous = signal.signal(signal.SIGINT, lambda *_: seen.append(True))
    try:
        yield lambda: bool(seen)
    finally:
        signal.signal(signal.SIGINT, previous)
