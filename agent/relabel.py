"""Goal relabelling (HER `future` and the paper's `futureactual`) as pure functions."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from agent.config import RelabelMix
from agent.goals import GoalSpace
from agent.replay import EpisodeBuffer

FUTURE, ACTUAL, REAL = 0, 1, 2
SOURCE_NAMES = ("future", "actual", "real")


class Batch(NamedTuple):
    obs: np.ndarray  # (B, obs_dim)
    goal: np.ndarray  # (B, goal_dim)
    act: np.ndarray  # (B, act_dim)
    reward: np.ndarray  # (B,) in {-1, 0}
    next_obs: np.ndarray  # (B, obs_dim)


def goal_sources(batch_size: int, mix: RelabelMix) -> np.ndarray:
    """Source code per batch row; the counts match the mix exactly (up to rounding).

    Rows are i.i.d. uniform transitions, so assigning sources by position is as good
    as shuffling and keeps the fractions exact for every batch.
    """
    n_future = int(round(batch_size * mix.future))
    n_actual = min(int(round(batch_size * mix.actual)), batch_size - n_future)
    src = np.full(batch_size, REAL, dtype=np.int8)
    src[:n_future] = FUTURE
    src[n_future : n_future + n_actual] = ACTUAL
    return src


def reached_by_source(reward: np.ndarray, src: np.ndarray) -> np.ndarray:
    """(3, 2) counts [rows with reward 0, rows] per source (FUTURE, ACTUAL, REAL).

    The share of relabelled goals that a transition reaches is the control signal HER
    lives on: a source whose goals are never reached teaches the critic only "-1"
    (issue "Results 2" measures it per goal space).
    """
    out = np.zeros((3, 2), dtype=np.int64)
    for s in (FUTURE, ACTUAL, REAL):
        rows = src == s
        out[s] = int(np.count_nonzero(reward[rows] == 0.0)), int(np.count_nonzero(rows))
    return out


def relabel_goals(
    ep: np.ndarray,
    t: np.ndarray,
    src: np.ndarray,
    ag: np.ndarray,
    dg: np.ndarray,
    n_episodes: int,
    rng: np.random.Generator,
) -> np.ndarray:
    """Goals for transitions (ep, t): future achieved, past actual desired, or real.

    ag: (E, T+1, g) achieved goals, dg: (E, T, g) desired goals; only the first
    `n_episodes` episodes are valid. A `future` goal is achieved at a step in
    [t+1, T] of the same episode; an `actual` goal is the desired goal of a uniformly
    random stored transition anywhere in the buffer.
    """
    horizon = dg.shape[1]
    goals = dg[ep, t].copy()  # real goals by default
    fut = src == FUTURE
    if fut.any():
        tf = t[fut]
        offset = np.floor(rng.random(tf.shape[0]) * (horizon - tf)).astype(np.int64)
        goals[fut] = ag[ep[fut], tf + 1 + offset]
    act = src == ACTUAL
    if act.any():
        k = int(act.sum())
        goals[act] = dg[rng.integers(0, n_episodes, k), rng.integers(0, horizon, k)]
    return goals


def sample_batch(
    buffer: EpisodeBuffer,
    batch_size: int,
    mix: RelabelMix,
    space: GoalSpace,
    rng: np.random.Generator,
) -> Batch:
    """A relabelled batch with rewards recomputed in the training goal space."""
    if buffer.size == 0:
        raise ValueError(
            "replay buffer holds no complete episode yet: raise warmup_transitions to at "
            "least n_envs * 50 so learning starts after the first episodes"
        )
    ep = rng.integers(0, buffer.size, batch_size)
    t = rng.integers(0, buffer.horizon, batch_size)
    src = goal_sources(batch_size, mix)
    goals = relabel_goals(ep, t, src, buffer.ag, buffer.dg, buffer.size, rng)
    reward = space.reward_unchecked(buffer.ag[ep, t + 1], goals)
    return Batch(buffer.obs[ep, t], goals, buffer.act[ep, t], reward, buffer.obs[ep, t + 1])
