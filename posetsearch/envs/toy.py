"""A MuJoCo-free environment whose action dimensions have a known order of importance.

Each step shows two targets ``t0, t1`` in [-1, 1] and pays
``-(4 (a0 - t0)^2 + (a1 - t1)^2 + (a2 - a0)^2) / 6``:
``lead`` (a0) decides most of the reward, ``follow`` (a2) must copy ``lead``, and ``minor``
(a1) matters little. A confident module is one whose Q-values spread widely across its bins,
so inference should put ``lead`` alone on top. Tests use it to check that the *method*
recovers a known answer, in seconds.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np


class ToyOrderEnv(gym.Env):
    """Three action dimensions in [-1, 1]; ``lead`` matters most (the known top level)."""

    metadata: dict[str, Any] = {"render_modes": []}
    module_names = ("lead", "minor", "follow")

    def __init__(self, episode_length: int = 25, weights: tuple[float, float, float] = (4, 1, 1)):
        self.episode_length = int(episode_length)
        self.weights = np.asarray(weights, dtype=np.float64)
        self.observation_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        self._targets = np.zeros(2)
        self._t = 0

    def _obs(self) -> np.ndarray:
        return self._targets.astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._t = 0
        self._targets = self.np_random.uniform(-1.0, 1.0, size=2)
        return self._obs(), {}

    def step(self, action: np.ndarray):
        a = np.asarray(action, dtype=np.float64)
        errors = np.array(
            [(a[0] - self._targets[0]) ** 2, (a[1] - self._targets[1]) ** 2, (a[2] - a[0]) ** 2]
        )
        reward = -float(self.weights @ errors) / float(self.weights.sum())
        self._t += 1
        self._targets = self.np_random.uniform(-1.0, 1.0, size=2)
        truncated = self._t >= self.episode_length
        return self._obs(), reward, False, truncated, {}
