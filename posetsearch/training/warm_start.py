"""Stage 2 from stage 1: a structured network that starts as a stage-1 run's parallel one.

Stage 1 trains ``n`` parallel agents to find the structure; without this, stage 2 starts
from nothing and their training is thrown away. A structured network holds every
parameter of the parallel one (the trunk, each module's layers) plus the first-layer rows
through which a module reads the softmax of the modules above it. Copying the former and
zeroing the latter gives a structured network whose Q-values equal the stage-1 network's
at every input (its greedy and its noisy passes alike): it starts as exactly what stage 1
learned, and learns from there to use its parents. Its replay buffer starts from the
stage-1 run's experience, and its exploration schedule (epsilon, the warm-up) continues
from the steps that run spent.

A stage-1 run keeps what this needs only when its inference was made with
``infer --keep-checkpoints``: ``traces/run_<i>/final.pt`` (the weights, and the replay
at 4 x obs dims + modules + 9 bytes a step it holds).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from posetsearch.agent.network import BranchingQNetwork
from posetsearch.agent.trainer import Trainer
from posetsearch.envs.discretise import ModuleInfo
from posetsearch.errors import RunFolderError
from posetsearch.probing.stage1 import FINAL_FILE
from posetsearch.running.checkpoints import has_checkpoint, load_checkpoint


@dataclass(frozen=True)
class Stage1Start:
    """A kept stage-1 run to start from: its folder, index, what it spent, and its state."""

    run_dir: Path
    run: int
    steps: int
    episodes: int
    online: dict[str, torch.Tensor]
    replay: dict[str, Any]

    def record(self) -> dict[str, Any]:
        """What a training run's summary says of where it started."""
        return {
            "stage1_run": str(self.run_dir),
            "run": self.run,
            "steps": self.steps,
            "episodes": self.episodes,
        }


def read_stage1_start(
    run_dir: Path, modules: Sequence[ModuleInfo], algorithm: str, where: str = "--from-stage1"
) -> Stage1Start:
    """The kept state of stage-1 run folder ``run_dir`` (``<infer>/traces/run_<i>``), checked
    against the modules and the agent the training run will have."""

    run_dir = Path(run_dir)
    path = run_dir / FINAL_FILE
    if not has_checkpoint(path):
        raise RunFolderError(
            f"{run_dir} holds no {FINAL_FILE}: give a stage-1 run folder "
            "(<infer --out>/traces/run_<i>) of an inference made with "
            "`posetsearch infer --keep-checkpoints`",
            where=where,
        )
    state, _notes = load_checkpoint(path)
    try:
        names = list(state["modules"])
        levels = state["structure"]
        online, replay = state["learner"]["online"], state["replay"]
        run_algorithm = state.get("algorithm")
        steps, episodes = int(state["step"]), int(state["episode"])
    except (KeyError, TypeError) as exc:
        raise RunFolderError(
            f"is not a kept stage-1 run (no {exc})", where=f"{where} {path}"
        ) from None
    mine = [m.name for m in modules]
    if names != mine:
        raise RunFolderError(
            f"the stage-1 run's modules are {names}, this spec's {mine}: start from a stage-1 "
            "run of the same environment and actions",
            where=f"{where} {run_dir}",
        )
    if len(levels) != 1:
        raise RunFolderError(
            "is not a stage-1 run (its network is not the parallel structure)",
            where=f"{where} {run_dir}",
        )
    if run_algorithm != algorithm:
        raise RunFolderError(
            f"the stage-1 run trained {run_algorithm}, this run trains {algorithm} "
            "(agent.algorithm): their networks differ (noisy layers)",
            where=f"{where} {run_dir}",
        )
    run = int(run_dir.name.removeprefix("run_")) if run_dir.name.startswith("run_") else 0
    return Stage1Start(run_dir, run, steps, episodes, online, replay)


def structured_weights(
    parallel: dict[str, torch.Tensor], net: BranchingQNetwork
) -> dict[str, torch.Tensor]:
    """``net``'s state dict holding the parallel network's function: every parameter the
    two share copied into ``net``'s level order, the rows that read the modules above zero.

    Raises :class:`RunFolderError` when the sizes differ (another trunk, module width, bins)."""
    target = net.state_dict()
    order = list(net.order)  # module index at each position of the level order
    h = net.first_width
    out: dict[str, torch.Tensor] = {}
    for name, value in target.items():
        if name.startswith("reads."):
            out[name] = torch.zeros_like(value)  # no parent speaks yet
            continue
        if name not in parallel:
            raise RunFolderError(
                f"the stage-1 network has no {name!r}: its network section differs from this "
                "spec's (network.*)",
                where="--from-stage1",
            )
        source = parallel[name]
        if name.startswith("first."):
            # columns (weights) or entries (biases) in blocks of h per module
            blocks = source.reshape(*source.shape[:-1], -1, h)
            moved = blocks[..., order, :].reshape(source.shape)
        elif name.startswith(("layers.", "value.")):
            moved = source[order]  # grouped per module, dim 0
        else:  # the trunk and its norms: shared by every module
            moved = source
        if moved.shape != value.shape:
            raise RunFolderError(
                f"the stage-1 network's {name} has shape {tuple(source.shape)}, this spec's "
                f"network {tuple(value.shape)}: give the same network.* and actions.bins",
                where="--from-stage1",
            )
        out[name] = moved.clone()
    return out


def start_from_stage1(trainer: Trainer, start: Stage1Start) -> None:
    """Give a fresh trainer the stage-1 run's function, experience and schedule."""
    if trainer.structure.independent:
        raise RunFolderError(
            "an independent structure has a trunk per module; stage 1's shared trunk does not "
            "map onto it",
            where="--from-stage1",
        )
    weights = structured_weights(start.online, trainer.net)
    trainer.net.load_state_dict(weights)
    trainer.learner.sync_target()
    try:
        trainer.buffer.load_state_dict(start.replay)
    except (KeyError, ValueError, RuntimeError) as exc:
        raise RunFolderError(
            f"its replay does not fit this run's buffer ({exc}); give the same agent.buffer_size",
            where=f"--from-stage1 {start.run_dir}",
        ) from None
    trainer.schedule_offset = start.steps
    trainer.started_from = start.record()
