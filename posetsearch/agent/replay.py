"""A preallocated numpy ring buffer that stores every observation once.

Slot ``i`` holds an observation; if a transition starts there, it also holds the action,
reward and termination, and its next observation is slot ``i + 1``. An episode's final
observation takes one extra slot that starts no transition, so ``next_obs`` is never stored
twice. Memory: capacity x (obs_dim x 4 + modules + 9) bytes (Humanoid-v5 at 1e6: ~1.42 GB).

A batch's observations at ``s`` and ``s'`` (and the one the agent is about to act on) come
from one gather into one block of rows, which the update's online pass reads as it is (no
concatenation); reward and termination share one array, so one gather serves both.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from posetsearch.agent.replay_memory import replay_bytes


class ReplaySamples(NamedTuple):
    """A batch of transitions as tensors (shape letters: B batch, I obs, M modules)."""

    obs_BI: torch.Tensor
    actions_BM: torch.Tensor
    rewards_B: torch.Tensor
    next_obs_BI: torch.Tensor
    terminated_B: torch.Tensor
    act_obs_1I: torch.Tensor | None = None  # the observation to act on, when asked for
    # obs, next obs (and the acting observation) as one block whose views the fields above are
    rows: torch.Tensor | None = None


class ReplayBuffer:
    """Ring of ``capacity`` slots; ``add`` one transition per env step, ``sample`` batches."""

    @staticmethod
    def bytes_needed(capacity: int, obs_dim: int, modules: int) -> int:
        """What a buffer of these sizes allocates (its arrays below), before allocating it."""
        return replay_bytes(capacity, obs_dim, modules)

    def __init__(
        self, capacity: int, obs_dim: int, modules: int, seed: int, device: str = "cpu"
    ) -> None:
        if capacity < 2:
            raise ValueError("capacity must be at least 2")
        self.capacity = int(capacity)
        # two rows past the ring: a copy of slot 0 (so slot i's next observation is always
        # row i + 1, with no wrap-around to compute) and the observation to act on
        self.obs = np.zeros((capacity + 2, obs_dim), dtype=np.float32)
        self.actions = np.zeros((capacity, modules), dtype=np.uint8)
        self.outcomes = np.zeros((capacity, 2), dtype=np.float32)  # reward, terminated
        self.starts = np.zeros(capacity, dtype=np.bool_)  # a transition starts in this slot
        self.head = 0  # the slot the next observation goes to
        self.filled = 0
        self._open_slot: int | None = None  # slot of the current episode's latest observation
        self.rng = np.random.default_rng(seed)
        self.device = device
        self._rows: dict[int, np.ndarray] = {}  # per batch size: the gather's row indices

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
        if slot == 0:
            self.obs[self.capacity] = obs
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
        self.outcomes[slot] = reward, terminated
        nxt = self._write_obs(next_obs)
        self.starts[slot] = True
        self._open_slot = None if episode_over else nxt

    def sample(self, batch_size: int, act_obs: np.ndarray | None = None) -> ReplaySamples:
        """Uniform over stored transitions: uniform slots, with the rare slot that starts no
        transition (an episode's last observation, the newest one) drawn again. With
        ``act_obs`` the batch also carries that observation (one more row of ``rows``)."""
        if not self.holds_transition:
            raise ValueError("the buffer holds no transition yet")
        b = batch_size
        idx = self.rng.integers(0, self.filled, size=b)
        if not self.starts[idx].all():
            bad = ~self.starts[idx]
            while bad.any():
                idx[bad] = self.rng.integers(0, self.filled, size=int(bad.sum()))
                bad = ~self.starts[idx]
        rows_idx = self._rows.get(b)
        if rows_idx is None:
            rows_idx = self._rows[b] = np.full(2 * b + 1, self.capacity + 1)
        rows_idx[:b] = idx
        np.add(idx, 1, out=rows_idx[b : 2 * b])
        if act_obs is not None:
            self.obs[self.capacity + 1] = act_obs
        rows = torch.from_numpy(self.obs[rows_idx if act_obs is not None else rows_idx[: 2 * b]])
        outcomes = torch.from_numpy(self.outcomes[idx])
        actions = torch.from_numpy(self.actions[idx].astype(np.int64))
        if self.device != "cpu":
            rows = rows.to(self.device, non_blocking=True)
            outcomes = outcomes.to(self.device, non_blocking=True)
            actions = actions.to(self.device, non_blocking=True)
        # the views by indexing (Tensor.split runs Python code of its own)
        act_obs_1I = rows[2 * b :] if act_obs is not None else None
        return ReplaySamples(
            rows[:b], actions, outcomes[:, 0], rows[b : 2 * b], outcomes[:, 1], act_obs_1I, rows
        )

    def state_dict(self) -> dict:
        """The filled part of the ring as tensors (loadable with ``weights_only=True``)."""
        n = self.filled
        return {
            "obs": torch.from_numpy(self.obs[:n].copy()),
            "actions": torch.from_numpy(self.actions[:n].copy()),
            "rewards": torch.from_numpy(self.outcomes[:n, 0].copy()),
            "terminated": torch.from_numpy(self.outcomes[:n, 1] != 0),
            "starts": torch.from_numpy(self.starts[:n].copy()),
            "head": self.head,
            "filled": self.filled,
            "open_slot": -1 if self._open_slot is None else self._open_slot,
        }

    def load_state_dict(self, state: dict) -> None:
        n = int(state["filled"])
        if n > self.capacity:
            raise ValueError("checkpointed replay is larger than this buffer")
        for name in ("obs", "actions", "starts"):
            getattr(self, name)[:n] = state[name].numpy()
        self.outcomes[:n, 0] = state["rewards"].numpy()
        self.outcomes[:n, 1] = state["terminated"].numpy()
        self.obs[self.capacity] = self.obs[0]
        self.head = int(state["head"])
        self.filled = n
        self._open_slot = None if int(state["open_slot"]) < 0 else int(state["open_slot"])

    def nbytes(self) -> int:
        return sum(a.nbytes for a in (self.obs, self.actions, self.outcomes, self.starts))
