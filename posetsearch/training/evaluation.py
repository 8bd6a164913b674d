"""Play a trained run's greedy policy: ``posetsearch evaluate`` (RL Zoo's ``enjoy``).

A training run's folder holds everything needed: ``spec.resolved.yaml`` (env, bins, network),
``checkpoint.pt`` (the last weights) and ``best.pt`` (the best evaluation's weights). Noisy
layers play at their mean weights, as the run's own evaluations do.
"""

from __future__ import annotations

import dataclasses
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import gymnasium as gym
import numpy as np
import torch

from posetsearch.agent.network import BranchingQNetwork
from posetsearch.agent.trainer import build_network, warn_cut_episode
from posetsearch.envs.discretise import DiscretiseActions, ModuleInfo
from posetsearch.envs.make import make_env
from posetsearch.errors import RunFolderError
from posetsearch.optional import optional_import
from posetsearch.planning.planner import make_plan
from posetsearch.planning.trainer_plan import resolve_device
from posetsearch.running.checkpoints import has_checkpoint, load_checkpoint_and_source
from posetsearch.spec import Spec, load_spec
from posetsearch.structure import Structure
from posetsearch.training.stage2 import BEST_FILE, LAST_FILE

Which = Literal["best", "last"]


@dataclass
class LoadedPolicy:
    """A run's network with the weights of one checkpoint, and what it was trained on."""

    spec: Spec
    modules: list[ModuleInfo]
    structure: Structure
    net: BranchingQNetwork
    checkpoint: Path
    step: int
    table_MK: np.ndarray  # bin -> continuous action value, per module
    obs_dim: int
    notes: tuple[str, ...] = ()  # e.g. that best.pt was torn and its previous copy played
    device: str = "cpu"

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The greedy bins at one observation."""
        with torch.inference_mode():
            x = torch.as_tensor(obs, dtype=torch.float32, device=self.device).unsqueeze(0)
            return self.net(x)[0].argmax(dim=-1).cpu().numpy()


def checkpoint_path(run_dir: Path, which: Which) -> Path:
    """``best.pt`` or ``checkpoint.pt`` of a training run, or a clear error."""

    run_dir = Path(run_dir)
    if not (run_dir / "spec.resolved.yaml").is_file():
        raise RunFolderError(
            "is not a training run folder (no spec.resolved.yaml): give the --out folder of "
            "`posetsearch train`",
            where=str(run_dir),
        )

    path = run_dir / (BEST_FILE if which == "best" else LAST_FILE)
    if not has_checkpoint(path):  # a missing file whose .prev is intact is still played
        other = "last" if which == "best" else "best"
        raise RunFolderError(
            f"has no {path.name} (a run saves best.pt at its first evaluation and checkpoint.pt "
            f"at its first evaluation or when it ends); try --checkpoint {other}",
            where=str(run_dir),
        )
    return path


def load_policy(run_dir: Path, which: Which = "best", device: str = "cpu") -> LoadedPolicy:
    """The run's network with the weights of ``which`` checkpoint, on ``device`` (``auto``:
    CUDA where there is one)."""

    if device not in ("auto", "cpu", "cuda"):
        raise RunFolderError(f"{device!r}: choose auto, cpu or cuda", where="--device")
    device = resolve_device(device)
    path = checkpoint_path(run_dir, which)
    spec = load_spec(Path(run_dir) / "spec.resolved.yaml")
    spec = spec.model_copy(update={"device": "cpu"})
    modules = make_plan(spec).modules
    state, notes, path = load_checkpoint_and_source(path)
    try:
        levels = tuple(tuple(level) for level in state["structure"])
        structure = Structure(levels, bool(state.get("independent", False)), label="trained")
        structure.check_partition([m.name for m in modules], where=str(path))
        env = DiscretiseActions(make_env(spec.env), modules)
        obs_dim = int(env.observation_space.shape[0])
        weights = state["learner"]["online"]
        algorithm = state.get("algorithm", spec.agent.algorithm)  # recorded with the weights
        net = build_network(spec.network, algorithm, modules, structure, obs_dim)
        net.load_state_dict(weights)
    except (KeyError, TypeError, RuntimeError, IndexError, ValueError, AttributeError) as exc:
        raise RunFolderError(
            f"does not fit this run's spec ({type(exc).__name__}: {str(exc)[:200]})",
            where=str(path),
        ) from None
    bad = [
        name
        for name, tensor in net.state_dict().items()
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all())
    ]
    if bad:  # a diverged run's weights: every action would be argmax of NaN
        raise RunFolderError(
            f"holds weights that are not finite (NaN or infinite) in {', '.join(bad[:3])}"
            + (f" and {len(bad) - 3} more" if len(bad) > 3 else "")
            + "; try --checkpoint last or best, or train again",
            where=str(path),
        )
    net.to(device).eval()
    table_MK = env.table_MK.copy()
    env.close()
    step = state.get("step", 0)
    if type(step) is not int or step < 0:
        raise RunFolderError(f"its step is {str(step)[:40]!r}, not a step count", where=str(path))
    return LoadedPolicy(spec, modules, structure, net, path, step, table_MK, obs_dim, tuple(notes))


@dataclass(frozen=True)
class EvaluateResult:
    run_dir: Path
    checkpoint: Path
    step: int
    returns: list[float]
    lengths: list[int]
    video_dir: Path | None = None
    notes: tuple[str, ...] = ()

    @property
    def mean(self) -> float:
        return float(np.mean(self.returns))

    @property
    def std(self) -> float:
        return float(np.std(self.returns))

    def to_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data.update(mean=self.mean, std=self.std)
        return {k: str(v) if isinstance(v, Path) else v for k, v in data.items()}

    def render(self) -> str:
        lines = [
            f"{self.checkpoint.name} of {self.run_dir} (step {self.step:,}): mean return "
            f"{self.mean:.1f} +/- {self.std:.1f} over {len(self.returns)} greedy episode(s) "
            f"(lengths {min(self.lengths)}-{max(self.lengths)})"
        ]
        if self.video_dir is not None:
            lines.append(f"  videos in {self.video_dir}")
        lines += [f"  note: {note}" for note in self.notes]
        return "\n".join(lines)


def evaluate_run(
    run_dir: Path,
    episodes: int = 10,
    which: Which = "best",
    video_dir: Path | None = None,
    seed: int | None = None,
    device: str = "cpu",
    quiet: bool = True,
) -> EvaluateResult:
    """Play ``episodes`` greedy episodes with a trained run's weights; ``video_dir`` records
    them with gymnasium's ``RecordVideo`` (needs moviepy and an offscreen renderer). Unless
    ``quiet``, each episode's return is said on stderr as it ends."""

    if episodes < 1:
        raise RunFolderError("must be at least 1", where="--episodes")
    if seed is not None and not 0 <= seed <= 2**32 - 1 - episodes:
        raise RunFolderError(
            f"{seed} is not a seed: episode i resets with seed + i, which must lie in 0..2**32-1",
            where="--seed",
        )
    policy = load_policy(Path(run_dir), which, device)
    env = make_env(policy.spec.env, render_mode="rgb_array" if video_dir else None)
    if video_dir is not None:
        env = _recording(env, Path(video_dir))
    env = DiscretiseActions(env, policy.modules)
    returns, lengths = [], []
    base = policy.spec.seed + 2_000_003 if seed is None else seed  # not the training episodes
    try:
        for i in range(episodes):
            obs, _ = env.reset(seed=base + i)
            total, length, done = 0.0, 0, False
            while not done:
                obs, reward, terminated, truncated, _ = env.step(policy.act(obs))
                total, length = total + float(reward), length + 1
                done = terminated or truncated
                if not done and length >= policy.spec.train.eval_max_steps:
                    warn_cut_episode(policy.spec.env.id, policy.spec.train.eval_max_steps)
                    break
            returns.append(total)
            lengths.append(length)
            if not quiet:
                sys.stderr.write(
                    f"  episode {i + 1}/{episodes}: return {total:.1f} ({length} steps)\n"
                )
    finally:
        env.close()
    return EvaluateResult(
        Path(run_dir), policy.checkpoint, policy.step, returns, lengths, video_dir, policy.notes
    )


def _recording(env: gym.Env, video_dir: Path) -> gym.Env:

    optional_import(  # RecordVideo writes with moviepy
        "moviepy",
        message="recording needs moviepy: pip install 'posetsearch[video]'",
        where="--video",
        error=RunFolderError,
    )
    if video_dir.exists() and not video_dir.is_dir():
        raise RunFolderError("is not a folder; give a new folder for the videos", str(video_dir))
    if video_dir.exists() and any(video_dir.iterdir()):
        raise RunFolderError("is not empty; choose a new folder for the videos", str(video_dir))

    if not os.environ.get("DISPLAY"):  # headless: MuJoCo renders offscreen through EGL
        os.environ.setdefault("MUJOCO_GL", "egl")
    return gym.wrappers.RecordVideo(
        env, str(video_dir), episode_trigger=lambda _: True, disable_logger=True
    )
