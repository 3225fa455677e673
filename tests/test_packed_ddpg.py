"""A packed learner is K single learners: each member's slice follows its own run's updates."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agent.config import cpu
from agent.ddpg import optimizer_arrays
from agent.packed_ddpg import PackedDDPG, fresh_member
from agent.relabel import Batch

OBS, GOAL, ACT, B = 25, 6, 4, 64


def _batch(rng: np.random.Generator) -> Batch:
    f = np.float32
    return Batch(
        rng.standard_normal((B, OBS)).astype(f),
        rng.standard_normal((B, GOAL)).astype(f),
        rng.uniform(-1, 1, (B, ACT)).astype(f),
        -(rng.random(B) < 0.7).astype(f),
        rng.standard_normal((B, OBS)).astype(f),
    )


def _members(seeds, amp="none", **kw):
    out = []
    for s in seeds:
        cfg = cpu("push", seed=s, amp=amp, batch_size=B, hidden=32, target_every=3, threads=1, **kw)
        m = fresh_member(cfg, OBS, GOAL, ACT)
        rng = np.random.default_rng(100 + s)  # each member its own input statistics
        m.obs_norm.update(rng.normal(s, 1 + s, (50, OBS)))
        m.goal_norm.update(rng.normal(-s, 2, (50, GOAL)))
        out.append(m)
    return out


def test_members_follow_their_own_single_runs_in_fp32():
    seeds = (0, 1, 2)
    singles, packed_members = _members(seeds), _members(seeds)
    pack = PackedDDPG(packed_members)
    rngs = [np.random.default_rng(s) for s in seeds]
    for _ in range(8):
        batches = [_batch(r) for r in rngs]
        got = pack.update(batches)
        for k, (m, b) in enumerate(zip(singles, batches, strict=True)):
            want = m.update(b)
            for key in want:
                assert got[key][k].item() == pytest.approx(want[key].item(), rel=1e-4, abs=1e-5)
    pack.push_members()
    for k, (single, member) in enumerate(zip(singles, packed_members, strict=True)):
        assert member.updates == single.updates == 8
        for name in ("actor", "critic", "actor_target", "critic_target"):
            theirs, ours = getattr(single, name).parameters(), getattr(member, name).parameters()
            for p, q in zip(theirs, ours, strict=True):
                torch.testing.assert_close(q, p, rtol=1e-4, atol=1e-5)
        want = {
            **optimizer_arrays("actor_opt", single.actor_opt),
            **optimizer_arrays("critic_opt", single.critic_opt),
        }
        got_opt = pack.member_optimizer_arrays(k)
        assert set(got_opt) == set(want)
        for key in want:
            np.testing.assert_allclose(got_opt[key], want[key], rtol=1e-3, atol=1e-6)


def test_member_state_round_trips_through_a_single_run_layout():
    """A member's resume arrays load into a fresh pack's slice: what a resumed pack starts from."""
    seeds = (3, 4)
    pack = PackedDDPG(_members(seeds))
    rngs = [np.random.default_rng(s) for s in seeds]
    for _ in range(4):
        pack.update([_batch(r) for r in rngs])
    pack.push_members()
    fresh = PackedDDPG(_members(seeds))
    for k, m in enumerate(pack.members):
        fresh.members[k].load_state(m.state(), "test", updates=m.updates)
    fresh.pull_members()
    for k in range(pack.k):
        fresh.load_member_optimizer_arrays(k, pack.member_optimizer_arrays(k))
    fresh.updates = pack.updates
    batches = [_batch(r) for r in rngs]
    a, b = pack.update(batches), fresh.update(batches)
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)


def test_bf16_members_stay_close_to_their_single_runs():
    """bf16 rounds differently in batched and single matmuls; the losses still agree at every step.

    (Parameters are no test here: Adam turns a sign flip of a near-zero gradient into a
    full step, so after a few steps they differ by about what they moved.)
    """
    seeds = (0, 1)
    singles, packed_members = _members(seeds, amp="bf16"), _members(seeds, amp="bf16")
    pack = PackedDDPG(packed_members)
    rngs = [np.random.default_rng(s) for s in seeds]
    for _ in range(5):
        batches = [_batch(r) for r in rngs]
        got = pack.update(batches)
        for k, (m, b) in enumerate(zip(singles, batches, strict=True)):
            want = m.update(b)
            for key in ("critic_loss", "actor_loss"):
                assert got[key][k].item() == pytest.approx(want[key].item(), rel=0.02, abs=0.01), key


def test_members_must_share_the_learning_hyper_parameters():
    a = _members((0,))[0]
    cfg = cpu("push", seed=1, lr_actor=3e-4, batch_size=B, hidden=32, target_every=3, threads=1)
    b = fresh_member(cfg, OBS, GOAL, ACT)
    with pytest.raises(ValueError, match="lr_actor"):
        PackedDDPG([a, b])
