"""A sailing game in the spirit of the paper's (which is not public).

The boat must reach a destination through varying wind and waves, around obstacles.
Its three continuous actions are not physically linked the way a robot's joints are:

- ``sail_rotation`` in [-1, 1]: the sail's angle to the hull, times 90 degrees;
- ``rudder`` in [-1, 1]: the turn rate, times ``max_turn`` (it bites more at speed);
- ``sail_opening`` in [-1, 1]: how much sail is out, from 0 (furled) to 1 (full).

Drive comes from the wind component across the sail, so the best sail rotation depends on
the wind's angle to the boat, while the opening scales it and the rudder steers. Rewards, as
the paper describes its game: 1.0 for reaching the destination (the episode ends), a
travelled-distance reward in [-0.01, 0.01] per step (progress towards the destination), and
-0.01 per collision with an obstacle or the edge of the map. Pure Python maths, no rendering:
tens of thousands of steps per second.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np


class SailingEnv(gym.Env):
    """Reach the destination; observation (14,), action (3,) in [-1, 1]."""

    metadata: dict[str, Any] = {"render_modes": []}
    module_names = ("sail_rotation", "rudder", "sail_opening")

    def __init__(
        self,
        size: float = 100.0,
        obstacles: int = 4,
        max_steps: int = 400,
        max_turn: float = 0.25,
        wave_strength: float = 0.15,
    ) -> None:
        self.size, self.n_obstacles, self.max_steps = float(size), int(obstacles), int(max_steps)
        self.max_turn, self.wave_strength = float(max_turn), float(wave_strength)
        self.observation_space = gym.spaces.Box(-1.0, 1.0, shape=(14,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        self.radius = 0.08 * self.size  # obstacle radius
        self.goal_radius = 0.05 * self.size

    # -- state ---------------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        r = self.np_random
        s = self.size
        self.pos = np.array([0.1 * s, r.uniform(0.1, 0.9) * s])
        self.goal = np.array([0.9 * s, r.uniform(0.1, 0.9) * s])
        self.heading = r.uniform(-0.5, 0.5)
        self.speed = 0.0
        self.wind_dir = r.uniform(-math.pi, math.pi)
        self.wind_strength = r.uniform(0.5, 1.0)
        self.obstacles = np.column_stack(
            [r.uniform(0.3, 0.7, self.n_obstacles) * s, r.uniform(0.1, 0.9, self.n_obstacles) * s]
        )
        self.t = 0
        self.collisions = 0
        return self._obs(), {}

    def _obs(self) -> np.ndarray:
        s = self.size
        to_goal = (self.goal - self.pos) / s
        rel_wind = self.wind_dir - self.heading
        d = np.linalg.norm(self.obstacles - self.pos, axis=1)
        k = int(np.argmin(d))
        near = (self.obstacles[k] - self.pos) / s
        return np.clip(
            np.array(
                [
                    *to_goal,
                    math.sin(self.heading),
                    math.cos(self.heading),
                    self.speed / 3.0,
                    math.sin(rel_wind),
                    math.cos(rel_wind),
                    self.wind_strength,
                    *near,
                    min(1.0, d[k] / s),
                    self.pos[0] / s * 2 - 1,
                    self.pos[1] / s * 2 - 1,
                    self.t / self.max_steps,
                ],
                dtype=np.float32,
            ),
            -1.0,
            1.0,
        )

    # -- dynamics ------------------------------------------------------------------------------

    def step(self, action: np.ndarray):
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        r = self.np_random
        sail = a[0] * math.pi / 2  # sail angle to the hull
        opening = (a[2] + 1.0) / 2.0
        # the wind turns and gusts slowly; waves push the boat about
        self.wind_dir += r.normal(0.0, 0.03)
        self.wind_strength = float(np.clip(self.wind_strength + r.normal(0.0, 0.02), 0.3, 1.2))
        rel_wind = self.wind_dir - self.heading  # direction the wind blows towards, hull frame
        # lift: wind across the sail, projected on the hull (no drive sailing into the wind)
        attack = rel_wind - sail
        drive = self.wind_strength * opening * abs(math.sin(attack)) * math.cos(sail)
        drive *= 1.0 if math.cos(rel_wind) > -0.7 else 0.2
        self.speed = 0.85 * self.speed + 0.6 * max(0.0, drive)
        self.heading += a[1] * self.max_turn * min(1.0, 0.3 + self.speed)
        waves = r.normal(0.0, self.wave_strength, size=2)
        before = float(np.linalg.norm(self.goal - self.pos))
        step = self.speed * np.array([math.cos(self.heading), math.sin(self.heading)]) + waves
        new = self.pos + step
        reward = 0.0
        hit = bool(np.any(np.linalg.norm(self.obstacles - new, axis=1) < self.radius))
        off = bool(np.any(new < 0.0) or np.any(new > self.size))
        if hit or off:
            self.collisions += 1
            reward -= 0.01
            self.speed *= 0.2
            new = np.clip(self.pos - 0.3 * step, 0.0, self.size)  # bounce back
        self.pos = new
        after = float(np.linalg.norm(self.goal - self.pos))
        reward += float(np.clip((before - after) / 3.0 * 0.01, -0.01, 0.01))
        self.t += 1
        terminated = after < self.goal_radius
        if terminated:
            reward += 1.0
        truncated = self.t >= self.max_steps
        return self._obs(), reward, terminated, truncated, {"collisions": self.collisions}
