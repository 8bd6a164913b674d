"""The whole spec: its sections, the rules that join them, and where each field was written."""

from __future__ import annotations

from typing import Literal

from pydantic import (
    Field,
    PrivateAttr,
    field_validator,
    model_validator,
)

from posetsearch.names import plain_name_problem
from posetsearch.spec.base import Int, Section
from posetsearch.spec.environment import ActionsSpec, EnvSpec
from posetsearch.spec.learning import AgentSpec, LogSpec, NetworkSpec, TrainSpec
from posetsearch.spec.probing import ClusterSpec, ProbeSpec, needs_noisy
from posetsearch.spec.search import Levels, SearchSpec


class Spec(Section):
    """A posetsearch experiment."""

    name: str | None = Field(
        default=None, description="Experiment name (default: the spec file's stem)."
    )
    seed: Int = Field(
        default=0,
        ge=0,
        lt=2**32,
        description="Root seed (0 <= seed < 2^32); every run's seed derives from it.",
    )
    device: Literal["auto", "cpu", "cuda"] = Field(
        default="auto", description="auto: CUDA when available, else CPU."
    )
    executor: Literal["local", "ray"] = Field(
        default="local",
        description="Where independent runs go: local worker processes, or tasks on a Ray "
        "cluster (pip install 'posetsearch[ray]'; docs/cluster.md).",
    )
    ray_address: str | None = Field(
        default=None,
        description="The Ray cluster to use (e.g. ray://head:10001 or auto); null: "
        "RAY_ADDRESS, else a local Ray instance.",
    )
    env: EnvSpec = Field(description="The environment.")
    actions: ActionsSpec = Field(default_factory=ActionsSpec, description="Discretisation.")
    network: NetworkSpec = Field(default_factory=NetworkSpec, description="Q-network.")
    agent: AgentSpec = Field(default_factory=AgentSpec, description="Learner.")
    train: TrainSpec = Field(default_factory=TrainSpec, description="Stage 2 training.")
    probe: ProbeSpec = Field(default_factory=ProbeSpec, description="Stage 1 probes.")
    cluster: ClusterSpec = Field(default_factory=ClusterSpec, description="Clustering.")
    log: LogSpec = Field(default_factory=LogSpec, description="Live logging (TensorBoard).")
    search: SearchSpec | None = Field(default=None, description="Optuna study (tune).")
    reference_structures: dict[str, Levels] = Field(
        default_factory=dict,
        description="name -> levels of module names (top first), e.g. a skeleton order.",
    )

    @field_validator("name")
    @classmethod
    def _check_name(cls, value: str | None) -> str | None:
        if value is not None and (problem := plain_name_problem(value)) is not None:
            raise ValueError(problem)
        return value

    @field_validator("reference_structures")
    @classmethod
    def _check_reference_names(cls, value: dict[str, Levels]) -> dict[str, Levels]:
        for key in value:
            if (problem := plain_name_problem(key)) is not None:
                raise ValueError(f"name {key[:60]!r} {problem}")
        return value

    _source: str = PrivateAttr(default="<spec>")
    _lines: dict[str, int] = PrivateAttr(default_factory=dict)

    def where(self, field: str) -> str:
        """``file:line: field`` for a dotted field path (the line where the file sets it)."""
        parts = field.split(".")
        for n in range(len(parts), 0, -1):
            line = self._lines.get(".".join(parts[:n]))
            if line is not None:
                return f"{self._source}:{line}: {field}"
        return f"{self._source}: {field}"

    @model_validator(mode="after")
    def _cross_checks(self) -> Spec:
        if needs_noisy(self.probe.estimator) and self.agent.algorithm != "noisy-ddqn":
            if "algorithm" in self.agent.model_fields_set:
                raise ValueError(
                    "probe.estimator 'sigma' needs agent.algorithm 'noisy-ddqn' "
                    "(the sigmas exist only in noisy layers)"
                )
            self.agent.algorithm = "noisy-ddqn"
        if self.probe.stop == "joint" and self.cluster.separation != "replicates":
            raise ValueError(
                "probe.stop 'joint' stops when the runs' own test confirms every boundary: it "
                "needs cluster.separation 'replicates' (not 'spread')"
            )
        if self.agent.compile != "none" and self.agent.engine == "manual":
            raise ValueError(
                f"agent.compile '{self.agent.compile}' compiles the autograd update; "
                "agent.engine 'manual' has none (use autograd or auto)"
            )
        if self.agent.compile == "cudagraph" and self.device == "cpu":
            raise ValueError("agent.compile 'cudagraph' needs CUDA (device cpu given)")
        autograd_only = self.network.autograd_only()
        if self.agent.engine == "manual" and autograd_only:
            raise ValueError(
                f"agent.engine 'manual' has no hand-written derivative for "
                f"{' and '.join(autograd_only)}; use agent.engine autograd or auto"
            )
        if self.network.dueling and not self.network.module_hidden:
            raise ValueError(
                "network.dueling needs a hidden layer in each module (network.module_hidden) "
                "for its value stream"
            )
        for name in ("epsilon", "noisy_epsilon"):
            eps = getattr(self.agent, name)
            if eps is not None and eps.points is None and eps.end > eps.start:
                raise ValueError(f"agent.{name}.end must not exceed agent.{name}.start")
        return self

    @property
    def highest_u_on_top(self) -> bool:
        """Whether clustering puts the highest mean u on top: u_sigma in the authors'
        orientation. Everything else puts the lowest u (the most confident) on top."""
        return self.probe.estimator == "sigma" and self.probe.sigma_orientation == "highest-on-top"

    def probe_agent(self) -> AgentSpec:
        """The agent stage 1 runs: the spec's, with noisy layers when the estimator needs them."""
        if needs_noisy(self.probe.estimator):
            return self.agent.model_copy(update={"algorithm": "noisy-ddqn"})
        return self.agent
