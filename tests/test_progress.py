"""The progress bars: a queued run's clock starts when the run does."""

from __future__ import annotations

import io
import time

from rich.console import Console

from posetsearch.running.progress import TaskProgress, make_progress


def test_a_bar_counts_time_only_from_its_runs_first_step():
    progress = make_progress(Console(file=io.StringIO(), force_terminal=False))
    waiting = TaskProgress(progress, "run 2", total=100)
    time.sleep(0.2)  # the run waits for a free worker
    task = progress.tasks[waiting.task]
    assert task.elapsed is None or task.elapsed == 0
    waiting.update(10, None)
    assert task.started and task.completed == 10
    assert task.elapsed is not None and task.elapsed < 0.1  # the wait is not counted
