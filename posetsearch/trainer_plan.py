"""What one training run will do, resolved from a spec before it starts.

Why: the choices a run makes from a spec (which device ``auto`` means here, which update
engine ``auto`` picks for this network, which agent a stage trains) are made here, once,
and handed to the engine as its own frozen configs (:class:`posetsearch.agent.config.
TrainerPlan`): the engine never reads the spec. The run's summary records the engine and
device that ran.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import torch

from .agent.config import TrainerPlan, as_agent_config, as_network_config
from .agent.update import choose_engine
from .envs.make import ModuleInfo, make_env
from .errors import PosetsearchError
from .spec import AgentSpec, Spec
from .structure import Structure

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
    import os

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
