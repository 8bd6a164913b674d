"""Stage-1 callbacks: the uncertainty probes (docs/concepts.md section 4) and the stop rule
(docs/concepts.md section 5).

Both attach to :class:`posetsearch.agent.trainer.Trainer` as callbacks; the loop is unchanged.
Higher u = less confident = lower in the hierarchy, for both estimators.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import torch

from posetsearch.agent.network import BranchingQNetwork
from posetsearch.agent.trainer import EpisodeInfo, PeriodicCheckpoint, StepInfo, Trainer
from posetsearch.clustering.cluster import infer_levels
from posetsearch.errors import RunFolderError
from posetsearch.running.runs import atomic_write_text
from posetsearch.spec import ClusterSpec


def q_spread_MK(
    q_MK: torch.Tensor, valid_MK: torch.Tensor | None, statistic: str = "variance"
) -> torch.Tensor:
    """Within-vector spread of each module's Q-values over its real bins, shape (M,):
    the population ``variance`` (the paper's Eq. 6) or its square root, the ``std`` (what the
    authors' code records)."""
    if valid_MK is None:
        var = q_MK.var(dim=-1, correction=0)
    else:
        q = torch.where(valid_MK, q_MK, torch.zeros_like(q_MK))
        count = valid_MK.sum(dim=-1)
        mean = q.sum(dim=-1) / count
        dev = torch.where(valid_MK, q_MK - mean.unsqueeze(-1), torch.zeros_like(q_MK))
        var = (dev * dev).sum(dim=-1) / count
    return var.sqrt() if statistic == "std" else var


def sigma_spread(net: BranchingQNetwork, modules: int, statistic: str = "layers") -> np.ndarray:
    """u_sigma per module. ``layers`` (the authors'): the std of each of the module's noisy
    layers' weight sigmas, averaged with each layer's weight count as its weight. ``union``:
    the std over the union of all its sigmas, weights and noisy biases; at initialisation
    every layer holds sigma0 / sqrt(fan_in), so this std measures the gap between the layers'
    fan-ins more than anything a module learnt."""
    values = []
    with torch.no_grad():
        for i in range(modules):
            if statistic == "union":
                flat = torch.cat([t.reshape(-1) for t in net.module_sigmas(i)])
                values.append(float(flat.std(correction=0)))
                continue
            layers = net.module_layer_sigmas(i)
            counts = [t.numel() for t in layers]
            stds = [float(t.std(correction=0)) for t in layers]
            values.append(sum(n * v for n, v in zip(counts, stds, strict=True)) / sum(counts))
    return np.array(values)


class QSpread:
    """u_q: ``u_i = -mean over the episode's steps of spread_j q_ij``, the spread being the
    ``std`` (the authors' code) or the ``variance`` (Eq. 6), from the Q-values acted on."""

    def __init__(self, modules: int, q_statistic: str = "variance", **_: object) -> None:
        self.statistic = q_statistic
        self._sum: torch.Tensor | None = None
        self._count = 0

    def on_step(self, trainer: Trainer, info: StepInfo) -> None:
        spread = q_spread_MK(info.q_MK, trainer.valid_MK, self.statistic)
        self._sum = spread if self._sum is None else self._sum + spread
        self._count += 1

    def episode_values(self, trainer: Trainer) -> np.ndarray:
        u = (-(self._sum / max(self._count, 1))).cpu().numpy()
        self._sum, self._count = None, 0
        return u


class SigmaSpread:
    """u_sigma: the spread of each module's noisy-layer sigmas (Eq. 5, :func:`sigma_spread`),
    read from the network at the episode's end."""

    def __init__(self, modules: int, sigma_statistic: str = "layers", **_: object) -> None:
        self.modules, self.statistic = modules, sigma_statistic

    def on_step(self, trainer: Trainer, info: StepInfo) -> None:
        pass

    def episode_values(self, trainer: Trainer) -> np.ndarray:
        return sigma_spread(trainer.net, self.modules, self.statistic)


#: ``probe.estimator`` NAME -> its class, built with the module count and the probe's
#: statistics as keywords (each takes the ones it reads). A new estimator is one class with
#: ``on_step`` and ``episode_values`` registered here (docs/contributing.md).
ESTIMATORS: dict[str, Any] = {"q": QSpread, "sigma": SigmaSpread}


class UncertaintyProbe:
    """Records one u value per module after every episode and appends it to a CSV at once.

    ``q``: ``u_i = -mean over the episode's steps of spread_j q_ij``, the spread being the
    ``std`` (the authors' code) or the ``variance`` (Eq. 6).
    ``sigma``: ``u_i = `` the spread of module i's sigmas (Eq. 5; see :func:`sigma_spread`).
    """

    def __init__(
        self,
        estimator: str,
        names: list[str],
        path: Path | None = None,
        resume_episodes: int | None = None,
        q_statistic: str = "variance",
        sigma_statistic: str = "layers",
    ) -> None:
        """``resume_episodes``: continue the series at ``path`` after its first that many
        episodes (rows written after the checkpoint are dropped: the run replays them)."""
        self.estimator = estimator
        self.names = list(names)
        self.measure = ESTIMATORS[estimator](
            len(self.names), q_statistic=q_statistic, sigma_statistic=sigma_statistic
        )
        self.rows: list[tuple[int, int, float, list[float]]] = []  # episode, step, return, u
        self._file: TextIO | None = None
        if path is None:
            return
        path.parent.mkdir(parents=True, exist_ok=True)
        header = ",".join(["episode", "step", "return", *self.names]) + "\n"
        kept: list[str] = []
        if resume_episodes is not None and path.exists():
            lines = path.read_text(encoding="utf-8").splitlines()[1:]
            kept = lines[:resume_episodes]
            for line in kept:
                cells = line.split(",")
                self.rows.append(
                    (int(cells[0]), int(cells[1]), float(cells[2]), [float(c) for c in cells[3:]])
                )

        atomic_write_text(path, header + "".join(line + "\n" for line in kept))
        self._file = path.open("a", encoding="utf-8")

    def on_step(self, trainer: Trainer, info: StepInfo) -> None:
        self.measure.on_step(trainer, info)

    def on_episode_end(self, trainer: Trainer, info: EpisodeInfo) -> bool:
        values = [float(v) for v in self.measure.episode_values(trainer)]
        self.rows.append((info.episode, info.step, float(info.ret), values))
        if self._file is not None:
            cells = [str(info.episode), str(info.step), repr(float(info.ret))]
            try:
                self._file.write(",".join(cells + [repr(v) for v in values]) + "\n")
                self._file.flush()
            except OSError as exc:  # a full disk: name the file; resume drops a partial line
                raise RunFolderError(
                    f"cannot append to the series: {exc.strerror}. Rows before this episode "
                    "and the last checkpoint are intact; free space and resume with --resume",
                    where=self._file.name,
                ) from None
        return False

    def series_ME(self) -> np.ndarray:
        """The recorded series, modules x episodes."""
        return np.array([r[3] for r in self.rows], dtype=np.float64).T.reshape(len(self.names), -1)

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


class ScoreStopRule:
    """Algorithm 1: after ``warmup`` episodes, IS = moving mean return; stop at score >= S.

    ``S = IS + (k - 1) |IS|``, equal to ``k IS`` for positive IS and still a 50% (for k=1.5)
    improvement when IS <= 0, where ``k IS`` would be meaningless (a decision: docs/concepts.md
    section 5).
    """

    def __init__(self, warmup: int, k: float, window: int) -> None:
        self.warmup, self.k, self.window = warmup, k, window
        self.recent: deque[float] = deque(maxlen=window)
        self.initial_score: float | None = None
        self.target: float | None = None
        self.score: float | None = None
        self.reached = False
        self.stops = True  # False: measure IS, S and whether S was reached, but never stop
        self.note = ""

    def on_step(self, trainer: Trainer, info: StepInfo) -> None:
        pass

    def state_dict(self) -> dict:
        return {
            "recent": list(self.recent),
            "initial_score": self.initial_score,
            "target": self.target,
            "score": self.score,
            "reached": self.reached,
            "note": self.note,
        }

    def load_state_dict(self, state: dict) -> None:
        self.recent.extend(state["recent"])
        self.initial_score, self.target = state["initial_score"], state["target"]
        self.score, self.reached, self.note = state["score"], state["reached"], state["note"]

    def on_episode_end(self, trainer: Trainer, info: EpisodeInfo) -> bool:
        self.recent.append(float(info.ret))
        self.score = float(np.mean(self.recent))
        if info.episode == self.warmup:
            self.initial_score = self.score
            self.target = self.score + (self.k - 1.0) * abs(self.score)
            if self.score <= 0:
                self.note = (
                    f"IS = {self.score:.4g} <= 0: k x IS is meaningless, using "
                    f"S = IS + (k - 1) |IS| = {self.target:.4g}"
                )
            return False
        if self.target is not None and self.score >= self.target and not self.reached:
            self.reached = True
        return self.reached and self.stops


def _as_lists(levels: Sequence[Sequence[int]] | None) -> list | None:
    return None if levels is None else [list(level) for level in levels]


def _as_tuples(levels: Sequence[Sequence[int]] | None) -> tuple | None:
    return None if levels is None else tuple(tuple(level) for level in levels)


class SettledStopRule:
    """``probe.stop: settled``: stop once the structure inferred from this run's series so far
    has not changed for ``settle_episodes`` episodes (checked every ``every`` episodes, after
    the warm-up). It reads the series from the run's :class:`UncertaintyProbe`."""

    def __init__(
        self,
        probe: UncertaintyProbe,
        cluster: ClusterSpec,
        seed: int,
        warmup: int,
        settle_episodes: int,
        every: int,
        highest_on_top: bool = False,
    ) -> None:
        self.probe, self.cluster, self.seed = probe, cluster, seed
        self.highest_on_top = highest_on_top
        self.warmup, self.settle_episodes, self.every = warmup, settle_episodes, every
        self.levels: tuple | None = None
        self.since: int | None = None  # episode at which the current structure appeared
        self.reached = False
        self.history: list[tuple[int, tuple]] = []

    def on_step(self, trainer: Trainer, info: StepInfo) -> None:
        pass

    def state_dict(self) -> dict:
        return {
            "levels": _as_lists(self.levels),
            "since": self.since,
            "reached": self.reached,
            "history": [[ep, _as_lists(lv)] for ep, lv in self.history],
        }

    def load_state_dict(self, state: dict) -> None:
        self.levels, self.since = _as_tuples(state["levels"]), state["since"]
        self.reached = state["reached"]
        self.history = [(ep, _as_tuples(lv)) for ep, lv in state["history"]]

    def on_episode_end(self, trainer: Trainer, info: EpisodeInfo) -> bool:
        if info.episode < self.warmup or info.episode % self.every:
            return False

        levels = infer_levels(
            [self.probe.series_ME()], self.cluster, self.seed, self.highest_on_top
        )
        self.history.append((info.episode, levels))
        if levels != self.levels:
            self.levels, self.since = levels, info.episode
            return False
        if info.episode - self.since >= self.settle_episodes:
            self.reached = True
            return True
        return False


class EpisodesStopRule:
    """``probe.stop: episodes``: stop after a fixed number of episodes (the authors' protocol:
    Hopper 4000, Walker2d 6000, ...); the step guard still bounds the run."""

    def __init__(self, episodes: int) -> None:
        self.episodes = int(episodes)
        self.reached = False

    def on_step(self, trainer: Trainer, info: StepInfo) -> None:
        pass

    def state_dict(self) -> dict:
        return {"reached": self.reached}

    def load_state_dict(self, state: dict) -> None:
        self.reached = state["reached"]

    def on_episode_end(self, trainer: Trainer, info: EpisodeInfo) -> bool:
        self.reached = self.reached or info.episode >= self.episodes
        return self.reached


class StageCheckpointer(PeriodicCheckpoint):
    """Saves a resumable stage-1 checkpoint every ``every`` episodes or ``minutes``: the
    trainer's state plus the series count and the stop rules' state.

    It must come after the probe and stop rules in the callback list, so that what it saves
    includes this episode's values.
    """

    def __init__(
        self,
        path: Path,
        probe: UncertaintyProbe,
        rules: dict[str, Any],
        every: int,
        minutes: float,
        earlier: dict | None = None,
        started: float | None = None,
    ) -> None:
        # the run's wall and training time before a resume (the checkpoint it resumed from),
        # so that a resumed run's summary counts all of its time, not only the last part
        earlier = earlier or {}
        super().__init__(
            path,
            every,
            minutes,
            float(earlier.get("wall_seconds", 0.0)),
            float(earlier.get("train_seconds", 0.0)),
            started,
        )
        self.probe, self.rules = probe, rules

    def on_episode_end(self, trainer: Trainer, info: EpisodeInfo) -> bool:
        # the episode at which a stop rule ends the run is never saved: a run killed after
        # such a save and before its summary would resume past that episode and, its rule
        # already reached, train one episode more than the run it replays
        if any(r.reached and getattr(r, "stops", True) for r in self.rules.values()):
            return False
        return super().on_episode_end(trainer, info)

    def extra(self, trainer: Trainer) -> dict:
        return {
            "stage1": {
                "episodes": len(self.probe.rows),
                # under their own key: a rule may be named like a count ("episodes")
                "rules": {name: rule.state_dict() for name, rule in self.rules.items()},
                "elapsed": {
                    "wall_seconds": self.wall_seconds(),
                    "train_seconds": self.train_seconds(trainer),
                },
            }
        }
