"""The training loop both stages run on, with callbacks at every step and episode.

Stage 1 attaches its uncertainty probes and stop rule as callbacks; stage 2 attaches none.
The loop itself knows nothing of either.
"""

from __future__ import annotations

import bisect
import random
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
import torch

from posetsearch.agent.config import (
    AgentConfig,
    EpsilonConfig,
    NetworkConfig,
    TrainerPlan,
    as_agent_config,
    as_epsilon_config,
    as_network_config,
)
from posetsearch.agent.learner import DoubleDQNLearner
from posetsearch.agent.network import BranchingQNetwork
from posetsearch.agent.replay import ReplayBuffer
from posetsearch.agent.threads import ThreadChooser
from posetsearch.envs.discretise import DiscretiseActions, ModuleInfo
from posetsearch.errors import EnvironmentSpecError, RunFolderError, TrainingError
from posetsearch.running.checkpoints import save_checkpoint
from posetsearch.structure import Structure

# 2: the network's action-module parameters are stacked over all modules (0.1.0 dev)
CHECKPOINT_VERSION = 2


def _flush_denormals_everywhere() -> None:
    """Flush denormal floats to zero in this process, before torch starts its threads.

    Adam's moments decay through the denormal range, where x86 arithmetic is several times slower
    (docs/development-record.md has the measurement). Flushing changes nothing a DQN can notice. The
    flag is per thread and threads inherit it when they are created, so it is set when this module
    is imported, before the first parallel torch operation. It stays set for the process (a
    documented side effect).
    """
    torch.set_flush_denormal(True)


_flush_denormals_everywhere()


@dataclass
class StepInfo:
    """What one environment step did. ``q_MK`` is the online Q at ``obs`` (used to act)."""

    step: int
    episode: int
    q_MK: torch.Tensor
    reward: float
    obs: np.ndarray | None = None  # the observation acted on


@dataclass
class EpisodeInfo:
    """A finished training episode."""

    episode: int
    step: int
    ret: float
    length: int
    eval_return: float | None = None


class Callback(Protocol):
    def on_step(self, trainer: Trainer, info: StepInfo) -> None: ...

    def on_episode_end(self, trainer: Trainer, info: EpisodeInfo) -> bool:
        """Return True to stop training after this episode."""
        ...


class PeriodicCheckpoint:
    """A callback that saves a resumable state (``checkpoint_state(replay=True)`` plus
    :meth:`extra`) to ``path`` every ``every`` episodes and at least every ``minutes``.

    Stage 1 and stage 2 subclass it with what each needs to continue. Put it after the
    callbacks whose state it saves; the trainer calls it before the env resets.
    ``earlier_wall`` and ``earlier_train`` are the run's wall and training time before a
    resume (read from the checkpoint it resumed from), so that :meth:`wall_seconds`,
    :meth:`train_seconds` and a resumed run's summary count all of it. ``started`` (a
    ``time.monotonic()`` reading) is when this part of the run began, if before the callback
    was made (building the trainer is part of the run's time).
    """

    def __init__(
        self,
        path: Path,
        every: int,
        minutes: float,
        earlier_wall: float = 0.0,
        earlier_train: float = 0.0,
        started: float | None = None,
    ) -> None:
        self.path, self.every, self.seconds = Path(path), int(every), 60.0 * minutes
        self.earlier_wall, self.earlier_train = float(earlier_wall), float(earlier_train)
        self._last = time.monotonic()
        self._started = self._last if started is None else float(started)

    def wall_seconds(self) -> float:
        """The run's wall time so far, the parts before a resume included."""
        return self.earlier_wall + time.monotonic() - self._started

    def train_seconds(self, trainer: Trainer) -> float:
        """The run's training time so far, the parts before a resume included."""
        return self.earlier_train + trainer.train_seconds_so_far()

    def extra(self, trainer: Trainer) -> dict:
        return {}

    def after_save(self, trainer: Trainer) -> None:
        pass

    def on_step(self, trainer: Trainer, info: StepInfo) -> None:
        pass

    def on_episode_end(self, trainer: Trainer, info: EpisodeInfo) -> bool:
        if info.episode % self.every and time.monotonic() - self._last < self.seconds:
            return False
        self.save(trainer)
        return False

    def save(self, trainer: Trainer) -> None:
        """Save the resumable state now (at an episode boundary, before the env resets)."""

        state = trainer.checkpoint_state(replay=True)
        state.update(self.extra(trainer))
        save_checkpoint(state, self.path)
        self.after_save(trainer)
        self._last = time.monotonic()


