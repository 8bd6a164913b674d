"""MuJoCo's warnings as Python warnings.

Why: MuJoCo's own handler prints every warning and appends it to ``MUJOCO_LOG.TXT`` in the
current folder, past Python's warning filters. An ``infer`` on HalfCheetah-v5 so printed the
same line about gymnasium's model file once per environment made (the driver's and every
worker's) and left a stray file wherever the user stood. Routed through :mod:`warnings`, a
message follows the process's filters: each distinct one shown once, none written to a file.

Two kinds, because posetsearch's workers silence warnings: what MuJoCo says while compiling
a model (:class:`MujocoModelWarning`, about the model file, the same in every process) is left
to the driver, which makes the environment first; what it says while simulating
(:class:`MujocoSimulationWarning`, e.g. an unstable simulation it has just reset) concerns
that run and stays visible in workers too (``running/executors.py``).
"""

from __future__ import annotations

import _thread
import contextlib
import sys
import warnings
from collections.abc import Iterator

import mujoco


class MujocoWarning(RuntimeWarning):
    """A warning MuJoCo raised."""


class MujocoModelWarning(MujocoWarning):
    """A warning MuJoCo raised while compiling a model (making an environment)."""


class MujocoSimulationWarning(MujocoWarning):
    """A warning MuJoCo raised while simulating."""


_compiling = 0  # how many make_env calls are inside env construction


def _warn(message: str) -> None:
    """MuJoCo's warning callback. It must never raise: an exception thrown back into MuJoCo's
    C code aborts the process (as a filter of "error" would make ``warnings.warn`` do)."""
    category = MujocoModelWarning if _compiling else MujocoSimulationWarning
    text = f"MuJoCo: {message.strip()}"
    try:
        warnings.warn(text, category, stacklevel=2)
    except KeyboardInterrupt:  # Ctrl-C landed in the callback: deliver it once MuJoCo returns
        _thread.interrupt_main()
    except BaseException:  # the warning raised (filter "error") or the interpreter is exiting
        print(f"{category.__name__}: {text}", file=sys.stderr)


def route_mujoco_warnings() -> None:
    """Install :func:`_warn` as MuJoCo's warning handler unless some other handler (the
    user's) is installed already."""
    if mujoco.get_mju_user_warning() is None:
        mujoco.set_mju_user_warning(_warn)


@contextlib.contextmanager
def making_env() -> Iterator[None]:
    """Around an environment's construction: its MuJoCo messages are model warnings (MuJoCo
    is imported with this module, so the handler is in place before any model compiles)."""
    global _compiling
    route_mujoco_warnings()
    _compiling += 1
    try:
        yield
    finally:
        _compiling -= 1


def quiet_worker_warnings() -> None:
    """A worker's warning filters: silent, but for what MuJoCo says about its own run."""
    warnings.filterwarnings("ignore")
    warnings.filterwarnings("default", category=MujocoSimulationWarning)
