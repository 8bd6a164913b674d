"""Make the environment a spec names and resolve its action modules.

A failure here (unknown id, import error, unusable action space) is the user's mistake and
raises :class:`EnvironmentSpecError` naming the spec field, before any training starts.
"""

from __future__ import annotations

import importlib
import os
import sys
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from posetsearch.envs.discretise import ModuleInfo
from posetsearch.envs.mujoco_messages import making_env
from posetsearch.errors import EnvironmentSpecError
from posetsearch.names import module_name_problem
from posetsearch.spec import DEFAULT_BINS, ActionsSpec, EnvSpec


def _import_from_here(module_name: str):
    """Import a module from the installed packages or, failing that, the current folder
    (as ``python -m`` would), so ``examples.sailing:SailingEnv`` works from a checkout."""
    try:
        return importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        here = os.getcwd()
        if exc.name != module_name.split(".")[0] or here in sys.path:
            raise
        sys.path.insert(0, here)
        try:
            return importlib.import_module(module_name)
        except ModuleNotFoundError:
            sys.path.remove(here)
            raise exc from None


def _load_entry_point(target: str) -> type:
    module_name, _, attr = target.partition(":")
    if not module_name or not attr:
        raise EnvironmentSpecError(
            f"entry point {target!r} must look like 'package.module:Class'", where="env.id"
        )
    try:
        module = _import_from_here(module_name)
    except Exception as exc:  # any import failure is the spec's problem, reported as such
        hint = (
            " (is it installed, or in the folder you run posetsearch from?)"
            if isinstance(exc, ModuleNotFoundError)
            else ""
        )
        raise EnvironmentSpecError(
            f"cannot import module '{module_name}' of entry point {target!r}: "
            f"{type(exc).__name__}: {exc}{hint}",
            where="env.id",
        ) from None
    try:
        obj = module
        for name in attr.split("."):
            obj = getattr(obj, name)
    except AttributeError:
        raise EnvironmentSpecError(
            f"module '{module_name}' has no attribute '{attr}'", where="env.id"
        ) from None
    if not callable(obj):
        raise EnvironmentSpecError(f"entry point {target!r} is not callable", where="env.id")
    if not _is_env_factory(obj, target):
        # a spec names code to run: only an environment's constructor is ever called
        raise EnvironmentSpecError(
            f"entry point {target!r} is not a gymnasium.Env subclass nor a function that "
            "gymnasium registers as an environment's entry point; posetsearch calls only those",
            where="env.id",
        )
    return obj


def _is_env_factory(obj: object, target: str) -> bool:
    """A ``gymnasium.Env`` subclass, or the entry point of an environment registered with
    gymnasium (by the same ``module:attr`` string or the same object)."""
    if isinstance(obj, type):
        return issubclass(obj, gym.Env)
    return any(
        env_spec.entry_point == target or env_spec.entry_point is obj
        for env_spec in gym.registry.values()
    )


def make_env(env_spec: EnvSpec, render_mode: str | None = None) -> gym.Env:
    """Create the environment, checking that its action space is a bounded ``Box``."""
    kwargs: dict[str, Any] = dict(env_spec.kwargs)
    if render_mode is not None:
        kwargs["render_mode"] = render_mode
    if ":" in env_spec.id:
        factory = _load_entry_point(env_spec.id)
        try:
            with making_env():
                env = factory(**kwargs)
        except Exception as exc:
            raise EnvironmentSpecError(
                f"creating {env_spec.id} with env.kwargs {env_spec.kwargs} failed: "
                f"{type(exc).__name__}: {exc}",
                where="env.id",
            ) from None
        if not isinstance(env, gym.Env):
            raise EnvironmentSpecError(
                f"{env_spec.id} made a {type(env).__name__}, not a gymnasium.Env", where="env.id"
            )
        if env_spec.max_episode_steps is not None:
            env = gym.wrappers.TimeLimit(env, env_spec.max_episode_steps)
    else:
        try:
            with making_env():
                env = gym.make(env_spec.id, max_episode_steps=env_spec.max_episode_steps, **kwargs)
        except gym.error.Error as exc:
            raise EnvironmentSpecError(
                f"gymnasium cannot make {env_spec.id!r}: {exc}", where="env.id"
            ) from None
        except TypeError as exc:
            raise EnvironmentSpecError(
                f"env.kwargs do not fit {env_spec.id!r}: {exc}", where="env.kwargs"
            ) from None
        except Exception as exc:
            raise EnvironmentSpecError(
                f"making {env_spec.id!r} failed: {type(exc).__name__}: {exc}", where="env.id"
            ) from None
    check_spaces(env, env_spec.id)
    return env


