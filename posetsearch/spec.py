"""The YAML spec: pydantic models, safe loading with line numbers, and ``--set`` overrides.

Every field says what it does where it is defined; ``posetsearch schema spec`` and the README's
reference come from these descriptions. Config is data: nothing here evaluates a string.
"""

from __future__ import annotations

import difflib
import math
import types
import typing
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    PrivateAttr,
    ValidationError,
    WithJsonSchema,
    field_validator,
    model_validator,
)

from .errors import SpecError
from .names import module_name_problem, plain_name_problem


def _int_from_text(value: Any) -> Any:
    """Accept ``1e6`` and ``1_000_000`` for integer fields: PyYAML reads ``1e6`` as a string."""
    if isinstance(value, str):
        text = value.strip().replace("_", "")
        try:
            number = float(text)
        except ValueError:
            return value
        if math.isfinite(number) and number.is_integer():
            return int(number)
    return value


def _float_from_text(value: Any) -> Any:
    if isinstance(value, str):
        try:
            return float(value.strip().replace("_", ""))
        except ValueError:
            return value
    return value


Int = Annotated[int, BeforeValidator(_int_from_text)]
Float = Annotated[float, BeforeValidator(_float_from_text)]
PosInt = Annotated[int, BeforeValidator(_int_from_text), Field(ge=1)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_default=True)


class EnvSpec(_Model):
    """Which environment stage 1 and training run on."""

    id: str = Field(
        description="A gymnasium id (e.g. 'Hopper-v5') or an entry point 'package.module:Class' "
        "(only that module is imported)."
    )
    kwargs: dict[str, Any] = Field(
        default_factory=dict, description="Keyword arguments for gymnasium.make or the class."
    )
    max_episode_steps: PosInt | None = Field(
        default=None, description="Time limit per episode; null keeps the environment's own."
    )


class ActionsSpec(_Model):
    """How each continuous action dimension becomes one action module with ``b`` bins."""

    bins: Annotated[
        Any,
        WithJsonSchema(
            {
                "anyOf": [
                    {"type": "integer", "minimum": 2},
                    {"type": "object", "additionalProperties": {"type": "integer", "minimum": 2}},
                ]
            }
        ),
    ] = Field(
        default=17,
        description="Bins per dimension: one int for all, or {module_name: int} (the others keep "
        "17). Bins are evenly spaced from the action's low to its high bound, both included.",
    )
    names: Annotated[
        Any,
        WithJsonSchema(
            {"anyOf": [{"const": "auto"}, {"type": "array", "items": {"type": "string"}}]}
        ),
    ] = Field(
        default="auto",
        description="Module names: 'auto' takes the MuJoCo actuator names, falling back to the "
        "joint each actuator drives, then a0, a1, ...; or an explicit list, one per dimension.",
    )

    @field_validator("bins", mode="before")
    @classmethod
    def _check_bins(cls, value: Any) -> int | dict[str, int]:
        def one(v: Any, where: str) -> int:
            v = _int_from_text(v)
            if isinstance(v, bool) or not isinstance(v, int):
                raise ValueError(f"{where} must be a whole number of bins, got {v!r}")
            if not 2 <= v <= 255:
                raise ValueError(f"{where} must be between 2 and 255, got {v}")
            return v

        if isinstance(value, dict):
            return {str(k): one(v, f"bins for '{k}'") for k, v in value.items()}
        return one(value, "bins")

    @field_validator("names", mode="before")
    @classmethod
    def _check_names(cls, value: Any) -> str | list[str]:
        if value == "auto":
            return value
        if isinstance(value, list) and all(isinstance(n, str) and n for n in value):
            if len(set(value)) != len(value):
                raise ValueError("names must be unique")
            for n in value:
                if (problem := module_name_problem(n)) is not None:
                    raise ValueError(f"module name {n[:60]!r} {problem}")
            return value
        raise ValueError("names must be 'auto' or a list of non-empty strings")


