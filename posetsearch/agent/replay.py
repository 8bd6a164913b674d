"""A preallocated numpy ring buffer that stores every observation once.

Slot ``i`` holds an observation; if a transition starts there, it also holds the action,
reward and termination, and its next observation is slot ``i + 1``. An episode's final
observation takes one extra slot that starts no transition, so ``next_obs`` is never stored
twice. Memory: capacity x (obs_dim x 4 + modules + 6) bytes (Humanoid-v5 at 1e6: ~1.42 GB).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch


class ReplaySamples(NamedTuple):
    """A batch of transitions as tensors (shape letters: B batch, I obs, M modules)."""

    obs_BI: torch.Tensor
    actions_BM: torch.Tensor
    rewards_B: torch.Tensor
    next_obs_BI: torch.Tensor
    terminated_B: torch.Tensor


class ReplayBuffer:
    """Ring of ``capacity`` slots; ``add`` one transition per env step, ``sample`` batches."""

    def __init__(
        self, capacity: int, obs_dim: int, modules: int, seed: int, device: str = "cpu"
    ) -> None:
        if capacity < 2:
            raise ValueError("capacity must be at least 2")
        self.capacity = int(capacity)
        self.obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.actions = np.zeros((capacity, modules), dtype=np.uint8)
        self.rewards = np.zeros(capacity, dtype=np.float32)
        self.terminated = np.zeros(capacity, dtype=np.bool_)
        self.starts = np.zeros(capacity, dtype=np.bool_)  # a transition starts in this slot
        self.head = 0  # the slot the next observation goes to
        self.filled = 0
        self._open_slot: int | None = None  # slot of the current episode's latest observation
        self.rng = np.random.default_rng(seed)
        self.device = device

    @property
    def holds_transition(self) -> bool:
        """Whether ``sample`` can draw: from the first ``add`` on (it writes two slots, and
        every later ``add`` leaves its own slot starting a transition)."""
        return self.filled >= 2

    def __len__(self) -> int:
        return int(self.starts.sum())

    def _write_obs(self, obs: np.ndarray) -> int:
        slot = self.head
        self.obs[slot] = obs
        self.starts[slot] = False  # overwrites whatever transition started here
        self.head = (slot + 1) % self.capacity
        self.filled = min(self.filled + 1, self.capacity)
        return slot

    def add(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: float,
        next_obs: np.ndarray,
        terminated: bool,
        episode_over: bool,
    ) -> None:
        """Store ``obs --action--> next_obs``; ``episode_over`` (terminated or truncated) ends
        the chain so the next ``add`` starts a new episode's observation."""
        slot = self._open_slot if self._open_slot is not None else self._write_obs(obs)
        self.actions[slot] = action
        self.rewards[slot] = reward
        self.terminated[slot] = terminated
        nxt = self._write_obs(next_obs)
        self.starts[slot] = True
        self._open_slot = None if episode_over else nxt

    def sample(self, batch_size: int) -> ReplaySamples:
        """Uniform over stored transitions: uniform slots, with the rare slot that starts no
        transition (an episode's last observation, the newest one) drawn again."""
        if not self.holds_transition:
            raise ValueError("the buffer holds no transition yet")
        idx = self.rng.integers(0, self.filled, size=batch_size)
        bad = ~self.starts[idx]
        while bad.any():
            idx[bad] = self.rng.integers(0, self.filled, size=int(bad.sum()))
            bad = ~self.starts[idx]
        nxt = idx + 1
        nxt[nxt == self.capacity] = 0
        samples = ReplaySamples(
            torch.from_numpy(self.obs[idx]),
            torch.from_numpy(self.actions[idx].astype(np.int64)),
            torch.from_numpy(self.rewards[idx]),
            torch.from_numpy(self.obs[nxt]),
            torch.from_numpy(self.terminated[idx].astype(np.float32)),
        )
        if self.device == "cpu":
            return samples
        return ReplaySamples(*(t.to(self.device, non_blocking=True) for t in samples))

    def state_dict(self) -> dict:
        """The filled part of the ring as tensors (loadable with ``weights_only=True``)."""
        n = self.filled
        return {
            "obs": torch.from_numpy(self.obs[:n].copy()),
            "actions": torch.from_numpy(self.actions[:n].copy()),
            "rewards": torch.from_numpy(self.rewards[:n].copy()),
            "terminated": torch.from_numpy(self.terminated[:n].copy()),
            "starts": torch.from_numpy(self.starts[:n].copy()),
            "head": self.head,
            "filled": self.filled,
            "open_slot": -1 if self._open_slot is None else self._open_slot,
        }

    def load_state_dict(self, state: dict) -> None:
        n = int(state["filled"])
        if n > self.capacity:
            raise ValueError("checkpointed replay is larger than this buffer")
        for name in ("obs", "actions", "rewards", "terminated", "starts"):
            getattr(self, name)[:n] = state[name].numpy()
        self.head = int(state["head"])
        self.filled = n
        self._open_slot = None if int(state["open_slot"]) < 0 else int(state["open_slot"])

    def nbytes(self) -> int:
        return sum(
            a.nbytes for a in (self.obs, self.actions, self.rewards, self.terminated, self.starts)
        )