def check_spaces(env: gym.Env, name: str, where: str = "env.id") -> None:
    """Raise (closing ``env``) unless its action space is a flat, bounded ``Box`` and its
    observation space a ``Box``: what discretising and the network need."""
    space = getattr(env, "action_space", None)
    if not isinstance(space, gym.spaces.Box):
        env.close()
        what = "no action_space" if space is None else f"a {type(space).__name__} action space"
        raise EnvironmentSpecError(
            f"{name} has {what}; posetsearch needs a continuous Box to discretise",
            where=where,
        )
    if len(space.shape) != 1:
        env.close()
        raise EnvironmentSpecError(
            f"{name} has a Box action space of shape {space.shape}; a flat vector is needed",
            where=where,
        )
    if not (np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))):
        env.close()
        raise EnvironmentSpecError(
            f"{name} has unbounded actions (low {space.low}, high {space.high}); "
            "bins need finite bounds",
            where=where,
        )
    observations = getattr(env, "observation_space", None)
    if not isinstance(observations, gym.spaces.Box):
        env.close()
        what = "no" if observations is None else f"a {type(observations).__name__}"
        raise EnvironmentSpecError(
            f"{name} has {what} observation space; a Box of numbers is needed", where=where
        )


def _mujoco_names(env: gym.Env) -> list[str] | None:
    """Actuator names, falling back to the joint each actuator drives (Hopper's are unnamed)."""
    model = getattr(env.unwrapped, "model", None)
    if model is None or not hasattr(model, "nu"):
        return None
    names = []
    for i in range(model.nu):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, i)
        if not name and int(model.actuator_trntype[i]) == int(mujoco.mjtTrn.mjTRN_JOINT):
            name = mujoco.mj_id2name(
                model, mujoco.mjtObj.mjOBJ_JOINT, int(model.actuator_trnid[i, 0])
            )
        names.append(name or f"a{i}")
    return names


def _dedupe(names: list[str]) -> list[str]:
    seen: dict[str, int] = {}
    out = []
    for name in names:
        count = seen.get(name, 0)
        seen[name] = count + 1
        out.append(name if count == 0 else f"{name}_{count}")
    return out


def resolve_modules(env: gym.Env, actions: ActionsSpec) -> list[ModuleInfo]:
    """The action modules of ``env``: names, indices, bins and bounds per dimension."""
    space = env.action_space
    m = int(space.shape[0])
    if actions.names == "auto":
        names = getattr(env.unwrapped, "module_names", None) or _mujoco_names(env)
        if names is None or len(names) != m:
            names = [f"a{i}" for i in range(m)]
        names = _dedupe(list(names))
    else:
        names = list(actions.names)
        if len(names) != m:
            raise EnvironmentSpecError(
                f"{len(names)} names given but the action space has {m} dimensions",
                where="actions.names",
            )
    if isinstance(actions.bins, dict):
        unknown = sorted(set(actions.bins) - set(names))
        if unknown:
            raise EnvironmentSpecError(
                f"bins given for unknown module(s) {unknown}; modules are {names}",
                where="actions.bins",
            )
        bins = [actions.bins.get(n, DEFAULT_BINS) for n in names]
    else:
        bins = [int(actions.bins)] * m

    for name in names:
        if (problem := module_name_problem(name)) is not None:
            raise EnvironmentSpecError(
                f"the environment names a module {name[:60]!r}, which {problem}; give names "
                "with actions.names",
                where="actions.names",
            )
    for i, name in enumerate(names):
        if not float(space.low[i]) < float(space.high[i]):
            raise EnvironmentSpecError(
                f"action dimension {i} ('{name}') has low {float(space.low[i])} and high "
                f"{float(space.high[i])}: a dimension whose bounds are equal has nothing to "
                "discretise (a module needs low < high)",
                where="env.id",
            )
    return [
        ModuleInfo(name, i, bins[i], float(space.low[i]), float(space.high[i]))
        for i, name in enumerate(names)
    ]


# gymnasium MuJoCo tasks with no termination: every episode runs to its time limit
_NEVER_TERMINATE = {"HalfCheetahEnv", "SwimmerEnv", "ReacherEnv", "PusherEnv"}


def episodes_run_to_limit(env: gym.Env) -> bool | None:
    """True if every episode of ``env`` runs to its time limit (it never terminates), False if
    episodes may end earlier, None if unknown. Lets ``validate`` tell a warm-up that cannot fit
    the step guard from one that may not."""
    base = env.unwrapped
    if type(base).__name__ in _NEVER_TERMINATE:
        return True
    unhealthy = getattr(base, "_terminate_when_unhealthy", None)
    if unhealthy is not None:
        return not unhealthy
    return None