@dataclass
class TrainStats:
    steps: int = 0
    episodes: int = 0
    train_seconds: float = 0.0
    eval_seconds: float = 0.0
    evaluations: list[tuple[int, int, float]] = field(default_factory=list)  # episode, step, ret
    stopped_by_callback: bool = False

    @property
    def steps_per_second(self) -> float:
        return self.steps / self.train_seconds if self.train_seconds > 0 else 0.0


class EpsilonSchedule:
    """Per-module exploration probability by step (linear or piecewise-linear), with the
    spec's points read once: it is asked at every env step."""

    def __init__(self, eps: EpsilonConfig) -> None:
        points = as_epsilon_config(eps).points
        self.steps = [int(p[0]) for p in points]
        self.values = [float(p[1]) for p in points]

    def __call__(self, step: int) -> float:
        steps, values = self.steps, self.values
        if step >= steps[-1]:
            return values[-1]
        i = bisect.bisect_right(steps, step)
        if i == 0:
            return values[0]
        x0, x1, y0, y1 = steps[i - 1], steps[i], values[i - 1], values[i]
        return y0 + (y1 - y0) * (step - x0) / (x1 - x0)


def epsilon_at(agent: AgentConfig, step: int) -> float:
    """Per-module exploration probability at ``step`` (linear or piecewise-linear) of the
    schedule ``agent`` explores with: ``epsilon`` for ddqn, ``noisy_epsilon`` for noisy-ddqn
    (0 where that is null: the noise alone explores)."""
    schedule = exploration_schedule(as_agent_config(agent))
    return 0.0 if schedule is None else schedule(step)


def exploration_schedule(agent: AgentConfig) -> EpsilonSchedule | None:
    """The schedule ``agent`` explores with: ``epsilon`` for ddqn, ``noisy_epsilon`` for
    noisy-ddqn (None where that is null: the noise alone explores)."""
    eps = agent.noisy_epsilon if agent.algorithm == "noisy-ddqn" else agent.epsilon
    return None if eps is None else EpsilonSchedule(eps)


def build_network(
    network: NetworkConfig,
    algorithm: str,
    modules: Sequence[ModuleInfo],
    structure: Structure,
    obs_dim: int,
) -> BranchingQNetwork:
    """The branching Q-network ``network`` describes for ``algorithm`` (noisy layers for
    noisy-ddqn), on CPU: what a checkpoint's ``learner.online`` weights load into."""
    network = as_network_config(network)
    index = {m.name: m.index for m in modules}
    return BranchingQNetwork(
        obs_dim,
        [m.bins for m in modules],
        [[index[n] for n in level] for level in structure.levels],
        network,
        noisy=algorithm == "noisy-ddqn",
        independent=structure.independent,
    )


def checked_reward(reward: object, at: str, error: Callable[[str], Exception]) -> float:
    """An env's reward as a float, refused unless it is a finite real number (a bool, an int,
    a float, a numpy scalar or 0-d array): a string "1.0" or None is a bug in the env, and a
    NaN would surface much later as a diverged loss."""
    if isinstance(reward, np.ndarray) and reward.ndim == 0:
        reward = reward[()]
    if not isinstance(reward, (bool, int, float, np.number)) or isinstance(
        reward, np.complexfloating
    ):
        raise error(f"returned a reward that is not a number {at}: {str(reward)[:60]!r}")
    value = float(reward)
    if not np.isfinite(value):
        raise error(f"returned a non-finite reward ({value}) {at}")
    return value


def checked_flag(flag: object, name: str, at: str, error: Callable[[str], Exception]) -> bool:
    """``terminated`` or ``truncated`` as a bool, refused unless it is one (or an integer 0
    or 1): None, a string or a NaN says the env's step is wrong, and would silently read as
    True or False."""
    if isinstance(flag, np.ndarray) and flag.ndim == 0:
        flag = flag[()]
    if isinstance(flag, (bool, np.bool_)):
        return bool(flag)
    if isinstance(flag, (int, np.integer)) and flag in (0, 1):  # older envs' 0/1
        return bool(flag)
    raise error(f"returned {name}={str(flag)[:40]!r} {at}, not a bool")


