"""What one training run will do, resolved before it starts: the Trainer's only input.

Why: the choices a run makes from a spec (which device ``auto`` means here, which update
engine ``auto`` picks for this network, which agent a stage trains) used to be made inside
the Trainer from the raw spec, so nothing could say in advance what a run would use. They
are made here, once; the run's summary records the engine and device that ran.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch

from .agent.update import choose_engine
from .envs.make import ModuleInfo
from .errors import PosetsearchError
from .spec import AgentSpec, EnvSpec, NetworkSpec, Spec
from .structure import Structure


@dataclass(frozen=True)
class TrainerPlan:
    """One run's environment, action modules, structure, network, agent (its ``engine``
    resolved to ``manual`` or ``autograd``), device (resolved), seed and torch threads
    (``auto_threads``: ``threads`` is a cap, lowered while other processes keep cores busy,
    see agent/threads.py)."""

    env: EnvSpec
    modules: tuple[ModuleInfo, ...]
    structure: Structure
    network: NetworkSpec
    agent: AgentSpec
    device: str
    seed: int
    threads: int | None = None
    eval_max_steps: int = 10_000  # an evaluation game still running then is cut
    auto_threads: bool = False

    @property
    def engine(self) -> str:
        return self.agent.engine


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
        env=spec.env,
        modules=tuple(modules),
        structure=structure,
        network=spec.network,
        agent=agent.model_copy(update={"engine": engine}),
        device=resolve_device(spec.device),
        seed=int(seed),
        threads=spec.train.threads or threads or os.cpu_count() or 1,
        eval_max_steps=spec.train.eval_max_steps,
        auto_threads=spec.train.threads is None,
    )
