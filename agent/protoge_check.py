"""Checking a goal space's subset property by sampling, for spaces people write themselves.

A Protoge is only worth training on if every state that reaches `protoge(g)` also reaches
the coarse goal `g`; otherwise success in the fine space says nothing about the env's.
tests/test_goals.py proves this for the shipped spaces with hypothesis; this is the same
question asked of any `GoalSpace`, with plain numpy, before a single episode is trained.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agent.goals import GoalSpace, coarse_space_name, goal_space

#: Fraction of a criterion's threshold the edge samples sit at: inside, but barely.
EDGE = 0.999


@dataclass(frozen=True)
class SubsetCheck:
    """What sampling found: how many states reached a Protoge, and those that still missed
    its coarse goal (each a counterexample to the subset property)."""

    reached: int
    """Sampled states inside their Protoge's success set."""
    states: np.ndarray
    """(k, obs_dim) counterexamples: they reach `protoge(goal)` but not `goal`."""
    goals: np.ndarray
    """(k, coarse_dim) the coarse goals those states miss."""

    @property
    def holds(self) -> bool:
        return self.reached > 0 and len(self.states) == 0


def check_subset(space: GoalSpace, samples: int = 20_000, seed: int = 0) -> SubsetCheck:
    """Sample states inside `protoge(g)`'s success set for random coarse goals `g`, and
    return those outside `g`'s.

    Each state starts random in every observation dim (so a coarse dim the fine criteria
    leave free is free here too), then takes its achieved goal near the Protoge: within
    each criterion's ball, half the samples uniformly inside, half at its edge. States
    that overlapping criteria push out of the set are not counted (`reached` says how
    many were).
    """
    if samples < 1:
        raise ValueError(f"samples must be >= 1, got {samples}")
    rng = np.random.default_rng(seed)
    coarse = goal_space(space.env, coarse_space_name(space.env))
    goals = rng.uniform(-2.0, 2.0, (samples, space.coarse_dim))
    protoge = space.protoge(goals)
    states = rng.uniform(-3.0, 3.0, (samples, space.obs_dim))
    achieved = space.achieved(states)
    edge = rng.random(samples) < 0.5
    for c in space.criteria:
        dims = list(c.dims)
        shape = (samples, len(dims))
        if c.norm == "l2":
            direction = rng.standard_normal(shape)
            direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-12)
            radius = np.where(edge, EDGE, rng.random(samples) ** (1.0 / len(dims)))
            step = direction * (radius * c.threshold)[:, None]
        else:
            inside = rng.uniform(-1.0, 1.0, shape)
            corner = np.sign(rng.uniform(-1.0, 1.0, shape)) * EDGE
            step = np.where(edge[:, None], corner, inside) * c.threshold
        achieved[:, dims] = protoge[:, dims] + step
    states[:, list(space.achieved_index)] = achieved
    reached = space.success(space.achieved(states), protoge)
    missed = reached & ~coarse.success(coarse.achieved(states), goals)
    return SubsetCheck(int(reached.sum()), states[missed], goals[missed])