class NetworkSpec(_Model):
    """The branching Q-network (METHOD.md section 2)."""

    trunk: list[PosInt] = Field(
        default_factory=lambda: [512, 256],
        description="Hidden sizes of the shared trunk MLP (ReLU). Paper: 512-256.",
    )
    module_hidden: list[PosInt] = Field(
        default_factory=lambda: [128],
        description="Hidden sizes of every action module. Paper: [128].",
    )
    noisy_sigma0: Float = Field(
        default=0.4,
        gt=0,
        description="noisy-ddqn only: initial sigma = sigma0 / sqrt(fan_in) (the authors' 0.4; "
        "Fortunato et al. use 0.5).",
    )
    noisy_trunk: bool = Field(
        default=False,
        description="noisy-ddqn only: noisy trunk layers too. false: only the action modules' "
        "layers are noisy (the authors' code); true: every layer (earlier builds).",
    )
    noisy_bias: bool = Field(
        default=False,
        description="noisy-ddqn only: noisy biases too. false: noise on the weights only (the "
        "authors' code); true: weights and biases (Fortunato et al.).",
    )


class EpsilonSpec(_Model):
    """Per-module epsilon-greedy schedule (each dimension draws a random bin with prob. eps)."""

    start: Float = Field(default=1.0, ge=0, le=1, description="Epsilon at step 0.")
    end: Float = Field(default=0.05, ge=0, le=1, description="Epsilon after decay_steps.")
    decay_steps: PosInt = Field(default=50_000, description="Steps of linear decay start -> end.")
    points: list[tuple[Int, Float]] | None = Field(
        default=None,
        description="Optional piecewise-linear schedule [[step, eps], ...] that replaces "
        "start/end/decay_steps; the authors' runs used [[0, 1.0], [10000, 0.1], [100000, 0.01]].",
    )

    @model_validator(mode="after")
    def _check(self) -> EpsilonSpec:
        if self.points is not None:
            steps = [s for s, _ in self.points]
            if not self.points or steps != sorted(steps) or steps[0] < 0:
                raise ValueError("points must be non-empty with steps ascending from >= 0")
            if any(not 0 <= e <= 1 for _, e in self.points):
                raise ValueError("every epsilon in points must lie in [0, 1]")
        return self


class AgentSpec(_Model):
    """Double DQN per module (METHOD.md section 3)."""

    algorithm: Literal["ddqn", "noisy-ddqn"] = Field(
        default="ddqn", description="ddqn (epsilon or Gaussian exploration) or noisy-ddqn."
    )
    lr: Float = Field(default=1.0e-4, gt=0, description="Adam learning rate.")
    gamma: Float = Field(default=0.99, ge=0, lt=1, description="Discount factor.")
    batch_size: PosInt = Field(default=64, description="Transitions per update.")
    buffer_size: PosInt = Field(default=1_000_000, description="Replay capacity (transitions).")
    target_update: PosInt = Field(
        default=1000, description="Hard copy online -> target every this many env steps."
    )
    learning_starts: Int = Field(
        default=1000, ge=0, description="Random-action steps before the first update."
    )
    train_every: PosInt = Field(default=1, description="One update every this many env steps.")
    exploration: Literal["epsilon", "gaussian"] = Field(
        default="epsilon",
        description="ddqn only. epsilon: per-module epsilon-greedy (the authors' default). "
        "gaussian: N(0, gaussian_std) around the greedy continuous action, clipped to the "
        "bounds and re-discretised (Tavakoli et al.).",
    )
    epsilon: EpsilonSpec = Field(
        default_factory=EpsilonSpec, description="Epsilon schedule (ddqn, exploration epsilon)."
    )
    noisy_epsilon: EpsilonSpec | None = Field(
        default_factory=lambda: EpsilonSpec(start=0.1, end=0.01, decay_steps=10_000),
        description="noisy-ddqn only: per-module epsilon-greedy on top of the noise (the "
        "authors' noisy runs: 0.1 -> 0.01 over 10k steps, the default); null: the noise alone "
        "explores.",
    )
    gaussian_std: Float = Field(
        default=0.2, gt=0, description="Std of Gaussian exploration, in action units."
    )
    target_reduction: Literal["module", "mean"] = Field(
        default="module",
        description="module: each module bootstraps from its own target (the paper's). "
        "mean: every module gets the mean over modules (Tianshou's BDQ).",
    )
    loss: Literal["mse", "huber"] = Field(default="mse", description="TD loss per module.")
    grad_clip: Float | None = Field(
        default=10.0,
        gt=0,
        description="Max global gradient norm; null disables clipping (the authors' runs; the "
        "paper specs).",
    )
    bootstrap_truncation: bool = Field(
        default=True,
        description="true: a time limit is not termination, the target bootstraps through it "
        "(METHOD.md 3, gymnasium's terminated vs truncated). false: every episode end is "
        "terminal, as the authors' code stored it.",
    )


