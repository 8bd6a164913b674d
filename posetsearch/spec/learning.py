"""The spec's learner: ``network``, ``agent`` (with its epsilon schedules), ``log``, ``train``."""

from __future__ import annotations

from typing import Literal

from pydantic import (
    Field,
    model_validator,
)

from posetsearch.spec.base import Float, Int, PosInt, Section

# network options only the autograd update trains (see NetworkSpec.autograd_only)
AUTOGRAD_ONLY: tuple[str, ...] = ("layer_norm", "dueling")


class NetworkSpec(Section):
    """The branching Q-network (docs/concepts.md section 2)."""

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
        "layers are noisy (the authors' code); true: every layer, the trunk's too.",
    )
    noisy_bias: bool = Field(
        default=False,
        description="noisy-ddqn only: noisy biases too. false: noise on the weights only (the "
        "authors' code); true: weights and biases (Fortunato et al.).",
    )
    module_bias: bool = Field(
        default=True,
        description="false: the action modules' layers have no bias at all, noisy or plain "
        "(the authors' noisy layers: x W only); the biases are held at zero and get no "
        "gradient. Biases change which hidden units die, which is what tells the modules' "
        "sigma spreads apart (docs/concepts.md section 9). Needs noisy_bias false.",
    )
    layer_norm: bool = Field(
        default=False,
        description="A LayerNorm after every trunk layer's ReLU (not in the paper). Only "
        "agent.engine autograd trains it; auto picks autograd.",
    )
    dueling: bool = Field(
        default=False,
        description="A dueling head per module (Wang et al. 2016; not in the paper): Q = V + "
        "A - mean(A), V from the module's last hidden layer. Needs module_hidden. Only "
        "agent.engine autograd trains it; auto picks autograd.",
    )

    @model_validator(mode="after")
    def _check_biases(self) -> NetworkSpec:
        if not self.module_bias and self.noisy_bias:
            raise ValueError(
                "module_bias false (no bias in the modules) cannot have noisy biases: set "
                "noisy_bias false"
            )
        return self

    def autograd_only(self) -> list[str]:
        """The options set here that only the autograd update trains (no hand-written
        derivative); ``agent.engine: manual`` refuses them, ``auto`` picks autograd."""
        return [f"network.{name}" for name in AUTOGRAD_ONLY if getattr(self, name)]


class EpsilonSpec(Section):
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


class AgentSpec(Section):
    """Double DQN per module (docs/concepts.md section 3)."""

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
        "(docs/concepts.md section 3, gymnasium's terminated vs truncated). false: every episode "
        "end is "
        "terminal, as the authors' code stored it.",
    )
    engine: Literal["auto", "autograd", "manual"] = Field(
        default="auto",
        description="How the update is computed. autograd: the network's forward pass with "
        "autograd and torch.optim.Adam, for every network option (the reference). manual: "
        "hand-written passes and the fused Adam kernel, faster on CPU, for the networks it "
        "covers. auto: manual where it covers the network, else autograd; the run's summary "
        "says which ran.",
    )
    compile: Literal["none", "inductor", "cudagraph"] = Field(
        default="none",
        description="autograd engine only: torch.compile the update's forward pass and loss "
        "(inductor; its backward is compiled with it), or also capture it as a CUDA graph "
        "(cudagraph, CUDA only). Compiling takes tens of seconds at the start of each run; "
        "auto never picks it (not measured faster on CPU here).",
    )


class LogSpec(Section):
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


class TrainSpec(Section):
    """Stage 2 (``posetsearch train``): budget, evaluation and checkpoints."""

    steps: PosInt = Field(default=1_000_000, description="Environment steps to train.")
    eval_every: PosInt = Field(
        default=50, description="Evaluate every this many training episodes (paper: 50)."
    )
    eval_games: PosInt = Field(default=30, description="Greedy games per evaluation (paper: 30).")
    eval_max_steps: PosInt = Field(
        default=10_000,
        description="An evaluation game that has not ended after this many steps is cut there "
        "(with a warning): a bound for an env with no time limit, whose greedy policy may never "
        "end an episode. MuJoCo's time limits (1,000 steps) end games first.",
    )
    threads: PosInt | None = Field(
        default=None,
        description="torch CPU threads. null: the run's share of the cores (all of them, split "
        "among a command's workers), fewer while other processes keep cores busy (read from "
        "the kernel's CPU counters at the start and every 10 s; the run's summary.json records "
        "each choice). Spinning threads on a loaded machine can slow a run several times over. "
        "Fix it (e.g. 1) for results that are bit-identical across runs and resumes.",
    )
    checkpoint_minutes: Float = Field(
        default=5.0,
        gt=0,
        description="Save a resumable state (checkpoint.pt plus resume.pt with the replay "
        "buffer and the curve so far) at every evaluation and at least every this many minutes.",
    )
