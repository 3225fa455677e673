"""The concurrent actor step (`concurrent_actor`): the same arithmetic whatever the threads do.

Its claim is that the actor's step on its own thread, through a frozen copy of the critic,
computes exactly what a single thread computes when it steps the actor before the critic.
If a thread read a tensor the other was writing, the parameters would differ from that
reference, and from one run to the next.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from agent.config import cpu
from agent.ddpg import DDPG, _actor_step, _critic_step, build_nets
from agent.normalizer import Normalizer
from agent.relabel import Batch

OBS, GOAL, ACT, B = 25, 6, 4, 128


def _learner(amp: str, concurrent: bool) -> DDPG:
    cfg = cpu(
        "push", amp=amp, batch_size=B, hidden=64, target_every=3, threads=1, concurrent_actor=concurrent
    )
    torch.manual_seed(0)
    actor, critic = build_nets(cfg, OBS, GOAL, ACT)
    rng = np.random.default_rng(5)
    obs_norm, goal_norm = Normalizer(OBS, cfg.clip_obs), Normalizer(GOAL, cfg.clip_obs)
    obs_norm.update(rng.normal(1, 2, (50, OBS)))
    goal_norm.update(rng.normal(-1, 1, (50, GOAL)))
    return DDPG(actor, critic, obs_norm, goal_norm, cfg)


def _batches(n: int) -> list[Batch]:
    rng, f = np.random.default_rng(0), np.float32
    return [
        Batch(
            rng.standard_normal((B, OBS)).astype(f),
            rng.standard_normal((B, GOAL)).astype(f),
            rng.uniform(-1, 1, (B, ACT)).astype(f),
            -(rng.random(B) < 0.7).astype(f),
            rng.standard_normal((B, OBS)).astype(f),
        )
        for _ in range(n)
    ]


def _reference_update(learner: DDPG, batch: Batch) -> None:
    """One thread: the actor steps first, through the critic as it is before its step."""
    obs, goal, act, reward, next_obs = learner.to_tensors(batch)
    dt = learner.compute_dtype
    x, x_next = learner.inputs(obs, goal).to(dt), learner.inputs(next_obs, goal).to(dt)
    _actor_step(learner, x, learner.working["critic"].frozen())
    _critic_step(learner, x, x_next, act.to(dt), reward.squeeze(-1))
    learner.updates += 1
    if learner.updates % learner.cfg.target_every == 0:
        learner.polyak_update()


def _params(learner: DDPG) -> list[torch.Tensor]:
    return [p.detach().clone() for net in learner.modules().values() for p in net.parameters()]


def test_the_actor_steps_on_its_own_thread(monkeypatch):
    import threading

    from agent import ddpg

    seen = []
    step = ddpg._actor_step
    monkeypatch.setattr(ddpg, "_actor_step", lambda *a: seen.append(threading.current_thread()) or step(*a))
    _learner("none", True).update(_batches(1)[0])
    _learner("none", False).update(_batches(1)[0])
    assert seen[0] is not threading.main_thread() and seen[1] is threading.main_thread()


@pytest.mark.parametrize("amp", ["none", "bf16"])
def test_concurrent_steps_equal_the_one_thread_reference_bit_for_bit(amp):
    batches = _batches(7)  # past two polyak steps (target_every=3)
    concurrent, reference = _learner(amp, True), _learner(amp, False)
    for b in batches:
        out = concurrent.update(b)
        _reference_update(reference, b)
    assert set(out) == {"critic_loss", "actor_loss", "q"} and torch.isfinite(out["actor_loss"])
    for got, want in zip(_params(concurrent), _params(reference), strict=True):
        assert torch.equal(got, want)
    again = _learner(amp, True)  # and the same again: nothing depends on the scheduling
    for b in batches:
        again.update(b)
    for got, want in zip(_params(again), _params(concurrent), strict=True):
        assert torch.equal(got, want)


def test_concurrent_is_a_different_rule_from_the_sequential_update():
    """The sequential actor sees the stepped critic; the concurrent one the critic before it.
    Were they the same, the flag would change nothing (and this test would say so)."""
    b = _batches(2)
    seq, con = _learner("none", False), _learner("none", True)
    for batch in b:
        seq.update(batch)
        con.update(batch)
    critic = [
        torch.equal(p, q) for p, q in zip(seq.critic.parameters(), con.critic.parameters(), strict=True)
    ]
    actor = [torch.equal(p, q) for p, q in zip(seq.actor.parameters(), con.actor.parameters(), strict=True)]
    assert all(critic)  # the critics read no online actor before a polyak step: the same...
    assert not all(actor)  # ...but the actors differ


def test_a_failing_critic_step_still_joins_the_actor_thread(monkeypatch):
    from agent import ddpg

    learner = _learner("none", True)
    before = copy.deepcopy(learner.actor.state_dict())

    def broken(*_):
        raise RuntimeError("critic step failed")

    monkeypatch.setattr(ddpg, "_critic_step", broken)
    with pytest.raises(RuntimeError, match="critic step failed"):
        learner.update(_batches(1)[0])
    # The actor's step had finished (joined) before the error came out: no thread still writes.
    after = learner.actor.state_dict()
    assert any(not torch.equal(before[k], after[k]) for k in before)