class LogSpec(_Model):
    """Live logging beside each run's CSVs (``--tensorboard`` sets ``tensorboard``)."""

    tensorboard: bool = Field(
        default=False,
        description="Write TensorBoard event files into each run's tensorboard/ folder: "
        "episode return and length, evaluation return, TD loss, mean max-Q per module, "
        "epsilon, steps/s, and in stage 1 each module's u (pip install "
        "'posetsearch[tensorboard]').",
    )
    every: PosInt = Field(
        default=1000, description="Env steps between the training scalars (loss, Q, epsilon)."
    )


class TrainSpec(_Model):
    """Stage 2 (``posetsearch train``): budget, evaluation and checkpoints."""

    steps: PosInt = Field(default=1_000_000, description="Environment steps to train.")
    eval_every: PosInt = Field(
        default=50, description="Evaluate every this many training episodes (paper: 50)."
    )
    eval_games: PosInt = Field(default=30, description="Greedy games per evaluation (paper: 30).")
    threads: PosInt | None = Field(
        default=None, description="torch CPU threads; null: all cores (split among workers)."
    )
    checkpoint_minutes: Float = Field(
        default=5.0,
        gt=0,
        description="Save a resumable state (checkpoint.pt plus resume.pt with the replay "
        "buffer and the curve so far) at every evaluation and at least every this many minutes.",
    )


class ProbeSpec(_Model):
    """Stage 1: uncertainty probes on the parallel structure (METHOD.md sections 4-5)."""

    estimator: Literal["q", "sigma"] = Field(
        default="q",
        description="q: minus the episode mean of the spread of the module's Q-vector (plain "
        "DDQN; q_statistic says which spread). sigma: the spread of the module's noisy sigmas "
        "(implies agent.algorithm noisy-ddqn; sigma_statistic says which).",
    )
    q_statistic: Literal["std", "variance"] = Field(
        default="std",
        description="u_q's spread of a Q-vector at each step: std (population; the authors' "
        "code) or variance (the paper's Eq. 6). Same order of the module means, different "
        "shapes for DTW k-means and the elbow.",
    )
    sigma_statistic: Literal["layers", "union"] = Field(
        default="layers",
        description="u_sigma: layers = the std of each of the module's noisy layers' weight "
        "sigmas, averaged weighted by each layer's weight count (the authors' code); union = "
        "the std over the union of all its sigmas (earlier builds), which the gap "
        "between the layers' sigma0/sqrt(fan_in) dominates.",
    )
    sigma_orientation: Literal["highest-on-top", "lowest-on-top"] = Field(
        default="highest-on-top",
        description="u_sigma only: which end of the sigma spread goes on top. highest-on-top: "
        "the authors' clustering code, which produced the paper's Table 5; lowest-on-top: the "
        "paper's prose (Section 3.2: low sigma spread = low uncertainty). u_q has no such "
        "conflict: the largest Q spread is on top in both.",
    )
    runs: PosInt = Field(default=3, description="n: independent stage-1 runs, averaged.")
    warmup_episodes: PosInt = Field(
        default=350, description="W: episodes before the initial score IS is measured."
    )
    k: Float = Field(
        default=1.5,
        ge=1,
        description="Stop when the score reaches S = IS + (k - 1) * |IS| (= k * IS for IS > 0).",
    )
    score_window: PosInt = Field(
        default=20, description="Episodes in the moving mean return that is the score."
    )
    max_steps: PosInt = Field(
        default=1_000_000,
        description="Step budget per run; hitting it ends the run with a warning.",
    )
    stop: Literal["score", "settled", "episodes"] = Field(
        default="score",
        description="score: stop at S (Algorithm 1). settled: stop once the structure inferred "
        "from the run's series so far has not changed for settle_episodes (after warm-up). "
        "episodes: a fixed length of probe.episodes episodes (the authors' protocol).",
    )
    episodes: PosInt | None = Field(
        default=None,
        description="stop: episodes only: episodes per run (the authors ran Hopper 4000, "
        "Walker2d and HalfCheetah 6000, Humanoid 15000).",
    )
    settle_episodes: PosInt = Field(
        default=100, description="settled: episodes the structure must stay unchanged."
    )
    settle_every: PosInt = Field(
        default=10, description="settled: re-infer the run's structure every this many episodes."
    )
    checkpoint_every: PosInt = Field(
        default=50,
        description="Save a resumable checkpoint (weights, optimiser, replay, RNG states, "
        "series) every this many episodes of a run...",
    )
    checkpoint_minutes: Float = Field(
        default=5.0, gt=0, description="...and at least every this many minutes."
    )

    @model_validator(mode="after")
    def _check(self) -> ProbeSpec:
        if self.stop == "episodes" and self.episodes is None:
            raise ValueError("stop 'episodes' needs probe.episodes (episodes per run)")
        return self


