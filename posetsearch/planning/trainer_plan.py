"""What one training run will do, resolved from a spec before it starts.

Why: the choices a run makes from a spec (which device ``auto`` means here, which update
engine ``auto`` picks for this network, which agent a stage trains) are made here, once,
and handed to the engine as its own frozen configs (:class:`posetsearch.agent.config.
TrainerPlan`): the engine never reads the spec. The run's summary records the engine and
device that ran.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Sequence
from typing import Any

import torch

from posetsearch.agent.config import TrainerPlan, as_agent_config, as_network_config
from posetsearch.agent.update import choose_engine
from posetsearch.envs.discretise import ModuleInfo
from posetsearch.envs.make import make_env
from posetsearch.errors import PosetsearchError
from posetsearch.spec import AgentSpec, Spec
from posetsearch.structure import Structure

__all__ = ["TrainerPlan", "plan_trainer", "resolve_device"]


def resolve_device(name: str) -> str:
    """``auto`` -> ``cuda`` where CUDA is available, else ``cpu``; ``cuda`` without CUDA is
    refused, naming the spec field."""
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda" and not torch.cuda.is_available():
        raise PosetsearchError("device 'cuda' asked for but CUDA is not available", "device")
    return name


def plan_trainer(
    spec: Spec,
    modules: Sequence[ModuleInfo],
    structure: Structure,
    seed: int,
    agent: AgentSpec | None = None,
    threads: int | None = None,
) -> TrainerPlan:
    """The plan of one run of ``spec`` training ``structure``; ``agent`` replaces the spec's
    (stage 1 trains ``spec.probe_agent()``). ``threads`` is the run's share of the cores when
    the spec leaves ``train.threads`` open (all of them if not given): then the run chooses
    its threads from the load, up to that share."""

    agent = agent or spec.agent
    engine = choose_engine(agent.engine, agent.compile, spec.network.autograd_only())
    return TrainerPlan(
        make_env=functools.partial(make_env, spec.env),
        env_id=spec.env.id,
        modules=tuple(modules),
        structure=structure,
        network=as_network_config(spec.network),
        agent=as_agent_config(agent.model_copy(update={"engine": engine})),
        device=resolve_device(spec.device),
        seed=int(seed),
        threads=spec.train.threads or threads or os.cpu_count() or 1,
        eval_max_steps=spec.train.eval_max_steps,
        auto_threads=spec.train.threads is None,
    )


def network_section(spec: Spec) -> dict[str, Any]:
    """The structure file's ``network`` section, from the same :class:`NetworkConfig` that
    stage 1's engine is built from (so the file describes the network that ran)."""
    config = as_network_config(spec.network)
    algorithm = spec.probe_agent().algorithm
    noisy = algorithm == "noisy-ddqn"
    return {
        "algorithm": algorithm,
        "trunk": list(config.trunk),
        "module_hidden": list(config.module_hidden),
        "noisy_trunk": config.noisy_trunk if noisy else None,
        "noisy_bias": config.noisy_bias if noisy else None,
        "noisy_sigma0": config.noisy_sigma0 if noisy else None,
        "layer_norm": config.layer_norm,
        "dueling": config.dueling,
        "module_bias": config.module_bias,
    }
