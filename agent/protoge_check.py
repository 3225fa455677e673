"""Checking a goal space's subset property by sampling, for spaces people write themselves.

A Protoge is only worth training on if every state that reaches `protoge(g)` also reaches
the coarse goal `g`; otherwise success in the fine space says nothing about the env's.
tests/test_goals.py checks this for the shipped spaces with hypothesis; this is the same
question asked of any `GoalSpace`, with plain numpy, before a single episode is trained.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agent.goals import GoalSpace, coarse_space_name, goal_space

#: Fraction of a criterion's threshold the edge samples sit at: inside, but barely (a
#: violation smaller than this fraction of a threshold goes unseen).
EDGE = 1.0 - 1e-9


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

    samples: int
    """States sampled in all."""

    @property
    def holds(self) -> bool:
        """No counterexample, among at least half the samples inside the Protoge's set."""
        return 2 * self.reached >= self.samples and len(self.states) == 0


def check_subset(space: GoalSpace, samples: int = 20_000, seed: int = 0) -> SubsetCheck:
    """Sample states inside `protoge(g)`'s success set for random coarse goals `g`, and
    return those outside `g`'s.

    Each state starts random in every observation dim (so a coarse dim the fine criteria
    leave free is free here too), then takes its achieved goal near the Protoge: within
    each criterion's ball, a third of the samples uniformly inside, a third on its edge
    (an L2 ball's sphere, an L-inf box's corners), and for an L2 ball a third on its edge
    along the dims the coarse goal reads (a ball over many dims is wide along few of them,
    where random directions rarely go). Dims are sampled independently: a space that is
    sound only through a physical link between observation dims (object_rel_pos is
    object - gripper) shows false counterexamples. Criteria must not share dims, or one
    ball's samples would overwrite another's.
    """
    if samples < 1:
        raise ValueError(f"samples must be >= 1, got {samples}")
    seen: dict[int, int] = {}
    for i, c in enumerate(space.criteria):
        for d in c.dims:
            if d in seen:
                raise ValueError(
                    f"{space.label()}: criteria {seen[d]} and {i} both test goal dim {d}; "
                    "check_subset samples each criterion on dims of its own"
                )
            seen[d] = i
    rng = np.random.default_rng(seed)
    coarse = goal_space(space.env, coarse_space_name(space.env))
    read_by_coarse = set(coarse.achieved_index)
    goals = rng.uniform(-2.0, 2.0, (samples, space.coarse_dim))
    protoge = space.protoge(goals)
    states = rng.uniform(-3.0, 3.0, (samples, space.obs_dim))
    achieved = space.achieved(states)
    kind = rng.integers(0, 3, samples)  # 0: inside, 1: on the edge, 2: on it along coarse dims
    edge = kind > 0
    for c in space.criteria:
        dims = list(c.dims)
        shape = (samples, len(dims))
        if c.norm == "l2":
            direction = rng.standard_normal(shape)
            along = np.array([space.achieved_index[d] in read_by_coarse for d in dims])
            if along.any():
                direction[kind == 2] *= along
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
    missed = reached & ~coarse.success(coarse.achieved(states), coarse.protoge(goals))
    return SubsetCheck(int(reached.sum()), states[missed], goals[missed], samples)