class ClusterSpec(_Model):
    """Structure inference from the series (METHOD.md section 6)."""

    max_clusters: PosInt = Field(
        default=6, description="Largest cluster count tried (capped at the number of modules)."
    )
    length: Int = Field(
        default=200, ge=2, description="Points of the common training-progress grid (0..1)."
    )
    smooth: PosInt = Field(
        default=100,
        description="Moving mean over this many episodes before averaging, full windows only "
        "(E episodes give E - smooth + 1 points; the authors': 100). A series shorter than the "
        "window is smoothed over its whole length.",
    )
    align: Literal["progress", "truncate"] = Field(
        default="progress",
        description="How runs of different lengths are lined up before averaging. progress: "
        "resample every smoothed series onto a grid of training progress 0..1 (METHOD.md 5). "
        "truncate: cut every run to the shortest run's episode count, on the episode axis (the "
        "authors' fixed episode range).",
    )
    episodes: tuple[Int, Int] | None = Field(
        default=None,
        description="[start, end]: cluster only the smoothed points of episodes start..end-1 "
        "of every run (the authors clustered Hopper's episodes 0-3500); null: all.",
    )
    elbow: Literal["knee", "explained"] = Field(
        default="knee",
        description="How c is chosen. knee: among c = 2..m-1, the knee of the inertia curve "
        "(Kneedle: the point furthest below the chord from c = 1 to the last fitted c, both "
        "axes scaled to 0..1); c = 1 when the series are alike or no c lies below the chord "
        "(no clear knee); then further splits by split_ratio. explained: the smallest c "
        "explaining `explained` of the dispersion, then further splits by split_ratio.",
    )
    knee_min: Float = Field(
        default=0.1,
        ge=0,
        description="knee: a knee scoring below this (distance below the chord, 0..1) is "
        "kept but reported as no clear knee.",
    )
    one_per_level: bool = Field(
        default=False,
        description="Allow c = m (every module its own level), the trivial split that DTW "
        "k-means always fits exactly; false: c <= m - 1 for m >= 3.",
    )
    explained: Float = Field(
        default=0.8,
        gt=0,
        le=1,
        description="elbow explained: the smallest c whose inertia is at most (1 - explained) "
        "x the inertia of c = 1.",
    )
    split_ratio: Float = Field(
        default=0.2,
        gt=0,
        lt=1,
        description="Both elbow rules: after the first choice, take c + 1 (up to m - 1) while "
        "its inertia is at most this fraction of inertia(c) (a split that removes most of the "
        "rest).",
    )
    normalise: Literal["none", "relative"] = Field(
        default="none",
        description="none: cluster the series as recorded (the paper's). relative: divide each "
        "episode's values by their mean over modules, removing the trend all modules share.",
    )
    bootstrap: Int = Field(
        default=30,
        ge=0,
        description="Bootstrap resamples of the runs for the confidence report (0: none).",
    )
    settling: Int = Field(
        default=10,
        ge=0,
        description="Points of the settling curve (re-inference from the first t episodes); "
        "0: none.",
    )
    min_spread: Float = Field(
        default=0.01,
        ge=0,
        description="If the RMS DTW distance of the series to their common centroid is below "
        "this fraction of their mean |u|, the modules are alike: one level (parallel).",
    )

    @field_validator("episodes")
    @classmethod
    def _check_episodes(cls, value: tuple[int, int] | None) -> tuple[int, int] | None:
        if value is not None and not 0 <= value[0] < value[1]:
            raise ValueError(f"{list(value)} must be [start, end] with 0 <= start < end")
        return value


