"""Stage-1 callback: the dead units of each module (docs/concepts.md section 9).

Why apart from the probes: what it records is a diagnosis beside u, not u itself.
"""

from __future__ import annotations

from pathlib import Path
from typing import TextIO

import numpy as np
import torch

from posetsearch.agent.network import BranchingQNetwork, forward_pass
from posetsearch.agent.trainer import EpisodeInfo, StepInfo, Trainer
from posetsearch.errors import RunFolderError
from posetsearch.running.runs import atomic_write_text


def module_hidden_activity(net: BranchingQNetwork, obs_NI: torch.Tensor) -> list[torch.Tensor]:
    """Per module, a bool per hidden unit of its own layers (first layer, then each further
    hidden layer): True where the unit is positive for at least one of the observations, with
    the noisy layers at their mean weights (eval mode)."""

    m, h = net.m, net.first_width
    was_training = net.training
    net.eval()
    try:
        with torch.no_grad():
            fp = forward_pass(net, net.layer_weights(), obs_NI)
    finally:
        net.train(was_training)
    first = fp.first_out()  # wide (N, M*H) in level order, or grouped (M, N, H)
    if first.dim() == 2:
        first = first.view(first.shape[0], m, h).transpose(0, 1)
    layers = [first] + [fp.mid(i) for i in range(len(fp.mids))]  # each (M, N, H_i)
    active = [(layer > 0).any(dim=1) for layer in layers]  # (M, H_i), level order
    order = net.order  # level-order position -> module index
    by_index: list[torch.Tensor] = [torch.empty(0)] * m
    for p, i in enumerate(order):
        by_index[i] = torch.cat([a[p] for a in active])
    return by_index


class DeadUnitProbe:
    """Records, after every episode, per module the fraction of its hidden units that never
    activated over that episode's observations (dead ReLUs, which receive no gradient and
    keep their sigma at its initial value) and, for a noisy network, the fraction of its
    weight sigmas still exactly at their initial value. They are the module-specific part of
    u_sigma that is not diffusion (docs/concepts.md section 4); the run's ``dead_units.csv``.
    """

    def __init__(
        self,
        names: list[str],
        initial_sigmas: list[torch.Tensor] | None,
        path: Path | None = None,
        resume_episodes: int | None = None,
    ) -> None:
        self.names = list(names)
        self.initial = initial_sigmas
        self.columns = [f"{n}_dead" for n in self.names]
        if initial_sigmas is not None:
            self.columns += [f"{n}_sigma_at_init" for n in self.names]
        self.rows: list[list[float]] = []
        self._obs: list[np.ndarray] = []
        self._file: TextIO | None = None
        if path is None:
            return
        kept: list[str] = []
        if resume_episodes is not None and path.exists():
            kept = path.read_text(encoding="utf-8").splitlines()[1 : resume_episodes + 1]
            self.rows = [[float(c) for c in line.split(",")[2:]] for line in kept]

        header = ",".join(["episode", "step", *self.columns]) + "\n"
        atomic_write_text(path, header + "".join(line + "\n" for line in kept))
        self._file = path.open("a", encoding="utf-8")

    def on_step(self, trainer: Trainer, info: StepInfo) -> None:
        if info.obs is not None:
            self._obs.append(info.obs)

    def values(self, trainer: Trainer) -> list[float]:
        """This episode's fractions, in the order of :attr:`columns`."""
        net = trainer.net
        obs = torch.as_tensor(np.asarray(self._obs, dtype=np.float32), device=trainer.device)
        active = module_hidden_activity(net, obs)
        out = [1.0 - float(a.float().mean()) for a in active]
        if self.initial is not None:
            with torch.no_grad():
                for i, start in enumerate(self.initial):
                    now = torch.cat([t.reshape(-1) for t in net.module_layer_sigmas(i)])
                    out.append(float((now.cpu() == start).float().mean()))
        return out

    def on_episode_end(self, trainer: Trainer, info: EpisodeInfo) -> bool:
        if not self._obs:
            return False
        values = self.values(trainer)
        self._obs = []
        self.rows.append(values)
        if self._file is not None:
            cells = [str(info.episode), str(info.step)] + [repr(v) for v in values]
            try:
                self._file.write(",".join(cells) + "\n")
                self._file.flush()
            except OSError as exc:
                raise RunFolderError(
                    f"cannot append: {exc.strerror}; free space and resume with --resume",
                    where=self._file.name,
                ) from None
        return False

    def last(self) -> dict[str, dict[str, float]]:
        """The last episode's fractions per module: ``{"dead_units": {...}, "sigma_at_init":
        {...}}`` (the second for a noisy network only)."""
        if not self.rows:
            return {}
        row, m = self.rows[-1], len(self.names)
        out = {"dead_units": dict(zip(self.names, row[:m], strict=True))}
        if self.initial is not None:
            out["sigma_at_init"] = dict(zip(self.names, row[m:], strict=True))
        return out

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
