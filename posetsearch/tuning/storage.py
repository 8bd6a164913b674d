"""The study's storage (SQLite or an RDB URL, with heartbeats), the numbers it hands out
(processes, claims), and the samplers seeded from them."""

from __future__ import annotations

import os
import socket
import time
import warnings
from pathlib import Path
from typing import Any

import optuna
from optuna.storages import BaseStorage
from optuna.trial import TrialState
from sqlalchemy.engine import make_url

from posetsearch.errors import PosetsearchError
from posetsearch.spec import SearchSpec, Spec

# --- storage ---------------------------------------------------------------------------------


def open_storage(search: SearchSpec, out_dir: Path, url: str | None = None):
    """The study's storage: an RDB URL (heartbeats and retries) or the default SQLite file."""

    url = url or search.storage or f"sqlite:///{(out_dir / 'study.db').resolve()}"
    if not url.startswith(("sqlite:", "postgresql", "mysql")):
        raise PosetsearchError(
            f"unsupported storage URL {url!r}: use sqlite:///PATH, postgresql://... or mysql://...",
            where="--storage",
        )
    if url.startswith("sqlite:") and sqlite_file(url) is None:
        raise PosetsearchError(
            f"{url!r} is an in-memory SQLite storage, which lives and dies with one process: "
            "a study's workers cannot share it; give a file, sqlite:///PATH",
            where="--storage",
        )
    engine = {"connect_args": {"timeout": 60}} if url.startswith("sqlite") else {}
    try:
        for attempt in range(5):
            try:
                return rdb_storage(url, engine, search.heartbeat), url
            except Exception as exc:
                # two processes creating a new storage's tables at once: the loser sees the
                # winner's tables or rows ("already exists", an IntegrityError on
                # alembic_version); its retry finds them made
                racing = "IntegrityError" in type(exc).__name__ or "already exists" in str(exc)
                if not racing or attempt == 4:
                    raise
                time.sleep(0.5 * (attempt + 1))
    except ImportError as exc:
        raise PosetsearchError(
            f"the driver for {url.split(':')[0]} is not installed ({exc}); for PostgreSQL: "
            "pip install 'posetsearch[postgres]' (psycopg)",
            where="--storage",
        ) from None
    except Exception as exc:
        if "readonly" in str(exc):
            raise storage_write_error(exc) from None
        said = (str(exc).splitlines() or [""])[0][:300]  # not the SQL statement that follows
        raise PosetsearchError(
            f"cannot open the storage: {type(exc).__name__}: {said}", where="--storage"
        ) from None


def sqlite_file(url: str) -> Path | None:
    """The file of a ``sqlite:`` URL (also in the ``file:PATH?mode=...&uri=true`` form), or
    None for an in-memory database."""

    database = make_url(url).database or ""
    if database.startswith("file:"):  # an SQLite URI filename: its query is SQLite's options
        database = database.removeprefix("file:").split("?", 1)[0]
    if database in ("", ":memory:") or "mode=memory" in url:
        return None
    return Path(database)


def storage_write_error(exc: BaseException) -> PosetsearchError:
    """The storage refused a write (read-only file, full disk): say what the database said
    rather than Optuna's guess about invalid data."""
    root = exc
    while root.__cause__ is not None or root.__context__ is not None:
        root = root.__cause__ or root.__context__
    said = (str(root).splitlines() or [type(root).__name__])[0][:200]
    return PosetsearchError(
        f"cannot write to the study's storage ({said}): tune needs a storage it can write",
        where="--storage",
    )


def claim(store: BaseStorage, study_name: str, what: str) -> tuple[int, int]:
    """A numbered claim in the helper study ``<study>:<what>``: ``(number, trial_id)``. The
    storage numbers trials atomically, so two processes (on any machines) never get the
    same number; the claim records its host and pid."""

    optuna.create_study(study_name=f"{study_name}:{what}", storage=store, load_if_exists=True)
    trial_id = store.create_new_trial(store.get_study_id_from_name(f"{study_name}:{what}"))
    store.set_trial_user_attr(trial_id, "host", socket.gethostname())
    store.set_trial_user_attr(trial_id, "pid", os.getpid())
    return store.get_trial_number_from_id(trial_id), trial_id


def process_id(store: BaseStorage, study_name: str) -> int:
    """This process's number in the study (0, 1, ...; unique over every machine)."""

    number, trial_id = claim(store, study_name, "processes")
    store.set_trial_state_values(trial_id, TrialState.COMPLETE, [float(number)])
    return number


def rdb_storage(url: str, engine: dict[str, Any], heartbeat: int) -> Any:

    with warnings.catch_warnings():  # heartbeats are "experimental" in Optuna 5
        warnings.simplefilter("ignore")
        retry = optuna.storages.RetryHeartbeatStaleTrialCallback(max_retry=3)
        return optuna.storages.RDBStorage(
            url,
            engine_kwargs=engine,
            heartbeat_interval=heartbeat,
            grace_period=2 * heartbeat,
            heartbeat_stale_trial_callback=retry,
        )


def directions(search: SearchSpec) -> list[str]:
    return ["maximize", "minimize"] if search.objective == "stability" else ["maximize"]


def sampler_seed(spec: Spec, process: int) -> int:
    """The sampler seed of the study's ``process``-th process (numbered by the study, so
    unique over every machine): processes must not propose the same points."""
    return (spec.seed + 1000 * process) % 2**32


def make_sampler(spec: Spec, process: int):

    seed = sampler_seed(spec, process)
    search = spec.search
    if search.grid:
        # every worker must shuffle the grid alike: GridSampler maps trial numbers to points
        return optuna.samplers.GridSampler(dict(search.space), seed=spec.seed)
    if search.objective == "stability":
        return optuna.samplers.NSGAIISampler(seed=seed)
    return optuna.samplers.TPESampler(seed=seed)
