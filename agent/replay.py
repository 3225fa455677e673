"""Replay buffer of whole episodes in preallocated arrays (a ring over episodes).

Episodes from the N lockstep envs arrive together, so storage is index arithmetic
over `(episodes, T, dim)` arrays and relabelling needs no per-sample Python loop.
Only complete episodes are ever sampled, and an overwritten slot simply holds a newer
episode: `future` goals can never cross an episode boundary.
"""

from __future__ import annotations

import numpy as np


class EpisodeBuffer:
    def __init__(self, capacity: int, horizon: int, obs_dim: int, goal_dim: int, act_dim: int):
        if capacity < 1:
            raise ValueError("replay capacity must hold at least one episode")
        self.capacity = capacity
        self.horizon = horizon
        self.obs = np.zeros((capacity, horizon + 1, obs_dim), np.float32)
        self.ag = np.zeros((capacity, horizon + 1, goal_dim), np.float32)  # achieved goals
        self.dg = np.zeros((capacity, horizon, goal_dim), np.float32)  # desired (Protoge) goals
        self.act = np.zeros((capacity, horizon, act_dim), np.float32)
        self.next = 0  # slot the next episode goes to
        self.size = 0  # complete episodes stored (<= capacity)

    def store(self, obs: np.ndarray, ag: np.ndarray, dg: np.ndarray, act: np.ndarray) -> None:
        """Store N complete episodes: obs (N, T+1, o), ag (N, T+1, g), dg (N, T, g), act (N, T, a)."""
        n = obs.shape[0]
        if n > self.capacity:
            raise ValueError(f"cannot store {n} episodes in a buffer of {self.capacity}")
        slots = (self.next + np.arange(n)) % self.capacity
        self.obs[slots] = obs
        self.ag[slots] = ag
        self.dg[slots] = dg
        self.act[slots] = act
        self.next = int((self.next + n) % self.capacity)
        self.size = min(self.size + n, self.capacity)

    @property
    def transitions(self) -> int:
        return self.size * self.horizon

    def state(self) -> dict[str, np.ndarray]:
        """The stored part only, for resume files."""
        n = self.size
        return {
            "obs": self.obs[:n],
            "ag": self.ag[:n],
            "dg": self.dg[:n],
            "act": self.act[:n],
            "cursor": np.array([self.next, self.size], dtype=np.int64),
        }

    def load_state(self, state: dict[str, np.ndarray]) -> None:
        nxt, size = (int(v) for v in state["cursor"])
        if not (0 <= size <= self.capacity and 0 <= nxt < self.capacity):
            raise ValueError(f"replay cursor ({nxt}, {size}) does not fit capacity {self.capacity}")
        for key in ("obs", "ag", "dg", "act"):
            arr = getattr(self, key)
            if state[key].shape != (size,) + arr.shape[1:]:
                raise ValueError(f"replay {key}: shape {state[key].shape} does not match the config")
            arr[:size] = state[key]
        self.next, self.size = nxt, size
