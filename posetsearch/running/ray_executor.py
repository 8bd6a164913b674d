"""Ray tasks as an executor: each job is a task asking for ``threads`` CPUs (and a GPU on
CUDA), with the address probed before Ray is asked (``--ray-address`` where nothing answers
fails fast and names it).

Why apart from the local executor: only this module needs Ray, an optional extra."""

from __future__ import annotations

import contextlib
import math
import os
import secrets
import socket
import tempfile
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from types import ModuleType
from typing import Any

from posetsearch.envs.mujoco_messages import quiet_worker_warnings
from posetsearch.errors import PosetsearchError
from posetsearch.optional import is_installed, optional_import
from posetsearch.running.job_progress import Bars, QueueProgress
from posetsearch.running.jobs import Job, interrupt_as_flag
from posetsearch.running.runs import atomic_write_bytes


def _ray_entry(job: Job, q: Any, index: int, marker: str | None) -> dict[str, Any]:
    """A Ray task: the job in the driver's out folder when this node sees it (``marker``
    exists there), else in a local temporary folder whose files are returned."""

    quiet_worker_warnings()
    payload = dict(job.payload)
    out = Path(payload["out"]) if "out" in payload else None
    shared = out is None or marker is None or (out.parent / marker).exists()
    payload["resume"] = True  # a retried task continues from its last checkpoint
    progress = QueueProgress(q, index) if q is not None else None
    if shared:
        return {"result": job.fn(payload, progress), "files": None}
    with tempfile.TemporaryDirectory(prefix="posetsearch-") as tmp:
        payload["out"] = str(Path(tmp) / out.name)
        result = job.fn(payload, progress)
        files = {
            str(p.relative_to(payload["out"])): p.read_bytes()
            for p in Path(payload["out"]).rglob("*")
            if p.is_file()
        }
    return {"result": _repath(result, payload["out"], str(out)), "files": files}


def _repath(value: Any, old: str, new: str) -> Any:
    """``value`` with the temporary folder in its strings replaced by the driver's."""
    if isinstance(value, str):
        return value.replace(old, new)
    if isinstance(value, dict):
        return {k: _repath(v, old, new) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return type(value)(_repath(v, old, new) for v in value)
    return value


def _ray(module: str = "ray") -> ModuleType:
    return optional_import(
        module,
        message="the ray executor needs Ray: pip install 'posetsearch[ray]'",
        where="--executor",
    )


def ray_available() -> bool:
    """Whether Ray imports here (the ``ray`` extra)."""
    return is_installed("ray")


PROBE_SECONDS = 10.0  # a cluster's head answers a TCP connect in milliseconds
PROBE_SECONDS_VARIABLE = "POSETSEARCH_RAY_PROBE_SECONDS"  # a slow link may need longer


def probe_seconds() -> float:
    """How long the address probe waits: ``POSETSEARCH_RAY_PROBE_SECONDS``, else 10 s."""

    text = os.environ.get(PROBE_SECONDS_VARIABLE)
    if text is None:
        return PROBE_SECONDS
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value) or value <= 0:
        raise PosetsearchError(
            f"{text!r}: expected a number of seconds above 0", where=PROBE_SECONDS_VARIABLE
        )
    return value


def probe_address(address: str, timeout: float | None = None) -> None:
    """Refuse a Ray address where nothing answers, within ``timeout`` seconds, before Ray
    tries: Ray's own client retries a closed port for tens of seconds (or reports it as an
    authentication failure) and can wait on an unknown host past SIGTERM. ``timeout``
    defaults to :func:`probe_seconds`. The connect runs
    in a thread so that the wait stays interruptible (Ctrl-C ends it at once); ``auto`` and
    ``local`` name no host and are left to Ray."""

    timeout = probe_seconds() if timeout is None else timeout
    text = address.removeprefix("ray://")
    if text in ("auto", "local", ""):
        return
    host, _, port_text = text.rpartition(":")
    if not host:
        host, port_text = text, "6379"  # Ray's default GCS port
    host = host.strip("[]")  # an IPv6 literal
    if not port_text.isdigit() or not 0 < int(port_text) < 65536:
        raise PosetsearchError(f"{address!r}: expected HOST:PORT", where="--ray-address")
    outcome: list[BaseException | None] = []

    def connect() -> None:
        try:
            socket.create_connection((host, int(port_text)), timeout=timeout).close()
            outcome.append(None)
        except BaseException as exc:  # noqa: BLE001 - reported below
            outcome.append(exc)

    thread = threading.Thread(target=connect, name="ray-address-probe", daemon=True)
    thread.start()
    thread.join(timeout + 2.0)  # name resolution has no timeout of its own: bound it here
    if outcome and outcome[0] is None:
        return
    reason = (
        f"no answer within {timeout:.0f} s"
        if not outcome or isinstance(outcome[0], TimeoutError)
        else (getattr(outcome[0], "strerror", None) or str(outcome[0]) or type(outcome[0]).__name__)
    )
    raise PosetsearchError(
        f"nothing answers at {host}:{port_text} ({reason}); start the cluster there (ray start "
        "--head) or give the right --ray-address",
        where="--ray-address",
    )


