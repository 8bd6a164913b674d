"""TensorBoard logging as a training-loop callback (``log.tensorboard`` / ``--tensorboard``).

Tags (x axis: env steps):
- ``episode/return``, ``episode/length``: every training episode;
- ``eval/return``: every evaluation;
- ``train/td_loss``, ``train/epsilon``, ``train/steps_per_second``, ``q/mean_max/<module>``:
  every ``log.every`` steps; the max-Q of a module is the largest Q over its bins at the
  observation acted on, averaged over the steps since the last point;
- ``uncertainty/<module>``: in stage 1, each module's u after every episode (the series
  the clustering reads).

Per step the callback adds one small tensor to a running sum; everything else happens every
``log.every`` steps or at episode ends, so logging stays cheap (benchmarks/bench_logging.py).
"""

from __future__ import annotations

import math
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from posetsearch.errors import PosetsearchError
from posetsearch.optional import optional_import

LOG_FOLDER = "tensorboard"


def _summary_writer(log_dir: Path) -> Any:
    tensorboard = optional_import(
        "torch.utils.tensorboard",
        message="TensorBoard logging needs the tensorboard package: pip install "
        "'posetsearch[tensorboard]'",
        where="log.tensorboard",
    )
    _check_writable(log_dir)
    return tensorboard.SummaryWriter(str(log_dir))


def _check_writable(log_dir: Path) -> None:
    """Make ``log_dir`` and write a file in it before the writer exists: the writer creates
    its event file from a background thread, whose failure would print a thread's traceback
    beside (or instead of) a message."""

    try:
        log_dir.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=log_dir, prefix=".probe.", suffix=".tmp"):
            pass
    except OSError as exc:
        raise PosetsearchError(
            f"cannot write TensorBoard files there: {exc.strerror or exc}", where=str(log_dir)
        ) from None


class TensorBoardLogger:
    """A trainer callback writing the tags above into ``log_dir``; ``probe`` (stage 1's
    :class:`~posetsearch.probing.probes.UncertaintyProbe`, placed before this in the callback list)
    adds the modules' u."""

    def __init__(
        self, log_dir: Path, names: Sequence[str], every: int = 1000, probe: Any = None
    ) -> None:
        self.writer = _summary_writer(Path(log_dir))
        self.names, self.every, self.probe = list(names), int(every), probe
        self._q_sum_M: Any = None
        self._q_steps = 0
        self._last: tuple[int, float] | None = None

    def on_step(self, trainer: Any, info: Any) -> None:
        max_M = info.q_MK.amax(dim=-1)  # padding bins are -inf: never the max
        self._q_sum_M = max_M if self._q_sum_M is None else self._q_sum_M + max_M
        self._q_steps += 1
        if info.step % self.every == 0:
            self._write_training(trainer, info.step)

    def _write_training(self, trainer: Any, step: int) -> None:
        w, now = self.writer, time.perf_counter()
        if self._last is not None and now > self._last[1]:
            w.add_scalar(
                "train/steps_per_second", (step - self._last[0]) / (now - self._last[1]), step
            )
        self._last = (step, now)
        w.add_scalar("train/epsilon", trainer.epsilon, step)
        loss = trainer.learner.last_loss
        if math.isfinite(loss):  # nan until the first update
            w.add_scalar("train/td_loss", loss, step)
        mean_M = (self._q_sum_M / self._q_steps).tolist()
        for name, value in zip(self.names, mean_M, strict=True):
            w.add_scalar(f"q/mean_max/{name}", value, step)
        self._q_sum_M, self._q_steps = None, 0

    def on_episode_end(self, trainer: Any, info: Any) -> bool:
        w = self.writer
        w.add_scalar("episode/return", info.ret, info.step)
        w.add_scalar("episode/length", info.length, info.step)
        if info.eval_return is not None:
            w.add_scalar("eval/return", info.eval_return, info.step)
        rows = getattr(self.probe, "rows", None)
        if rows and rows[-1][0] == info.episode:
            for name, u in zip(self.names, rows[-1][3], strict=True):
                if math.isfinite(u):
                    w.add_scalar(f"uncertainty/{name}", u, info.step)
        if self._last is None:
            self._last = (info.step, time.perf_counter())
        return False

    def log_eval(self, eval_return: float, step: int) -> None:
        """An evaluation made outside the loop (a run's final one)."""
        self.writer.add_scalar("eval/return", eval_return, step)

    def close(self) -> None:
        self.writer.flush()
        self.writer.close()


def tensorboard_callbacks(spec: Any, run_dir: Path, names: Sequence[str], probe: Any = None):
    """``[TensorBoardLogger]`` into ``run_dir/tensorboard`` when the spec asks, else ``[]``."""
    if not spec.log.tensorboard:
        return []
    return [TensorBoardLogger(Path(run_dir) / LOG_FOLDER, names, spec.log.every, probe)]