class RangeSpec(_Model):
    """A numeric search range: integers when both bounds are whole numbers, else floats."""

    low: int | float = Field(description="Lower bound (inclusive).")
    high: int | float = Field(description="Upper bound (inclusive).")
    log: bool = Field(default=False, description="Sample on a log scale.")

    @model_validator(mode="after")
    def _check(self) -> RangeSpec:
        if not self.low < self.high:
            raise ValueError(f"low ({self.low}) must be below high ({self.high})")
        if self.log and self.low <= 0:
            raise ValueError("a log range needs low > 0")
        return self

    @property
    def is_int(self) -> bool:
        return isinstance(self.low, int) and isinstance(self.high, int)


class SearchSpec(_Model):
    """An Optuna study around the inference (``posetsearch tune``)."""

    trials: PosInt = Field(default=30, description="Total finished trials of the study.")
    objective: Literal["stability", "score"] = Field(
        default="stability",
        description="stability: maximise agreement with the reference structure and minimise "
        "stage-1 steps (two objectives). score: maximise the evaluation return of the "
        "inferred structure after train_steps of stage 2.",
    )
    storage: str | None = Field(
        default=None,
        description="Optuna storage URL (sqlite:///..., postgresql://..., mysql://...); null: "
        "a SQLite file study.db in the out folder.",
    )
    study: str | None = Field(default=None, description="Study name; null: the spec name.")
    reference: str | None = Field(
        default=None,
        description="stability: a structure file to agree with; null: the structure inferred "
        "at the most expensive setting of the space.",
    )
    repeats: PosInt = Field(default=3, description="stability: inferences per trial (seeds).")
    train_steps: PosInt = Field(default=200_000, description="score: stage-2 steps per trial.")
    grid: bool = Field(
        default=False,
        description="Try every combination of the space's lists (Optuna's GridSampler); with "
        "stability this gives the paper's Tables 3-4 as grid.md.",
    )
    heartbeat: PosInt = Field(
        default=60,
        description="Seconds between trial heartbeats; a trial silent for 2x this is failed "
        "and retried (a killed worker).",
    )
    space: dict[str, list[Any] | RangeSpec] = Field(
        default_factory=dict,
        description="Parameter -> list (categorical) or {low, high, log}. bins, k and runs "
        "mean actions.bins, probe.k and probe.runs; any other key is a dotted spec path.",
    )


Levels = list[list[str]]


class Spec(_Model):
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
        "cluster (pip install 'posetsearch[ray]'; README 'On a cluster').",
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
        if self.probe.estimator == "sigma" and self.agent.algorithm != "noisy-ddqn":
            if "algorithm" in self.agent.model_fields_set:
                raise ValueError(
                    "probe.estimator 'sigma' needs agent.algorithm 'noisy-ddqn' "
                    "(the sigmas exist only in noisy layers)"
                )
            self.agent.algorithm = "noisy-ddqn"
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

    def network_description(self) -> dict[str, Any]:
        """The stage-1 network as the structure file's ``network`` section describes it."""
        algorithm = self.probe_agent().algorithm
        noisy = algorithm == "noisy-ddqn"
        return {
            "algorithm": algorithm,
            "trunk": list(self.network.trunk),
            "module_hidden": list(self.network.module_hidden),
            "noisy_trunk": self.network.noisy_trunk if noisy else None,
            "noisy_bias": self.network.noisy_bias if noisy else None,
            "noisy_sigma0": self.network.noisy_sigma0 if noisy else None,
        }

    def probe_agent(self) -> AgentSpec:
        """The agent stage 1 runs: the spec's, with noisy layers when the estimator needs them."""
        if self.probe.estimator == "sigma":
            return self.agent.model_copy(update={"algorithm": "noisy-ddqn"})
        return self.agent


