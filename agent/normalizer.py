"""Running mean/std normalizer for network inputs (obs and goals)."""

from __future__ import annotations

import numpy as np


class Normalizer:
    """Tracks mean and std of a feature vector; `normalize` clips to [-clip, clip].

    Statistics are kept as float64 sums so that the order of updates does not matter
    and a saved/loaded normalizer continues bit-identically.
    """

    STATE_KEYS = ("count", "sum", "sumsq")

    def __init__(self, dim: int, clip: float = 5.0, eps: float = 1e-2):
        self.dim = dim
        self.clip = clip
        self.eps = eps  # std floor: constant features (e.g. a blocked gripper) stay finite
        self.count = 0.0
        self.sum = np.zeros(dim)
        self.sumsq = np.zeros(dim)
        self.mean = np.zeros(dim)
        self.std = np.ones(dim)

    def update(self, x: np.ndarray) -> None:
        x = np.asarray(x, dtype=np.float64).reshape(-1, self.dim)
        self.count += x.shape[0]
        self.sum += x.sum(axis=0)
        self.sumsq += np.square(x).sum(axis=0)
        self._refresh()

    def _refresh(self) -> None:
        self.mean = self.sum / self.count
        var = np.maximum(self.sumsq / self.count - np.square(self.mean), 0.0)
        self.std = np.maximum(np.sqrt(var), self.eps)

    def normalize(self, x: np.ndarray) -> np.ndarray:
        return np.clip((x - self.mean) / self.std, -self.clip, self.clip)

    def state(self) -> dict[str, np.ndarray]:
        return {"count": np.array([self.count]), "sum": self.sum, "sumsq": self.sumsq}

    def load_state(self, state: dict[str, np.ndarray]) -> None:
        if state["count"].shape != (1,):
            raise ValueError(f"normalizer count: expected shape (1,), got {state['count'].shape}")
        for key in ("sum", "sumsq"):
            if state[key].shape != (self.dim,):
                raise ValueError(f"normalizer {key}: expected shape ({self.dim},), got {state[key].shape}")
            if not np.all(np.isfinite(state[key])):
                raise ValueError(f"normalizer {key} holds non-finite values")
        count = float(state["count"][0])
        # Counts are whole numbers of samples: a count of 1e-300 would make the mean infinite
        # and every input clip, an agent that acts without any error saying why.
        if not (np.isfinite(count) and count >= 0 and count == int(count)):
            raise ValueError(f"normalizer count must be a whole number of samples, got {count!r}")
        self.count = count
        self.sum = np.asarray(state["sum"], dtype=np.float64).copy()
        self.sumsq = np.asarray(state["sumsq"], dtype=np.float64).copy()
        if self.count > 0:
            self._refresh()
