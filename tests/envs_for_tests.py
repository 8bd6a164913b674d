"""Small environments for tests: deliberately unusable spaces for the bad-input catalogue,
and a toy environment that can be told to hang mid-run."""

import multiprocessing
import os
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

from posetsearch.envs.toy import ToyOrderEnv


class UnboundedEnv(gym.Env):
    observation_space = gym.spaces.Box(-1, 1, shape=(2,))
    action_space = gym.spaces.Box(-np.inf, np.inf, shape=(2,))

    def reset(self, *, seed=None, options=None):
        return np.zeros(2, np.float32), {}

    def step(self, action):
        return np.zeros(2, np.float32), 0.0, False, False, {}


class FixedDimensionEnv(UnboundedEnv):
    """A second action dimension whose bounds are equal: nothing to discretise."""

    action_space = gym.spaces.Box(np.array([-1.0, 0.5]), np.array([1.0, 0.5]))


class StepRaisesEnv(UnboundedEnv):
    """Bounded actions; its step fails on the third call."""

    action_space = gym.spaces.Box(-1, 1, shape=(2,))

    def __init__(self, fault: str = "raise"):
        self.fault, self.t = fault, 0

    def step(self, action):
        self.t += 1
        obs, reward = np.zeros(2, np.float32), 0.0
        if self.t >= 3:
            if self.fault == "raise":
                raise ValueError("the simulator exploded")
            if self.fault == "shape":
                obs = np.zeros(3, np.float32)
            if self.fault == "reward":
                reward = "lots"
        return obs, reward, False, False, {}


class ImageActionEnv(UnboundedEnv):
    action_space = gym.spaces.Box(-1, 1, shape=(2, 2))


class Broken(gym.Env):
    def __init__(self):
        raise RuntimeError("this env always fails to start")


class NaNAfterEnv(gym.Env):
    """Ten-step episodes whose observations turn NaN from global step ``after`` on."""

    observation_space = gym.spaces.Box(-1, 1, shape=(2,))
    action_space = gym.spaces.Box(-1, 1, shape=(2,))

    def __init__(self, after: int = 55):
        self.after, self.t, self.total = after, 0, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {}

    def _obs(self):
        value = np.nan if self.total >= self.after else 0.1
        return np.full(2, value, np.float32)

    def step(self, action):
        self.t += 1
        self.total += 1
        return self._obs(), float(-np.sum(np.square(action))), False, self.t >= 10, {}


class HangingToyEnv(ToyOrderEnv):
    """``ToyOrderEnv`` that, when ``HANG_MARKER`` names a file, creates it after ``after`` steps
    in a `tune` worker process and then sleeps: a run a test can kill while it is certainly
    mid-trial, however fast the machine (polling for a RUNNING trial raced trials that take
    under a second). The coordinator's own reference run never hangs."""

    steps_in_process = 0

    def __init__(self, after: int = 300):
        super().__init__()
        self.after = after

    def step(self, action):
        marker = os.environ.get("HANG_MARKER")
        HangingToyEnv.steps_in_process += 1
        worker = multiprocessing.parent_process() is not None
        if marker and worker and HangingToyEnv.steps_in_process >= self.after:
            Path(marker).write_text(str(os.getpid()))  # the worker a test may watch end
            time.sleep(600)
        return super().step(action)


# --- misbehaving while stepped (the reliability catalogue) ------------------------------
class _Box(gym.Env):
    observation_space = gym.spaces.Box(-1, 1, (2,), np.float32)
    action_space = gym.spaces.Box(-1, 1, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(2, np.float32), {}


class NeverEndingEnv(_Box):
    """Episodes never end (no termination, no time limit)."""

    def step(self, action):
        return np.zeros(2, np.float32), float(-np.sum(np.square(action))), False, False, {}


class ExitingEnv(_Box):
    """Calls sys.exit(0) in step after a few steps."""

    def step(self, action):
        self.t += 1
        if self.t >= 5:
            sys.exit(0)
        return np.zeros(2, np.float32), 0.0, False, self.t >= 20, {}


class OddValuesEnv(_Box):
    """Returns ``value`` as the reward, or as ``terminated`` (``field``), at step 3."""

    def __init__(self, field: str = "reward", value: object = float("nan")):
        self.field, self.value = field, value

    def step(self, action):
        self.t += 1
        reward, terminated = 0.0, False
        if self.t == 3:
            if self.field == "reward":
                reward = self.value
            else:
                terminated = self.value
        return np.zeros(2, np.float32), reward, terminated, self.t >= 20, {}


class NoActionSpaceEnv(gym.Env):
    """A gymnasium Env that never sets its action space."""

    observation_space = gym.spaces.Box(-1, 1, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        return np.zeros(2, np.float32), {}
