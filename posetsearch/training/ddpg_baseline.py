"""The DDPG baseline of compare (stable-baselines3 on the continuous env), recorded like our
runs: the same curve.csv and summary.json.

Why on its own: it is the one run compare makes without the branching engine."""

from __future__ import annotations

import time
from pathlib import Path
from types import ModuleType
from typing import Any

import gymnasium as gym
import numpy as np

from posetsearch.envs.make import make_env
from posetsearch.optional import is_installed, optional_import
from posetsearch.running.runs import atomic_write_csv, atomic_write_json
from posetsearch.running.summaries import TrainedStructure, TrainSummary
from posetsearch.spec import Spec
from posetsearch.training.stage2 import CURVE_HEADER, curve_rows, marked_evaluations


def _sb3(module: str) -> ModuleType:
    return optional_import(
        module,
        message="the DDPG baseline needs stable-baselines3: pip install 'posetsearch[baselines]'",
        where="--structures",
    )


def ddpg_available() -> bool:
    """Whether stable-baselines3 is installed (the baseline is optional)."""
    return is_installed("stable_baselines3")


def ddpg_run(spec: Spec, seed: int, steps: int, out_dir: Path) -> TrainSummary:
    """DDPG from stable-baselines3 on the continuous env, recorded like our runs."""
    BaseCallback = _sb3("stable_baselines3.common.callbacks").BaseCallback  # noqa: N806

    env = make_env(spec.env)
    eval_env = make_env(spec.env)
    eval_env.reset(seed=seed + 1_000_003)
    rows: list[tuple[Any, ...]] = []
    evals: list[tuple[int, int, float]] = []
    clock = {"eval": 0.0}

    def evaluate(model) -> float:
        t0 = time.perf_counter()
        ret = greedy_return(model, eval_env, spec.train.eval_games)
        clock["eval"] += time.perf_counter() - t0
        return ret

    class Record(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.ret, self.len, self.episode = 0.0, 0, 0

        def _on_step(self) -> bool:
            self.ret += float(self.locals["rewards"][0])
            self.len += 1
            if self.locals["dones"][0]:
                self.episode += 1
                ev = None
                if self.episode % spec.train.eval_every == 0:
                    ev = evaluate(self.model)
                    evals.append((self.episode, self.num_timesteps, ev))
                rows.append((self.episode, self.num_timesteps, round(self.ret, 6), self.len, ev))
                self.ret, self.len = 0.0, 0
            return True

    started = time.perf_counter()
    model = make_ddpg(spec, env, seed, steps)
    model.learn(total_timesteps=steps, callback=Record())
    wall = time.perf_counter() - started
    final = evaluate(model)
    evals.append((len(rows), steps, final))
    atomic_write_csv(out_dir / "curve.csv", CURVE_HEADER, curve_rows(rows, evals[-1]))
    summary = TrainSummary(
        steps=steps,
        episodes=len(rows),
        wall_seconds=round(time.perf_counter() - started, 3),
        eval_seconds=round(clock["eval"], 3),
        steps_per_second=round(steps / max(wall - clock["eval"], 1e-9), 2),
        final_eval_return=final,
        best_eval_return=max(e[2] for e in evals),
        evaluations=marked_evaluations(evals),
        structure=TrainedStructure(description="DDPG (stable-baselines3)", label="ddpg"),
        seed=seed,
        spec=spec.model_dump(mode="json"),
    )
    atomic_write_json(out_dir / "summary.json", summary.to_json())
    return summary


def greedy_return(model: Any, env: gym.Env, games: int) -> float:
    """Mean return of ``games`` deterministic games of ``model`` on ``env``."""
    total = []
    for _ in range(games):
        obs, _ = env.reset()
        ret, done = 0.0, False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, r, term, trunc, _ = env.step(action)
            ret += float(r)
            done = term or trunc
        total.append(ret)
    return float(np.mean(total))


def make_ddpg(spec: Spec, env: gym.Env, seed: int, steps: int) -> Any:
    """DDPG with the spec's learning rate, replay, warm-up, batch, discount and trunk, and
    Gaussian action noise of std 0.1."""
    DDPG = _sb3("stable_baselines3").DDPG  # noqa: N806
    NormalActionNoise = _sb3("stable_baselines3.common.noise").NormalActionNoise  # noqa: N806

    m = env.action_space.shape[0]
    return DDPG(
        "MlpPolicy",
        env,
        learning_rate=spec.agent.lr,
        buffer_size=min(spec.agent.buffer_size, max(steps, 1)),
        learning_starts=spec.agent.learning_starts,
        batch_size=spec.agent.batch_size,
        gamma=spec.agent.gamma,
        action_noise=NormalActionNoise(np.zeros(m), 0.1 * np.ones(m)),
        policy_kwargs={"net_arch": list(spec.network.trunk)},
        seed=seed,
        device="auto" if spec.device == "auto" else spec.device,
        verbose=0,
    )
