"""The engine learns: greedy evaluation on Hopper-v5 beats a random policy by a wide margin."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from conftest import write_spec

from posetsearch.api import train
from posetsearch.spec import load_spec

pytestmark = pytest.mark.slow  # every test trains to show learning

LEARN = """
name: learn
env: {id: Hopper-v5}
network: {trunk: [64, 64], module_hidden: [32]}
agent:
  learning_starts: 500
  buffer_size: 20000
  target_update: 500
  lr: 1.0e-3
  epsilon: {start: 1.0, end: 0.05, decay_steps: 3000}
train: {steps: 10000, eval_every: 1000, eval_games: 10}
"""


def random_return(episodes: int = 30, seed: int = 0) -> float:
    env = gym.make("Hopper-v5")
    env.reset(seed=seed)
    env.action_space.seed(seed)
    total = []
    for _ in range(episodes):
        env.reset()
        ret, done = 0.0, False
        while not done:
            _, r, term, trunc, _ = env.step(env.action_space.sample())
            ret += r
            done = term or trunc
        total.append(ret)
    return float(np.mean(total))


@pytest.mark.parametrize(
    "structure, engine", [("parallel", "auto"), ("sequential", "auto"), ("parallel", "autograd")]
)
def test_branching_ddqn_beats_random_on_hopper(tmp_path, structure, engine):
    spec = load_spec(write_spec(tmp_path, LEARN), overrides=[f"agent.engine={engine}"])
    result = train(spec, structure, out=tmp_path / "out", quiet=True)
    assert result.summary.engine == ("autograd" if engine == "autograd" else "manual")
    baseline = random_return()
    final = result.summary.final_eval_return
    assert final > baseline + 50, (final, baseline)  # random is about 17
    assert result.summary.steps == 10000
