"""The engine's own configuration: frozen values the planner fills from a spec.

Why: the engine (this package) trains a network; it should not know the YAML language that
describes one. The spec's pydantic models stay in ``posetsearch.spec``; the planner
(``posetsearch.planning.trainer_plan.plan_trainer``) turns them into these dataclasses, and nothing
here imports the spec. ``as_agent_config`` and ``as_network_config`` also take any object
with the same attribute names (a spec section among them), so a script can hand the engine
either.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any

#: network options only the autograd update trains (the hand-written passes lack their
#: derivatives); the spec refuses ``engine: manual`` with them, from the same list
MANUAL_LACKS: tuple[str, ...] = ("layer_norm", "dueling")


@dataclass(frozen=True)
class EpsilonConfig:
    """A per-module exploration schedule: piecewise linear through ``points`` (step, eps)."""

    points: tuple[tuple[int, float], ...]


@dataclass(frozen=True)
class AgentConfig:
    """The (Noisy) Double DQN agent: its algorithm, update and exploration."""

    algorithm: str = "ddqn"
    engine: str = "auto"
    compile: str = "none"
    lr: float = 1.0e-4
    gamma: float = 0.99
    loss: str = "mse"
    target_reduction: str = "none"
    grad_clip: float | None = None
    batch_size: int = 64
    buffer_size: int = 100_000
    learning_starts: int = 1000
    train_every: int = 1
    target_update: int = 1000
    epsilon: EpsilonConfig | None = None
    noisy_epsilon: EpsilonConfig | None = None
    exploration: str = "epsilon"
    gaussian_std: float = 0.1
    bootstrap_truncation: bool = True


@dataclass(frozen=True)
class NetworkConfig:
    """The branching Q-network's shape and options."""

    trunk: tuple[int, ...] = (512, 256)
    module_hidden: tuple[int, ...] = (128,)
    noisy_sigma0: float = 0.4
    noisy_trunk: bool = False
    noisy_bias: bool = False
    layer_norm: bool = False
    dueling: bool = False
    module_bias: bool = True

    def autograd_only(self) -> list[str]:
        """The options set here that only the autograd update trains."""
        return [f"network.{name}" for name in MANUAL_LACKS if getattr(self, name)]


def as_epsilon_config(eps: Any) -> EpsilonConfig | None:
    """An exploration schedule from a config or anything with ``points`` or with ``start``,
    ``end`` and ``decay_steps`` (a linear decay)."""
    if eps is None or isinstance(eps, EpsilonConfig):
        return eps
    points = getattr(eps, "points", None) or [(0, eps.start), (eps.decay_steps, eps.end)]
    return EpsilonConfig(tuple((int(s), float(e)) for s, e in points))


def as_agent_config(agent: Any) -> AgentConfig:
    """``agent`` as an :class:`AgentConfig` (itself when it is one)."""
    if isinstance(agent, AgentConfig):
        return agent
    values = {f.name: getattr(agent, f.name) for f in fields(AgentConfig) if hasattr(agent, f.name)}
    for name in ("epsilon", "noisy_epsilon"):
        values[name] = as_epsilon_config(values.get(name))
    return AgentConfig(**values)


def as_network_config(network: Any) -> NetworkConfig:
    """``network`` as a :class:`NetworkConfig` (itself when it is one)."""
    if isinstance(network, NetworkConfig):
        return network
    values = {
        f.name: getattr(network, f.name) for f in fields(NetworkConfig) if hasattr(network, f.name)
    }
    for name in ("trunk", "module_hidden"):
        if name in values:
            values[name] = tuple(int(v) for v in values[name])
    return NetworkConfig(**values)


@dataclass(frozen=True)
class TrainerPlan:
    """What one training run will do, resolved before it starts: the Trainer's only input.

    ``make_env`` builds the environment (the planner binds the env's spec to it), ``env_id``
    names it in messages; the agent's ``engine`` is resolved to ``manual`` or ``autograd``,
    the device to ``cpu`` or ``cuda``. With ``auto_threads``, ``threads`` is a cap, lowered
    while other processes keep cores busy (threads.py)."""

    make_env: Callable[[], Any]
    env_id: str
    modules: tuple[Any, ...]  # envs.make.ModuleInfo: name, index, bins, low, high
    structure: Any  # structure.Structure
    network: NetworkConfig
    agent: AgentConfig
    device: str
    seed: int
    threads: int | None = None
    eval_max_steps: int = 10_000  # an evaluation game still running then is cut
    auto_threads: bool = False

    @property
    def engine(self) -> str:
        return self.agent.engine