def warn_cut_episode(env_id: str, cap: int) -> None:
    """Say (once per env and cap) that an evaluation game was cut at ``cap`` steps."""

    warnings.warn(
        f"an evaluation game of {env_id} had not ended after {cap:,} steps and was cut there "
        "(train.eval_max_steps); give the env a time limit (env.max_episode_steps)",
        RuntimeWarning,
        stacklevel=3,
    )


class Trainer:
    """A (Noisy) Double DQN agent with a given structure on an environment, as its
    :class:`~posetsearch.planning.trainer_plan.TrainerPlan` resolved them (``plan_trainer``)."""

    def __init__(self, plan: TrainerPlan) -> None:
        self.plan = plan
        self.agent = plan.agent
        self.modules = list(plan.modules)
        self.structure = structure = plan.structure
        self.seed = plan.seed
        self.threads: ThreadChooser | None = None
        if plan.auto_threads:
            self.threads = ThreadChooser(plan.threads or 1)
        elif plan.threads:
            torch.set_num_threads(plan.threads)
        torch.manual_seed(self.seed)
        random.seed(self.seed)
        self.rng = np.random.default_rng(self.seed)
        self.device = torch.device(plan.device)
        self.env = DiscretiseActions(plan.make_env(), self.modules)
        self._eval_env: DiscretiseActions | None = None
        obs_dim = int(self.env.observation_space.shape[0])
        self._obs_shape = tuple(self.env.observation_space.shape)
        self.bins = np.array([m.bins for m in self.modules])
        self._bins_list = self.bins.tolist()
        self._epsilon = exploration_schedule(self.agent)
        # an episode end the target must not bootstrap through: termination, and also a time
        # limit when agent.bootstrap_truncation is off (the authors' code)
        self._truncation_ends_return = not self.agent.bootstrap_truncation
        self.net = build_network(
            plan.network, self.agent.algorithm, self.modules, structure, obs_dim
        ).to(self.device)
        self.learner = DoubleDQNLearner(self.net, self.agent, self.seed)
        self.buffer = ReplayBuffer(
            self.agent.buffer_size, obs_dim, len(self.modules), self.seed, str(self.device)
        )
        self.step = 0
        self.episode = 0
        # steps an earlier run already spent on this agent's exploration (a run that starts
        # from a stage-1 run: its epsilon and warm-up continue from there, not from step 0)
        self.schedule_offset = 0
        self.started_from: dict | None = None  # that earlier run, as its summary records it
        self._obs: np.ndarray | None = None
        self._started = False
        self._check_every_update = self.device.type == "cpu"
        self.current_stats = TrainStats()
        self._t0 = time.perf_counter()
        mask = self.net.valid_mask()
        self.valid_MK = None if mask is None else mask.to(self.device)

    # -- acting -------------------------------------------------------------------------------

    def q_values(self, obs: np.ndarray) -> torch.Tensor:
        """Online Q-values ``(M, K)`` at one observation (padding bins are -inf)."""
        return self.learner.q_values(obs)

    def choose(self, q_MK: torch.Tensor, greedy: list[int] | None = None) -> np.ndarray:
        """Bins to play given the online Q-values (or their argmax ``greedy``, when known),
        with the spec's exploration."""
        if self.warming_up:
            return self.rng.integers(0, self.bins)
        if greedy is None:
            greedy = q_MK.argmax(dim=-1).tolist()
        noisy = self.agent.algorithm == "noisy-ddqn"
        if noisy and self._epsilon is None:
            return np.array(greedy, dtype=np.int64)  # the noise alone explores
        if self.agent.exploration == "gaussian" and not noisy:
            cont = self.env.table_MK[np.arange(len(self.modules)), greedy]
            cont = cont + self.rng.normal(0.0, self.agent.gaussian_std, size=cont.shape)
            return self.env.to_bins(cont)
        # one draw for both: whether each module explores, and its uniform bin if it does;
        # the choice per module in plain Python, which at one decision of a few modules per
        # env step costs less than numpy's per-call overhead
        m, eps = len(greedy), self.epsilon
        u = self.rng.random(2 * m).tolist()
        return np.array(
            [
                int(u[m + i] * b) if u[i] < eps else g
                for i, (b, g) in enumerate(zip(self._bins_list, greedy, strict=True))
            ],
            dtype=np.int64,
        )

    @property
    def warming_up(self) -> bool:
        """Before learning starts every module plays a uniformly random bin."""
        return self.step + self.schedule_offset < self.agent.learning_starts

    @property
    def epsilon(self) -> float:
        """The per-module exploration probability now (1 while warming up: random)."""
        if self.warming_up:
            return 1.0
        return 0.0 if self._epsilon is None else self._epsilon(self.step + self.schedule_offset)

    def _ensure_eval_env(self) -> DiscretiseActions:
        if self._eval_env is None:
            self._eval_env = DiscretiseActions(self.plan.make_env(), self.modules)
            self._eval_env.reset(seed=self.seed + 1_000_003)
        return self._eval_env

    def evaluate(self, games: int, max_steps: int | None = None) -> float:
        """Mean return of ``games`` greedy games (noisy layers at their mean weights); a game
        still running after ``max_steps`` (default: the plan's ``eval_max_steps``) is cut."""
        self._ensure_eval_env()
        cap = max_steps or self.plan.eval_max_steps
        self.net.eval()
        try:
            returns = []
            for _ in range(games):
                obs, _ = self._eval_env.reset()
                total, done, length = 0.0, False, 0
                while not done:
                    action = self.q_values(obs).argmax(dim=-1).cpu().numpy()
                    obs, reward, terminated, truncated, _ = self._eval_env.step(action)
                    total += float(reward)
                    length += 1
                    done = terminated or truncated
                    if not done and length >= cap:
                        warn_cut_episode(self.plan.env_id, cap)
                        break
                returns.append(total)
        finally:
            self.net.train()
        return float(np.mean(returns))

    # -- the loop -----------------------------------------------------------------------------

    def run(
        self,
        steps: int,
        callbacks: Sequence[Callback] = (),
        eval_every: int | None = None,
        eval_games: int = 1,
        progress: object | None = None,
    ) -> TrainStats:
        """Train for ``steps`` environment steps (or until a callback stops it).

        ``progress`` is anything with ``update(step, info)``
        (see :mod:`posetsearch.running.progress`).
        """
        torch.set_flush_denormal(True)  # this thread; see _flush_denormals_everywhere
        if self.threads is None:
            return self._run(steps, callbacks, eval_every, eval_games, progress)
        # the count is chosen for this run and the process is left as it was found (a
        # notebook or a test process goes on with its own setting)
        before = torch.get_num_threads()
        self.threads.start(self.step)
        try:
            return self._run(steps, callbacks, eval_every, eval_games, progress)
        finally:
            torch.set_num_threads(before)

    def _run(
        self,
        steps: int,
        callbacks: Sequence[Callback],
        eval_every: int | None,
        eval_games: int,
        progress: object | None,
    ) -> TrainStats:
        stats = TrainStats()
        self.current_stats = stats  # for callbacks that save progress (train's resume state)
        agent = self.agent
        if self._obs is None:
            # The first episode is seeded; later ones (also after a restore) continue the
            # env's own RNG stream, so a resumed run resets exactly as the original did.
            self._obs = self._reset(seed=None if self._started else self.seed)
            self._started = True
        obs = self._obs
        ep_return, ep_len = 0.0, 0
        end = self.step + int(steps)
        t0 = self._t0 = time.perf_counter()
        while self.step < end:
            # the update that follows this env step (step + 1) starts with acting; the
            # learner decides whether acting rides in its forward pass (begin_step)
            upcoming = self.step + 1
            updating = (
                upcoming + self.schedule_offset >= agent.learning_starts
                and upcoming % agent.train_every == 0
            )
            q_MK, greedy = self.learner.begin_step(obs, self.buffer, updating)
            action = self.choose(q_MK, greedy)
            next_obs, reward, terminated, truncated = self._step(action)
            done = terminated or truncated
            ends_return = terminated or (truncated and self._truncation_ends_return)
            self.buffer.add(obs, action, reward, next_obs, ends_return, done)
            self.step += 1
            ep_return += float(reward)
            ep_len += 1
            if done:
                self._check_finite_q(q_MK, obs)
            loss = self.learner.end_step(self.buffer)
            # a host sync: free on CPU, so every update; on accelerators every 100th
            if loss is not None and (self._check_every_update or self.learner.updates % 100 == 0):
                self.learner.check_finite(loss, self.step)
            if self.step % agent.target_update == 0:
                self.learner.sync_target()
            if callbacks:
                info = StepInfo(self.step, self.episode, q_MK, float(reward), obs)
                for cb in callbacks:
                    cb.on_step(self, info)
            obs = next_obs
            if done:
                self.episode += 1
                if self.threads is not None:
                    self.threads.check(self.step)
                episode = EpisodeInfo(self.episode, self.step, ep_return, ep_len)
                ep_return, ep_len = 0.0, 0
                if eval_every and self.episode % eval_every == 0:
                    stats.train_seconds += time.perf_counter() - t0
                    t_eval = time.perf_counter()
                    episode.eval_return = self.evaluate(eval_games)
                    stats.evaluations.append((self.episode, self.step, episode.eval_return))
                    stats.eval_seconds += time.perf_counter() - t_eval
                    t0 = self._t0 = time.perf_counter()
                stop = False
                for cb in callbacks:
                    stop = bool(cb.on_episode_end(self, episode)) or stop
                if progress is not None:
                    progress.update(self.step, episode)
                if stop:
                    stats.stopped_by_callback = True
                    obs = None
                    break
                # reset after the callbacks: a checkpoint taken there holds the env's RNG
                # as it was before this reset, which a resumed run replays
                obs = self._reset()
            elif progress is not None and self.step % 500 == 0:
                progress.update(self.step, None)
        stats.train_seconds += time.perf_counter() - t0
        self._obs = obs
        stats.steps = self.step
        stats.episodes = self.episode
        return stats

    def _env_error(self, what: str) -> Exception:

        return EnvironmentSpecError(f"the environment {self.plan.env_id} {what}", where="env.id")

    def _checked_obs(self, obs: object, when: str) -> np.ndarray:
        """The env's observation, refused (naming the env and the step) when it has the wrong
        shape or a non-finite value: a NaN stored in the replay would otherwise surface later
        as a diverged loss."""
        if np.shape(obs) != self._obs_shape:
            raise self._env_error(
                f"returned an observation of shape {np.shape(obs)} {when}; its observation "
                f"space has shape {self._obs_shape}"
            )
        if not np.isfinite(obs).all():
            raise self._env_error(f"returned a non-finite observation {when}")
        return obs  # type: ignore[return-value]

    def _reset(self, seed: int | None = None) -> np.ndarray:
        try:
            obs, _ = self.env.reset(seed=seed)
        except SystemExit as exc:  # the env's code ended the interpreter: not a success
            raise self._env_error(
                f"called sys.exit({exc.code!r}) in reset after step {self.step}"
            ) from None
        except Exception as exc:  # the env's own code failed: say whose and where
            raise self._env_error(
                f"raised {type(exc).__name__} in reset after step {self.step}: {exc}"
            ) from None
        return self._checked_obs(obs, f"at the reset after step {self.step}")

    def _step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool]:
        """``env.step`` with every way an env can fail named: it raises or exits, or returns a
        misshapen or non-finite observation, a reward that is not a finite number, or episode
        flags that are not booleans."""
        n = self.step + 1
        try:
            next_obs, reward, terminated, truncated, _ = self.env.step(action)
        except SystemExit as exc:
            raise self._env_error(f"called sys.exit({exc.code!r}) in step {n}") from None
        except Exception as exc:
            raise self._env_error(f"raised {type(exc).__name__} at step {n}: {exc}") from None
        at = f"at step {n}"
        return (
            self._checked_obs(next_obs, at),
            checked_reward(reward, at, self._env_error),
            checked_flag(terminated, "terminated", at, self._env_error),
            checked_flag(truncated, "truncated", at, self._env_error),
        )

    def _check_finite_q(self, q_MK: torch.Tensor, obs: np.ndarray) -> None:
        """Stop with a clear error if the acting Q-values are NaN or infinite (checked once
        per episode, on the episode's last step: a diverged network stays diverged)."""
        values = q_MK if self.valid_MK is None else q_MK[self.valid_MK]
        if bool(torch.isfinite(values).all()):
            return

        kind = "nan" if bool(torch.isnan(values).any()) else "infinite"
        obs_ok = bool(np.isfinite(obs).all())
        raise TrainingError(
            f"the Q-values became {kind} at step {self.step}"
            + (
                ": training diverged (try a smaller agent.lr, agent.loss: huber, or "
                "agent.grad_clip)"
                if obs_ok
                else ": the environment returned a non-finite observation"
            ),
            where="training",
        )

    def threads_record(self) -> dict:
        """The torch threads this run used: chosen from the load (``auto``, each change as
        ``[step, threads]``) or fixed by the plan."""
        if self.threads is None:
            return {"auto": False, "cap": self.plan.threads, "chosen": []}
        busy = None if self.threads.busy is None else round(self.threads.busy, 2)
        return {
            "auto": True,
            "cap": self.threads.cap,
            "chosen": [list(change) for change in self.threads.changes],
            "busy_elsewhere_last": busy,
        }

    def train_seconds_so_far(self) -> float:
        """Training time (evaluation excluded) of the current ``run``, up to now."""
        return self.current_stats.train_seconds + time.perf_counter() - self._t0

    # -- checkpoints --------------------------------------------------------------------------

    def checkpoint_state(self, replay: bool = False) -> dict:
        """Everything needed to continue: weights, target, optimiser, counters, RNG states
        (numpy, replay, torch, the env's), and with ``replay`` the replay buffer. Take it at
        an episode boundary (in ``on_episode_end``), before the env resets."""
        env_rng = getattr(self.env.unwrapped, "np_random", None)
        eval_rng = None
        if self._eval_env is not None:
            eval_rng = self._eval_env.unwrapped.np_random.bit_generator.state
        state = {
            "format": "posetsearch.checkpoint",
            "version": CHECKPOINT_VERSION,
            "learner": self.learner.state_dict(),
            "step": self.step,
            "episode": self.episode,
            "schedule_offset": self.schedule_offset,
            "started_from": self.started_from,
            "rng": {
                "numpy": self.rng.bit_generator.state,
                "buffer": self.buffer.rng.bit_generator.state,
                "torch": torch.get_rng_state(),
                "env": env_rng.bit_generator.state if env_rng is not None else None,
                "eval_env": eval_rng,
            },
            "structure": [list(level) for level in self.structure.levels],
            "independent": self.structure.independent,
            "modules": [m.name for m in self.modules],
            # the agent the network was built for (a stage-1 u_sigma run is noisy-ddqn whatever
            # agent.algorithm says): what a reader of the weights needs to rebuild it
            "algorithm": self.agent.algorithm,
        }
        if replay:
            state["replay"] = self.buffer.state_dict()
        return state

    def restore(self, state: dict, source: str = "checkpoint") -> None:
        """Continue from :meth:`checkpoint_state` (read from ``source``, named in errors);
        the next ``run`` resets the env."""
        version = state.get("version") if isinstance(state, dict) else None
        if not isinstance(state, dict) or state.get("format") != "posetsearch.checkpoint":
            raise RunFolderError("is not a posetsearch checkpoint", where=source)
        if version != CHECKPOINT_VERSION:
            raise RunFolderError(
                f"this checkpoint has format version {version}, and this posetsearch reads "
                f"version {CHECKPOINT_VERSION} (the network stores its parameters differently): "
                "start the run again without --resume, into a new --out folder",
                where=source,
            )
        saved = state.get("structure"), bool(state.get("independent", False))
        mine = [list(level) for level in self.structure.levels], self.structure.independent
        if isinstance(saved[0], list) and (
            [list(level) for level in saved[0]] != mine[0] or saved[1] != mine[1]
        ):

            def text(levels, independent):
                return " > ".join("{" + ", ".join(map(str, lv)) + "}" for lv in levels) + (
                    " (independent)" if independent else ""
                )

            raise RunFolderError(
                f"this run was trained with the structure {text(*saved)}, not {text(*mine)}: "
                "resume it with that --structure, or train into a new --out",
                where=source,
            )
        try:
            self._restore(state)
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise RunFolderError(
                f"is not a complete posetsearch checkpoint ({type(exc).__name__}: "
                f"{str(exc)[:200]}); start the run again without --resume",
                where=source,
            ) from None

    def _restore(self, state: dict) -> None:
        self.learner.load_state_dict(state["learner"])
        self.step = int(state["step"])
        self.episode = int(state["episode"])
        self.schedule_offset = int(state.get("schedule_offset", 0))
        self.started_from = state.get("started_from")
        self.rng.bit_generator.state = state["rng"]["numpy"]
        self.buffer.rng.bit_generator.state = state["rng"]["buffer"]
        torch.set_rng_state(state["rng"]["torch"])
        if state["rng"]["env"] is not None:
            self.env.unwrapped.np_random.bit_generator.state = state["rng"]["env"]
        if state["rng"].get("eval_env") is not None:
            self._ensure_eval_env().unwrapped.np_random.bit_generator.state = state["rng"][
                "eval_env"
            ]
        if "replay" in state:
            self.buffer.load_state_dict(state["replay"])
        self._obs = None
        self._started = True

    def save_checkpoint(self, path: Path, replay: bool = False) -> None:

        save_checkpoint(self.checkpoint_state(replay), path)