# ---------------------------------------------------------------------------------------------
# Loading


def _unwrap_model(annotation: Any) -> type[BaseModel] | None:
    """The pydantic model inside ``X | None`` / ``Annotated[X, ...]``, if any."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    origin = typing.get_origin(annotation)
    if origin is Annotated:
        return _unwrap_model(typing.get_args(annotation)[0])
    if origin in (typing.Union, types.UnionType):
        for arg in typing.get_args(annotation):
            found = _unwrap_model(arg)
            if found is not None:
                return found
    return None


def _model_at(path: tuple[Any, ...]) -> type[BaseModel] | None:
    """The model class whose fields live at ``path`` (None where the path leaves the models)."""
    model: type[BaseModel] | None = Spec
    for part in path:
        if model is None or part not in model.model_fields:
            return None
        model = _unwrap_model(model.model_fields[part].annotation)
    return model


def _node_at(root: yaml.Node | None, loc: tuple[Any, ...]) -> tuple[yaml.Node | None, bool]:
    """The YAML node deepest along ``loc``; the flag says whether ``loc`` ended on a key."""
    node = root
    for i, part in enumerate(loc):
        if isinstance(node, yaml.MappingNode):
            for key, value in node.value:
                if key.value == str(part):
                    if i == len(loc) - 1:
                        return key, True
                    node = value
                    break
            else:
                return node, False
        elif isinstance(node, yaml.SequenceNode) and isinstance(part, int):
            if part >= len(node.value):
                return node, False
            node = node.value[part]
        else:
            return node, False
    return node, False


def _describe(errors: list[dict[str, Any]], source: str, root: yaml.Node | None) -> str:
    lines = []
    for err in errors:
        loc = tuple(p for p in err["loc"] if not (isinstance(p, str) and "[" in p))
        field = ".".join(str(p) for p in loc) or "(top level)"
        node, _ = _node_at(root, loc)
        where = f"{source}:{node.start_mark.line + 1}" if node is not None else source
        msg = err["msg"].removeprefix("Value error, ")
        if err["type"] == "extra_forbidden":
            known = list((_model_at(loc[:-1]) or Spec).model_fields)
            close = difflib.get_close_matches(str(loc[-1]), known, n=1)
            msg = f"unknown key '{loc[-1]}'"
            msg += f" (did you mean '{close[0]}'?)" if close else f" (known: {', '.join(known)})"
        elif err["type"] == "missing":
            msg = "required field is missing"
        elif loc and "input" in err and err["type"] not in ("model_type", "dict_type"):
            msg += f" (got {_short(repr(err['input']))})"
        lines.append(f"{where}: {field}: {msg}")
    return "\n".join(lines)


def _short(text: str, limit: int = 200) -> str:
    """Values quoted in messages are cut: a spec may hold a huge value (an alias bomb)."""
    return text if len(text) <= limit else text[:limit] + f"... ({len(text):,} characters)"


MAX_SPEC_BYTES = 1 << 20  # a spec is a page of YAML; 1 MiB leaves room for generated ones
MAX_DEPTH = 64  # nesting a spec or --set value may have
MAX_NODES = 100_000  # YAML nodes after aliases are expanded


def check_yaml_tree(root: yaml.Node | None, source: str) -> None:
    """Refuse what yaml.safe_load would accept but no spec needs: duplicate keys (PyYAML keeps
    the last silently), nesting deeper than ``MAX_DEPTH``, and aliases that expand to more than
    ``MAX_NODES`` nodes (a few hundred bytes of chained anchors can expand to billions)."""
    stack: list[tuple[yaml.Node, int]] = [(root, 1)] if root is not None else []
    visited = 0
    while stack:
        node, depth = stack.pop()
        visited += 1
        if visited > MAX_NODES:
            raise SpecError(
                f"the YAML expands to more than {MAX_NODES:,} nodes (through aliases '*'); a "
                "spec needs far fewer: write the values out",
                where=source,
            )
        if depth > MAX_DEPTH:
            raise SpecError(
                f"nesting deeper than {MAX_DEPTH} levels",
                where=f"{source}:{node.start_mark.line + 1}",
            )
        if isinstance(node, yaml.MappingNode):
            first: dict[str, int] = {}
            for key, value in node.value:
                line = key.start_mark.line + 1
                if isinstance(key, yaml.ScalarNode):
                    if key.value in first:
                        raise SpecError(
                            f"duplicate key '{_short(key.value, 60)}' (first at line "
                            f"{first[key.value]}, again at line {line}); YAML would keep only "
                            "the last",
                            where=f"{source}:{line}",
                        )
                    first[key.value] = line
                stack.append((key, depth + 1))
                stack.append((value, depth + 1))
        elif isinstance(node, yaml.SequenceNode):
            stack.extend((child, depth + 1) for child in node.value)


def _read_spec_text(path: Path, source: str) -> str:
    """The spec file's text: a regular file of at most ``MAX_SPEC_BYTES`` (never a FIFO or a
    device such as /dev/zero, which would hang or fill memory)."""
    import os
    import stat

    try:
        info = os.stat(path)
    except FileNotFoundError:
        raise SpecError(
            "spec file not found (shipped specs, usable by bare name: "
            + ", ".join(shipped_specs())
            + ")",
            where=source,
        ) from None
    except OSError as exc:
        raise SpecError(f"cannot read spec file: {exc.strerror}", where=source) from None
    if not stat.S_ISREG(info.st_mode):
        raise SpecError("not a regular file (a spec is a YAML file)", where=source)
    if info.st_size > MAX_SPEC_BYTES:
        raise SpecError(
            f"{info.st_size:,} bytes: a spec is at most {MAX_SPEC_BYTES:,} bytes", where=source
        )
    try:
        with path.open("rb") as f:
            data = f.read(MAX_SPEC_BYTES + 1)
        if len(data) > MAX_SPEC_BYTES:
            raise SpecError(f"a spec is at most {MAX_SPEC_BYTES:,} bytes", where=source)
        return data.decode("utf-8")
    except OSError as exc:
        raise SpecError(f"cannot read spec file: {exc.strerror}", where=source) from None
    except UnicodeDecodeError as exc:
        raise SpecError(f"cannot read spec file: not UTF-8 ({exc.reason})", where=source) from None


_FREE_FORM = {"kwargs", "bins", "reference_structures", "space"}


def apply_override(raw: dict[str, Any], text: str) -> None:
    """Apply one ``--set path=value`` (value parsed as YAML) to the raw spec mapping."""
    if "=" not in text:
        raise SpecError(f"expected path=value, got {text!r}", where="--set")
    path_text, value_text = text.split("=", 1)
    parts = path_text.strip().split(".")
    if not all(parts):
        raise SpecError(f"malformed path {path_text!r}", where="--set")
    try:
        check_yaml_tree(yaml.compose(value_text, Loader=yaml.SafeLoader), "--set")
        value = yaml.safe_load(value_text) if value_text.strip() else None
    except yaml.YAMLError as exc:
        raise SpecError(f"{path_text}: value is not valid YAML: {exc}", where="--set") from None
    model: type[BaseModel] | None = Spec
    node: Any = raw
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        if model is not None:
            if part not in model.model_fields:
                close = difflib.get_close_matches(part, list(model.model_fields), n=1)
                hint = f" (did you mean '{close[0]}'?)" if close else ""
                prefix = ".".join(parts[:i]) or "the spec"
                raise SpecError(
                    f"{path_text}: '{part}' is not a field of {prefix}{hint}", where="--set"
                )
            free = part in _FREE_FORM
            next_model = None if free else _unwrap_model(model.model_fields[part].annotation)
            if not last and next_model is None and not free:
                raise SpecError(
                    f"{path_text}: '{part}' is a value, it has no field '{parts[i + 1]}'",
                    where="--set",
                )
            model = next_model
        if last:
            # a mapping given for a section merges into it: --set 'probe={k: 2}' changes k
            # and keeps the section's other keys (a free-form mapping is replaced whole)
            old = node.get(part)
            if isinstance(value, dict) and isinstance(old, dict) and model is not None:
                value = {**old, **value}
            node[part] = value
        else:
            child = node.get(part)
            if not isinstance(child, dict):
                child = {}
                node[part] = child
            node = child


# the short names a search space may use for the fields people tune most
SHORTHANDS = {"bins": "actions.bins", "k": "probe.k", "runs": "probe.runs"}


def spec_path(name: str) -> str:
    return SHORTHANDS.get(name, name)


def check_search_space(spec: Spec) -> None:
    """Every parameter of ``search.space`` must name a spec field (checked at load time, so
    ``validate`` catches a misspelt parameter before a study starts)."""
    if spec.search is None:
        return
    for name, domain in spec.search.space.items():
        probe_value = domain[0] if isinstance(domain, list) and domain else 1
        if isinstance(domain, list) and not domain:
            raise SpecError(
                "an empty list has nothing to try", where=spec.where(f"search.space.{name}")
            )
        try:
            apply_override({}, f"{spec_path(name)}={probe_value!r}")
        except SpecError as exc:
            raise SpecError(
                exc.message.removeprefix(f"{spec_path(name)}: "),
                where=spec.where(f"search.space.{name}"),
            ) from None
    if spec.search.grid:
        ranges = [n for n, d in spec.search.space.items() if isinstance(d, RangeSpec)]
        if ranges:
            raise SpecError(
                "grid mode needs a list of values for every parameter",
                where=spec.where(f"search.space.{ranges[0]}"),
            )


SHIPPED_SPECS = Path(__file__).parent / "specs"


def shipped_specs() -> list[str]:
    """The names of the specs that ship in the package (``posetsearch init NAME``)."""
    return sorted(p.stem for p in SHIPPED_SPECS.glob("*.yaml"))


def resolve_spec_path(path: str | Path) -> Path:
    """``path`` itself, or for a bare name that is no file here (``hopper``), the shipped
    spec of that name."""
    path = Path(path)
    if not path.exists() and path.suffix == "" and path.parent == Path("."):
        shipped = SHIPPED_SPECS / f"{path.name}.yaml"
        if shipped.is_file():
            return shipped
    return path


def load_spec(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> Spec:
    """Read, override and validate a spec file (or a shipped spec by its bare name, e.g.
    ``hopper``); every problem raises a :class:`SpecError`."""
    path = resolve_spec_path(path)
    source = str(path)
    text = _read_spec_text(path, source)
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
        check_yaml_tree(root, source)
        raw = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{source}:{mark.line + 1}" if mark is not None else source
        problem = getattr(exc, "problem", None) or str(exc)
        raise SpecError(f"malformed YAML: {problem}", where=where) from None
    if raw is None:
        raise SpecError("spec file is empty", where=source)
    if not isinstance(raw, dict):
        raise SpecError(
            f"a spec is a mapping of sections, got a YAML {type(raw).__name__}", where=source
        )
    for override in overrides:
        apply_override(raw, override)
    raw.setdefault("name", path.stem)
    spec = validate_spec_data(raw, source=source, root=root)
    check_search_space(spec)
    return spec


def validate_spec_data(raw: Any, source: str = "<spec>", root: yaml.Node | None = None) -> Spec:
    """Validate an already-parsed spec mapping (used by the loader and by tuning overrides)."""
    try:
        spec = Spec.model_validate(raw)
    except ValidationError as exc:
        raise SpecError(
            "invalid spec\n" + _describe(exc.errors(), source, root), where=source
        ) from None
    spec._source = source
    spec._lines = _line_index(root)
    return spec


def _line_index(root: yaml.Node | None, prefix: str = "") -> dict[str, int]:
    """Dotted field path -> 1-based line of its key, for messages found after validation."""
    lines: dict[str, int] = {}
    if isinstance(root, yaml.MappingNode):
        for key, value in root.value:
            path = f"{prefix}{key.value}"
            lines[path] = key.start_mark.line + 1
            lines.update(_line_index(value, path + "."))
    return lines


def spec_json_schema() -> dict[str, Any]:
    """The spec's JSON Schema, for editor completion (``posetsearch schema spec``)."""
    return Spec.model_json_schema()


def spec_to_yaml(spec: Spec) -> str:
    """The resolved spec as YAML, as written beside every run's outputs."""
    return yaml.safe_dump(spec.model_dump(mode="json"), sort_keys=False)