class RayExecutor:
    """Tasks on a Ray cluster (``address``; else ``RAY_ADDRESS``; else a local instance)."""

    kind = "ray"

    def __init__(
        self,
        address: str | None = None,
        cpus_per_job: int = 1,
        gpus_per_job: float = 0.0,
        quiet: bool = False,
        where: str = "--out",
    ) -> None:
        if not ray_available():
            raise PosetsearchError(
                "the ray executor needs Ray: pip install 'posetsearch[ray]'", where="--executor"
            )
        self.address = address or os.environ.get("RAY_ADDRESS") or None
        self.cpus, self.gpus = max(1, int(cpus_per_job)), float(gpus_per_job)
        self.quiet, self.where = quiet, where

    @contextlib.contextmanager
    def _connected(self):
        ray = _ray()

        if ray.is_initialized():
            yield
            return
        if self.address:
            probe_address(self.address)
        try:
            ray.init(
                address=self.address,
                include_dashboard=False,
                log_to_driver=False,
                configure_logging=False,
            )
        except Exception as exc:  # a wrong address, a cluster that is down
            raise PosetsearchError(
                f"cannot connect to Ray ({type(exc).__name__}: {str(exc).splitlines()[0][:200]})",
                where="--ray-address" if self.address else "--executor",
            ) from None
        try:
            yield
        finally:
            ray.shutdown()

    def session(self):
        """Ray keeps its workers between calls itself: nothing to hold."""

        return contextlib.nullcontext(self)

    def run(
        self,
        jobs: Sequence[Job],
        on_done: Callable[[Job, Any], None] | None = None,
        poll: Callable[[], None] | None = None,
    ) -> list[Any]:
        if not jobs:
            return []
        ray = _ray()

        with self._connected():
            queue = _ray("ray.util.queue")
            q = queue.Queue() if not self.quiet else None
            # POSETSEARCH_RAY_TRANSFER=always: every task returns its files (as if no
            # filesystem were shared), e.g. where a shared one is slow or not consistent
            if os.environ.get("POSETSEARCH_RAY_TRANSFER", "auto") == "always":
                marker = ".posetsearch-not-shared"
            else:
                marker = self._write_markers(jobs)
            retries = int(os.environ.get("RAY_MAX_RETRIES", "3"))
            task = ray.remote(num_cpus=self.cpus, num_gpus=self.gpus, max_retries=retries)(
                _ray_entry
            )
            refs = [task.remote(job, q, i, marker) for i, job in enumerate(jobs)]
            index = {ref: i for i, ref in enumerate(refs)}
            results: list[Any] = [None] * len(jobs)
            pending = list(refs)
            try:
                with Bars(jobs, self.quiet) as bars, interrupt_as_flag() as interrupted:
                    while pending:
                        done, pending = ray.wait(pending, num_returns=1, timeout=0.5)
                        if q is not None:
                            bars.drain(lambda t: q.get(block=True, timeout=max(t, 1e-3)), 0.0)
                        if interrupted():
                            raise KeyboardInterrupt
                        if poll is not None:
                            poll()
                        for ref in done:
                            i = index[ref]
                            results[i] = self._collect(jobs[i], ray.get(ref))
                            if on_done is not None:
                                on_done(jobs[i], results[i])
            except ray.exceptions.RayError as exc:
                raise PosetsearchError(
                    f"a Ray task failed ({type(exc).__name__}: "
                    f"{str(exc).splitlines()[0][:300]}); finished jobs are kept: run the same "
                    "command again (with --resume where it has one)",
                    where=self.where,
                ) from None
            finally:
                self._remove_markers(jobs, marker)
        return results

    def _write_markers(self, jobs: Sequence[Job]) -> str:
        """A file only the driver's filesystem holds, beside each job's out folder."""
        marker = f".posetsearch-shared-{secrets.token_hex(8)}"
        for folder in {Path(j.payload["out"]).parent for j in jobs if "out" in j.payload}:
            folder.mkdir(parents=True, exist_ok=True)
            (folder / marker).write_text("posetsearch: shared-filesystem marker\n")
        return marker

    def _remove_markers(self, jobs: Sequence[Job], marker: str) -> None:
        for folder in {Path(j.payload["out"]).parent for j in jobs if "out" in j.payload}:
            (folder / marker).unlink(missing_ok=True)

    def _collect(self, job: Job, answer: dict[str, Any]) -> Any:
        """Write the files a task on another filesystem returned; return its result."""
        if answer["files"] is not None:
            out = Path(job.payload["out"])
            for rel, data in answer["files"].items():
                target = out / rel
                target.parent.mkdir(parents=True, exist_ok=True)
                atomic_write_bytes(target, data)
        return answer["result"]
