"""Replay buffer and relabelling: pure functions on synthetic episodes."""

import numpy as np
import pytest

from agent.config import RelabelMix, relabel_mix
from agent.goals import goal_space
from agent.normalizer import Normalizer
from agent.relabel import ACTUAL, FUTURE, REAL, goal_sources, relabel_goals, sample_batch
from agent.replay import EpisodeBuffer

T = 50


def tagged_episodes(first_id: int, n: int):
    """Episodes whose goals encode (episode id, step, kind) so every sample is traceable."""
    ids = np.arange(first_id, first_id + n)[:, None]
    steps = np.arange(T + 1)[None, :]
    ag = np.stack(
        [np.broadcast_to(ids, (n, T + 1)), np.broadcast_to(steps, (n, T + 1)), np.zeros((n, T + 1))], axis=-1
    )
    dg = np.stack(
        [np.broadcast_to(ids, (n, T)) + 1000, np.broadcast_to(steps[:, :T], (n, T)), np.ones((n, T))], axis=-1
    )
    obs = np.zeros((n, T + 1, 10))
    obs[..., 0] = ids
    obs[..., 1] = steps
    return obs, ag, dg, np.zeros((n, T, 4))


def filled_buffer(capacity=6, batches=(4, 4, 4)):
    buf = EpisodeBuffer(capacity, T, 10, 3, 4)
    first = 0
    for n in batches:
        buf.store(*tagged_episodes(first, n))
        first += n
    return buf, first


def test_ring_buffer_wraps_and_keeps_the_newest_episodes():
    buf, total = filled_buffer()
    assert buf.size == 6 and buf.next == (12 % 6)
    assert sorted(buf.ag[:, 0, 0].astype(int)) == list(range(total - 6, total))
    # obs, goals and actions of a slot all belong to the same episode after wrapping
    np.testing.assert_array_equal(buf.obs[:, 0, 0], buf.ag[:, 0, 0])
    np.testing.assert_array_equal(buf.dg[:, 0, 0] - 1000, buf.ag[:, 0, 0])


def test_future_goals_come_from_later_steps_of_the_same_episode():
    buf, _ = filled_buffer()
    rng = np.random.default_rng(0)
    n = 20000
    ep = rng.integers(0, buf.size, n)
    t = rng.integers(0, T, n)
    src = np.full(n, FUTURE, dtype=np.int8)
    g = relabel_goals(ep, t, src, buf.ag, buf.dg, buf.size, rng)
    np.testing.assert_array_equal(g[:, 0], buf.ag[ep, 0, 0])  # same episode
    assert np.all(g[:, 1] >= t + 1) and np.all(g[:, 1] <= T)  # a later step
    assert np.all(g[:, 2] == 0)  # an achieved goal
    # Every later step is reachable, including the final one.
    last = t == T - 1
    assert np.all(g[last, 1] == T)
    assert set(g[t == 0, 1].astype(int)) == set(range(1, T + 1))


def test_actual_goals_are_stored_desired_goals_of_valid_episodes():
    buf, total = filled_buffer()
    rng = np.random.default_rng(1)
    n = 5000
    ep, t = rng.integers(0, buf.size, n), rng.integers(0, T, n)
    g = relabel_goals(ep, t, np.full(n, ACTUAL, np.int8), buf.ag, buf.dg, buf.size, rng)
    assert np.all(g[:, 2] == 1)  # desired goals, not achieved ones
    assert set(g[:, 0].astype(int) - 1000) == set(range(total - 6, total))  # overwritten ones gone
    # They are spread over the buffer, not tied to the sampled transition's episode.
    assert np.mean(g[:, 0] - 1000 == buf.ag[ep, 0, 0]) < 0.5


def test_real_goals_are_the_transitions_own():
    buf, _ = filled_buffer()
    rng = np.random.default_rng(2)
    ep, t = rng.integers(0, buf.size, 100), rng.integers(0, T, 100)
    g = relabel_goals(ep, t, np.full(100, REAL, np.int8), buf.ag, buf.dg, buf.size, rng)
    np.testing.assert_array_equal(g, buf.dg[ep, t])


@pytest.mark.parametrize(
    "strategy,fractions", [("future", (0.8, 0.0, 0.2)), ("futureactual", (0.4, 0.4, 0.2))]
)
def test_batch_fractions_match_the_strategy(strategy, fractions):
    for b in (1000, 999, 7):
        src = goal_sources(b, relabel_mix(strategy))
        got = [np.mean(src == k) for k in (FUTURE, ACTUAL, REAL)]
        np.testing.assert_allclose(got, fractions, atol=1.0 / b + 1e-9)
    with pytest.raises(ValueError, match=r"relabel fractions must be >= 0 and sum to <= 1, got RelabelMix\("):
        RelabelMix(future=0.7, actual=0.5)


def test_sampled_batch_has_recomputed_rewards():
    space = goal_space("reach", "grip")
    buf = EpisodeBuffer(8, T, 10, 3, 4)
    rng = np.random.default_rng(3)
    obs = rng.normal(size=(8, T + 1, 10)) * 0.05
    ag = obs[..., :3]
    dg = np.repeat(ag[:, -1:, :], T, axis=1) + rng.normal(size=(8, T, 3)) * 0.02
    buf.store(obs, ag, dg, rng.uniform(-1, 1, (8, T, 4)))
    batch = sample_batch(buf, 4000, relabel_mix("futureactual"), space, rng)
    # reward = success(achieved at t+1, relabelled goal) - 1, from the goal space itself
    achieved_next = batch.next_obs[:, :3]
    np.testing.assert_array_equal(batch.reward, space.reward(achieved_next, batch.goal))
    assert 0.05 < np.mean(batch.reward == 0) < 0.95
    assert batch.obs.dtype == np.float32 and batch.obs.shape == (4000, 10)


def test_sampling_an_empty_buffer_says_what_to_change():
    buf = EpisodeBuffer(4, T, 10, 3, 4)
    with pytest.raises(ValueError, match="warmup_transitions"):
        sample_batch(buf, 10, relabel_mix("future"), goal_space("reach", "grip"), np.random.default_rng())


def test_normalizer_matches_numpy_and_clips():
    rng = np.random.default_rng(4)
    x = rng.normal(3.0, 2.0, size=(1000, 5))
    x[:, 4] = 7.0  # a constant feature: the std floor keeps it finite
    norm = Normalizer(5, clip=5.0)
    norm.update(x[:400])
    norm.update(x[400:])
    np.testing.assert_allclose(norm.mean, x.mean(0))
    np.testing.assert_allclose(norm.std[:4], x[:, :4].std(0))
    assert norm.std[4] == pytest.approx(1e-2)
    z = norm.normalize(np.array([[1e6, -1e6, 3.0, 3.0, 7.0]]))
    assert z[0, 0] == 5.0 and z[0, 1] == -5.0 and abs(z[0, 4]) < 1e-6
    other = Normalizer(5)
    other.load_state(norm.state())
    np.testing.assert_array_equal(other.normalize(x), norm.normalize(x))
