"""One way to run independent jobs (a stage-1 run, a compare run, a tune worker): locally in
worker processes, or as tasks on a Ray cluster.

A :class:`Job` is a top-level function with plain-data arguments, called as
``fn(payload, progress)`` where ``progress`` has ``update(step, episode_or_None)``; it writes
only under ``payload["out"]`` and returns plain data. Every command builds its jobs and hands
them to :func:`make_executor`'s executor, which runs them, draws one progress bar per job and
returns the results in job order.

Ray (``pip install 'posetsearch[ray]'``): each job is a task asking for ``threads`` CPUs (and
one GPU when the spec's device is CUDA). Where the driver's out folder is visible to the task
(a shared filesystem, or one machine), the task writes there; otherwise it writes into a
temporary folder on its node and returns the files, which the driver writes into the out
folder. The driver tells the two apart by a marker file it writes into the out folder before
submitting (``POSETSEARCH_RAY_TRANSFER=always`` makes every task return its files). A task
whose worker or node dies is retried (``RAY_MAX_RETRIES`` times, default
3), and on a shared filesystem continues from its last checkpoint: jobs are always resumable.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from multiprocessing.managers import SyncManager
from typing import Any, Literal

from posetsearch.envs.mujoco_messages import quiet_worker_warnings
from posetsearch.errors import PosetsearchError
from posetsearch.optional import is_installed
from posetsearch.running.job_progress import Bars, QueueProgress
from posetsearch.running.jobs import Executor, Job, interrupt_as_flag
from posetsearch.running.processes import die_with_parent
from posetsearch.running.ray_executor import RayExecutor, probe_address

ExecutorKind = Literal["local", "ray"]


@dataclass(frozen=True)
class ExecutorKindInfo:
    """What an executor needs from a command: whether its jobs run on this machine's cores
    (so a command splits them among its workers) and what it needs installed."""

    name: str
    on_this_machine: bool
    needs: str | None = None  # the pip extra it needs, said when it is missing

    def job_threads(self, spec_threads: int | None, workers: int) -> int:
        """Each job's torch threads: the spec's, else this machine's cores split among the
        workers, or 1 on a cluster (a Ray task asks for that many CPUs there)."""
        if spec_threads:
            return spec_threads
        if not self.on_this_machine:
            return 1
        return max(1, (os.cpu_count() or 1) // max(1, workers))

    def where(self, workers: int) -> str:
        """Where a command's jobs run, for its first line."""
        return f"on {workers} worker(s)" if self.on_this_machine else f"on {self.name.title()}"


#: every executor, by the name ``--executor`` and the spec's ``executor`` take (the spec's
#: field lists the same names; a test keeps them equal)
EXECUTORS: dict[str, ExecutorKindInfo] = {
    "local": ExecutorKindInfo("local", on_this_machine=True),
    "ray": ExecutorKindInfo("ray", on_this_machine=False, needs="ray"),
}
KINDS: tuple[str, ...] = tuple(EXECUTORS)


def check_installed(name: str, where: str) -> ExecutorKindInfo:
    """The executor ``name`` names, refused (at ``where``) when what it needs is missing."""
    kind = executor_kind(name)
    if kind.needs and not is_installed(kind.needs):
        raise PosetsearchError(
            f"the {kind.name} executor needs {kind.needs}: pip install 'posetsearch[{kind.needs}]'",
            where=where,
        )
    return kind


def executor_kind(name: str) -> ExecutorKindInfo:
    """The executor ``name`` names, or a clear error listing the known ones."""
    if name not in EXECUTORS:
        raise PosetsearchError(
            f"unknown executor {name!r}; choose one of {', '.join(KINDS)}", where="--executor"
        )
    return EXECUTORS[name]


# --- local -------------------------------------------------------------------------------------


def _local_entry(job: Job, q: Any, index: int) -> Any:
    """A pool worker's entry point: the job with its progress going to the driver."""

    quiet_worker_warnings()
    return job.fn(job.payload, QueueProgress(q, index) if q is not None else None)


