"""Small environments with deliberately unusable spaces, for the bad-input catalogue."""

import gymnasium as gym
import numpy as np


class UnboundedEnv(gym.Env):
    observation_space = gym.spaces.Box(-1, 1, shape=(2,))
    action_space = gym.spaces.Box(-np.inf, np.inf, shape=(2,))

    def reset(self, *, seed=None, options=None):
        return np.zeros(2, np.float32), {}

    def step(self, action):
        return np.zeros(2, np.float32), 0.0, False, False, {}


class ImageActionEnv(UnboundedEnv):
    action_space = gym.spaces.Box(-1, 1, shape=(2, 2))


class Broken(gym.Env):
    def __init__(self):
        raise RuntimeError("this env always fails to start")
