"""Progress display for long runs: a rich bar with steps/s, ETA and the latest return."""

from __future__ import annotations

from typing import Any, Protocol

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)


def make_progress(console: Console | None = None) -> Progress:
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[rate]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        TextColumn("{task.fields[status]}"),
        console=console or Console(stderr=True),
        transient=False,
    )


class ProgressReporter(Protocol):
    """What the training loop reports to: ``update(step, episode_info_or_None)`` after every
    step (the episode's info when one has just ended)."""

    def update(self, step: int, episode: Any) -> None: ...


class TaskProgress:
    """Adapter the training loop calls: ``update(step, episode_info_or_None)``. The bar's
    clock starts at its first update, so a run that waits for a free worker does not count
    the wait as its own time."""

    def __init__(self, progress: Progress, description: str, total: int, start: int = 0) -> None:
        self.progress = progress
        self.task = progress.add_task(description, total=total, rate="", status="", start=False)
        self.start = start
        self.last_return: float | None = None
        self.extra = ""

    def update(self, step: int, episode: Any) -> None:
        if episode is not None:
            self.last_return = episode.ret
        task = self.progress.tasks[self.task]
        if not task.started:
            self.progress.start_task(self.task)
        speed = task.speed
        status = f"ep return {self.last_return:9.1f}" if self.last_return is not None else ""
        if self.extra:
            status = f"{status}  {self.extra}"
        self.progress.update(
            self.task,
            completed=step - self.start,
            rate=f"{speed:6.0f} steps/s" if speed else "",
            status=status,
        )
