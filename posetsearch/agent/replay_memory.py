"""What a replay buffer of given sizes allocates, known without importing torch: the planner
checks it against the machine's memory before a run starts."""

from __future__ import annotations


def replay_bytes(capacity: int, obs_dim: int, modules: int) -> int:
    """The bytes of :class:`posetsearch.agent.replay.ReplayBuffer`'s arrays: ``capacity + 2``
    float32 observation rows and, per slot, a uint8 action per module, the reward and the
    termination as two float32 and a one-byte flag (whether a transition starts there)."""
    return (capacity + 2) * obs_dim * 4 + capacity * (modules + 2 * 4 + 1)
