"""Per-module bin indices <-> the continuous Box action."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import gymnasium as gym
import numpy as np


@dataclass(frozen=True)
class ModuleInfo:
    """One action module: a dimension of the Box action space, discretised into ``bins``."""

    name: str
    index: int
    bins: int
    low: float
    high: float


def bin_values(module: ModuleInfo) -> np.ndarray:
    """The ``bins`` evenly spaced action values of one module, both bounds included."""
    return np.linspace(module.low, module.high, module.bins)


class DiscretiseActions(gym.ActionWrapper):
    """Make a ``Box`` env take one bin index per dimension (a ``MultiDiscrete`` action)."""

    def __init__(self, env: gym.Env, modules: Sequence[ModuleInfo]) -> None:
        super().__init__(env)
        self.modules = list(modules)
        self.action_space = gym.spaces.MultiDiscrete([m.bins for m in self.modules])
        k = max(m.bins for m in self.modules)
        # Padded table of values: row i holds module i's bins (padding never indexed).
        self.table_MK = np.zeros((len(self.modules), k), dtype=np.float64)
        for i, m in enumerate(self.modules):
            self.table_MK[i, : m.bins] = bin_values(m)
        self._rows = np.arange(len(self.modules))
        self._dtype = env.action_space.dtype

    def action(self, action: np.ndarray) -> np.ndarray:
        return self.table_MK[self._rows, np.asarray(action)].astype(self._dtype)

    def to_bins(self, continuous: np.ndarray) -> np.ndarray:
        """Nearest bin of each dimension for a continuous action (clipped to the bounds)."""
        lows = np.array([m.low for m in self.modules])
        highs = np.array([m.high for m in self.modules])
        bins = np.array([m.bins for m in self.modules])
        frac = (np.clip(continuous, lows, highs) - lows) / (highs - lows)
        return np.rint(frac * (bins - 1)).astype(np.int64)
