"""The actor thread (`actor_thread`): two threads, and the arithmetic of one.

Its claim is that handing each actor step to a second thread, beside the next update's
critic step, changes nothing but the time: the parameters, Adam's moments and the
losses are the sequential update's bit for bit. A thread that read a tensor the other
was writing would break that, and would not break it the same way twice.
"""

from __future__ import annotations

import json
import threading

import numpy as np
import pytest
import torch

from agent import ddpg
from agent.config import cpu
from agent.ddpg import DDPG, build_nets, optimizer_arrays
from agent.normalizer import Normalizer
from agent.relabel import Batch

OBS, GOAL, ACT, B = 25, 6, 4, 128


def _learner(amp: str = "none", actor_thread: bool = True) -> DDPG:
    cfg = cpu("push", amp=amp, batch_size=B, hidden=64, target_every=3, threads=1, actor_thread=actor_thread)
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


def _state(learner: DDPG) -> dict[str, np.ndarray]:
    out = {
        f"{k}.{i}": p.detach().numpy().copy()
        for k, net in learner.modules().items()
        for i, p in enumerate(net.parameters())
    }
    for name, opt in learner.optimizers().items():
        out.update(optimizer_arrays(name, opt))
    return out


@pytest.mark.parametrize("amp", ["none", "bf16"])
def test_a_pipelined_burst_is_the_sequential_update_bit_for_bit(amp):
    batches = _batches(8)  # two bursts of 4, across polyak steps (target_every=3)
    piped, seq = _learner(amp, True), _learner(amp, False)
    losses = {True: [], False: []}
    for burst in (batches[:4], batches[4:]):
        for learner, key in ((piped, True), (seq, False)):
            with learner.pipelined():
                out = [learner.update(b) for b in burst]
            losses[key] += [(o["critic_loss"].item(), o["actor_loss"].item(), o["q"].item()) for o in out]
    assert losses[True] == losses[False]
    want = _state(seq)
    for key, value in _state(piped).items():
        np.testing.assert_array_equal(value, want[key], err_msg=key)


def test_actor_steps_run_on_the_actor_thread_only_inside_a_burst(monkeypatch):
    seen = []
    step = ddpg._actor_step
    monkeypatch.setattr(ddpg, "_actor_step", lambda *a: seen.append(threading.current_thread()) or step(*a))
    learner, (b,) = _learner(), _batches(1)
    learner.update(b)  # outside a burst: this thread, done on return
    with learner.pipelined():
        learner.update(b)
    off = _learner(actor_thread=False)
    with off.pipelined():  # the flag off: a burst is sequential
        off.update(b)
    main = threading.main_thread()
    assert [t is main for t in seen] == [True, False, True]


def test_a_failed_actor_step_is_raised_by_the_burst_and_leaves_the_learner_usable(monkeypatch):
    learner, batches = _learner(), _batches(3)
    step = ddpg._actor_step

    def broken(*a):
        raise RuntimeError("actor step failed")

    monkeypatch.setattr(ddpg, "_actor_step", broken)
    with pytest.raises(RuntimeError, match="actor step failed"), learner.pipelined():
        learner.update(batches[0])
    monkeypatch.setattr(ddpg, "_actor_step", step)
    with learner.pipelined():  # nothing left in flight from the failed burst
        out = learner.update(batches[1])
    assert torch.isfinite(out["actor_loss"])


def test_the_actor_step_runs_with_the_callers_current_thread_count(monkeypatch):
    counts = []
    step = ddpg._actor_step
    monkeypatch.setattr(ddpg, "_actor_step", lambda *a: counts.append(torch.get_num_threads()) or step(*a))
    learner, (b,) = _learner(), _batches(1)
    before = torch.get_num_threads()
    try:
        for n in (2, 1):  # a second learner in one process may run at another count
            torch.set_num_threads(n)
            with learner.pipelined():
                learner.update(b)
    finally:
        torch.set_num_threads(before)
    assert counts == [2, 1]


def test_an_interrupted_burst_still_waits_for_its_actor_step(monkeypatch):
    """The CLI turns SIGTERM into an exception wherever the main thread is, also inside the
    wait for the actor thread: the block must not end while a step still writes the actor."""
    import signal
    import time

    step = ddpg._actor_step
    finished = []

    def slow(*a):
        time.sleep(0.5)
        out = step(*a)
        finished.append(time.monotonic())
        return out

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    monkeypatch.setattr(ddpg, "_actor_step", slow)
    learner = _learner()
    old = signal.signal(signal.SIGALRM, interrupt)
    try:
        signal.setitimer(signal.ITIMER_REAL, 0.15)  # arrives while the block waits for the step
        with pytest.raises(KeyboardInterrupt), learner.pipelined():
            learner.update(_batches(1)[0])
        out_at = time.monotonic()
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    assert finished and finished[0] <= out_at  # the step was done before the interruption left


def test_a_trainer_with_the_actor_thread_is_the_trainer_without_it(tmp_path):
    from agent.train import Trainer
    from tests.conftest import tiny_config

    runs = {}
    for on in (False, True):
        cfg = tiny_config("push", "objgrip", amp="bf16", episodes=6, actor_thread=on)
        runs[on] = Trainer(cfg, tmp_path / str(on))
        runs[on].run()
    for a, b in zip(_state(runs[False].agent).items(), _state(runs[True].agent).items(), strict=True):
        np.testing.assert_array_equal(a[1], b[1], err_msg=a[0])
    metrics = [(tmp_path / str(on) / "metrics.jsonl").read_text() for on in (False, True)]
    strip = [
        [{k: v for k, v in json.loads(x).items() if not k.endswith("_s")} for x in m.splitlines()]
        for m in metrics
    ]
    assert strip[0] == strip[1]