class LocalExecutor:
    """Worker processes on this machine (spawned; each dies with the driver); one worker
    runs the jobs in this process unless ``processes`` (a job that must not share the
    driver's process, e.g. a tune worker the driver watches and can interrupt)."""

    kind = "local"

    def __init__(
        self, workers: int, quiet: bool = False, where: str = "--out", processes: bool = False
    ) -> None:
        self.workers, self.quiet, self.where = max(1, int(workers)), quiet, where
        self.processes = processes
        self._kept: tuple[Any, Any, ProcessPoolExecutor] | None = None  # session()'s

    def _start_pool(self, size: int) -> tuple[Any, Any, ProcessPoolExecutor]:
        """A progress manager (its queue, None when quiet) and a pool of ``size`` workers."""

        # spawned, not forked: a forked manager would inherit the folder lock's descriptor and
        # hold it after this process died; both it and the workers die with this process
        spawn = mp.get_context("spawn")
        manager = SyncManager(ctx=spawn)
        manager.start(die_with_parent, (os.getpid(),))
        q = manager.Queue() if not self.quiet else None
        pool = ProcessPoolExecutor(
            size, mp_context=spawn, initializer=die_with_parent, initargs=(os.getpid(),)
        )
        return manager, q, pool

    @contextlib.contextmanager
    def session(self):
        """One pool of workers for every ``run`` inside: a command that runs its jobs in
        rounds (stage 1 under ``probe.stop: joint``) starts the workers, and their imports,
        once rather than every round."""
        if self._kept is not None or (self.workers == 1 and not self.processes):
            yield self
            return
        manager, q, pool = self._start_pool(self.workers)
        self._kept = (manager, q, pool)
        try:
            with _stopped_on_interrupt(pool):
                yield self
        finally:
            self._kept = None
            manager.shutdown()

    def run(
        self,
        jobs: Sequence[Job],
        on_done: Callable[[Job, Any], None] | None = None,
        poll: Callable[[], None] | None = None,
    ) -> list[Any]:
        if not jobs:
            return []
        if self.workers == 1 and not self.processes:
            return self._in_process(jobs, on_done)
        kept = self._kept is not None
        manager, q, pool_ = self._kept or self._start_pool(min(self.workers, len(jobs)))
        results: list[Any] = [None] * len(jobs)
        try:
            with (
                Bars(jobs, self.quiet) as bars,
                contextlib.nullcontext(pool_) if kept else _stopped_on_interrupt(pool_) as pool,
                interrupt_as_flag() as interrupted,
            ):
                futures = {pool.submit(_local_entry, job, q, i): i for i, job in enumerate(jobs)}
                pending = set(futures)
                while pending:
                    if q is not None:
                        bars.drain(lambda t: q.get(timeout=t), 0.5)
                    else:
                        time.sleep(0.2 if poll is None else 0.5)
                    if interrupted():
                        raise KeyboardInterrupt
                    if poll is not None:
                        poll()
                    for future in [f for f in pending if f.done()]:
                        pending.discard(future)
                        i = futures[future]
                        results[i] = future.result()
                        if on_done is not None:
                            on_done(jobs[i], results[i])
                if q is not None:
                    bars.drain(lambda t: q.get(timeout=t), 0.0)
        except BrokenProcessPool:
            raise PosetsearchError(
                "a worker process died (killed, or out of memory) before its job finished; "
                "finished jobs and the others' last checkpoints are kept: run the same command "
                "again (with --resume where it has one)",
                where=self.where,
            ) from None
        finally:
            if not kept:
                manager.shutdown()
        return results

    def _in_process(
        self, jobs: Sequence[Job], on_done: Callable[[Job, Any], None] | None
    ) -> list[Any]:
        results = []
        with Bars(jobs, self.quiet) as bars:
            for i, job in enumerate(jobs):
                bar = bars.bars.get(i)
                results.append(job.fn(job.payload, bar))
                if on_done is not None:
                    on_done(job, results[-1])
        return results


@contextlib.contextmanager
def _stopped_on_interrupt(pool: ProcessPoolExecutor):
    """The pool, shut down on the way out; on Ctrl-C or an error its running jobs are
    terminated instead of awaited (``concurrent.futures`` joins its workers at exit, so a
    job that hangs would hold the command open). The pool's workers are the children this
    process starts after entering (``multiprocessing.active_children`` is public; the
    pool's own list of processes is not)."""
    before = set(mp.active_children())
    try:
        yield pool
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        for child in set(mp.active_children()) - before:
            child.terminate()
        raise
    pool.shutdown(wait=True)


# --- Ray ---------------------------------------------------------------------------------------


def preflight(executor: str, address: str | None) -> None:
    """What an executor needs, checked before a command writes anything: Ray installed, and
    something answering at its address (the local executor needs nothing)."""
    kind = executor_kind(executor)
    if kind.needs and not is_installed(kind.needs):
        raise PosetsearchError(
            f"the {kind.name} executor needs {kind.needs}: pip install 'posetsearch[{kind.needs}]'",
            where="--executor",
        )
    if kind.on_this_machine:
        return

    address = address or os.environ.get("RAY_ADDRESS")
    if address:
        probe_address(address)


def make_executor(
    kind: str,
    workers: int,
    quiet: bool = False,
    address: str | None = None,
    threads: int = 1,
    device: str = "cpu",
    where: str = "--out",
    processes: bool = False,
) -> Executor:
    """The executor ``--executor`` names: ``local`` (``workers`` processes; with one worker
    in this process unless ``processes``) or ``ray`` (each job asks for ``threads`` CPUs,
    and a GPU when ``device`` is CUDA)."""
    if kind == "local":
        return LocalExecutor(workers, quiet, where, processes)
    if kind == "ray":
        gpus = 1.0 if device == "cuda" else 0.0

        return RayExecutor(address, threads, gpus, quiet, where)
    executor_kind(kind)  # names the known ones
    raise AssertionError(f"executor {kind!r} is registered but not built here")
