"""What an agent "believes": its critic's value of the current start for every goal in range.

V(s0, g) = Q(s0, pi(s0, protoge(g)), protoge(g)) over a grid of coarse goals on the
table (PickAndPlace: at the height slider's value), batched in one forward pass
(`Policy.value`). Rewards are -1 a step until the goal holds, so a value converts to
expected steps to success (`Policy.steps_to_go`). `success_map` is the ground truth it
can be checked against: real rollouts to a coarse grid of goals.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from matplotlib import colormaps

from agent.goals import GoalSpace
from agent.policy import Policy
from app.simulator import Simulator

CMAP = "viridis"


@dataclass(frozen=True)
class ValueMap:
    xs: np.ndarray  # (nx,) goal x of each column
    ys: np.ndarray  # (ny,) goal y of each row
    z: float
    values: np.ndarray  # (ny, nx), in [-1/(1-gamma), 0]

    def image(self, lo: float | None = None, hi: float | None = None) -> np.ndarray:
        """(ny, nx, 3) uint8, row 0 at the lowest y (viser draws an image's first row at -y)."""
        lo = float(self.values.min()) if lo is None else lo
        hi = float(self.values.max()) if hi is None else hi
        t = (self.values - lo) / max(hi - lo, 1e-9)
        return (colormaps[CMAP](np.clip(t, 0.0, 1.0))[..., :3] * 255).astype(np.uint8)


def goal_grid(coarse: GoalSpace, low, high, template: np.ndarray, n: int, z: float) -> np.ndarray:
    """(n*n, coarse_dim) coarse goals: the lead part (the object's target) on an n x n grid
    at height z, the rest (PushAndReach's gripper target) as in `template`. Row-major in y,
    then x."""
    (x0, y0, _), (x1, y1, _) = low, high  # the lead part's range (Simulator.region_low/high)
    gx, gy = np.meshgrid(np.linspace(x0, x1, n), np.linspace(y0, y1, n))  # (n, n): rows are y
    goals = np.repeat(np.asarray(template, dtype=np.float64)[None], n * n, axis=0)
    dims = coarse.lead.dims
    goals[:, dims[0]], goals[:, dims[1]], goals[:, dims[2]] = gx.ravel(), gy.ravel(), z
    return goals


def value_map(policy: Policy, sim: Simulator, n: int = 24, z: float | None = None) -> ValueMap:
    """The critic's values from the simulator's current start state, over its goal range."""
    z = float(sim.region_low[2]) if z is None else z
    goals = goal_grid(sim.coarse, sim.region_low, sim.region_high, sim.goal, n, z)
    values = policy.value(sim.start_observation(), goals).reshape(n, n)
    return ValueMap(
        np.linspace(sim.region_low[0], sim.region_high[0], n),
        np.linspace(sim.region_low[1], sim.region_high[1], n),
        z,
        values,
    )


def success_map(
    policy: Policy,
    sim: Simulator,
    n: int,
    z: float | None = None,
    progress: Callable[[float], None] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(n, n) final coarse success, and steps until the goal first held (T+1: never), of
    real rollouts from the current start to each grid goal. The steps are what a value
    estimates: -(1 - gamma^k) / (1 - gamma) for k steps of -1."""
    z = float(sim.region_low[2]) if z is None else z
    keep = sim.goal.copy()
    goals = goal_grid(sim.coarse, sim.region_low, sim.region_high, keep, n, z)
    reached, steps = np.zeros(n * n, dtype=bool), np.zeros(n * n, dtype=np.int64)
    try:
        for k, g in enumerate(goals):
            sim.set_goal(g)
            r = sim.rollout(policy)
            reached[k] = r.final_success
            held = np.flatnonzero(r.success)
            steps[k] = int(held[0]) if held.size else len(r.success)
            if progress is not None:
                progress((k + 1) / len(goals))
    finally:
        sim.set_goal(keep)
    return reached.reshape(n, n), steps.reshape(n, n)


def rank_correlation(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman's rho (average ranks for ties), without scipy."""

    def ranks(x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64).ravel()
        order = np.argsort(x, kind="stable")
        r = np.empty_like(x)
        r[order] = np.arange(len(x), dtype=np.float64)
        for v in np.unique(x):  # ties share their mean rank
            r[x == v] = r[x == v].mean()
        return r

    ra, rb = ranks(a), ranks(b)
    ra, rb = ra - ra.mean(), rb - rb.mean()
    denom = np.sqrt((ra * ra).sum() * (rb * rb).sum())
    return float((ra * rb).sum() / denom) if denom > 0 else 0.0
