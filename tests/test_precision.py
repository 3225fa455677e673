"""The learner's bf16 working copies give exactly autocast's update, and follow their masters."""

import copy

import numpy as np
import pytest
import torch

from agent.config import cpu
from agent.ddpg import DDPG, build_nets
from agent.normalizer import Normalizer
from agent.oracles import autocast_update
from agent.relabel import Batch


def agent_and_batches(amp: str) -> tuple[DDPG, list[Batch]]:
    cfg = cpu("push", hidden=32, batch_size=64, target_every=2, amp=amp)
    rng = np.random.default_rng(0)
    obs_dim, goal_dim, act_dim = 25, 6, 4
    torch.manual_seed(0)
    norms = Normalizer(obs_dim), Normalizer(goal_dim)
    norms[0].update(rng.normal(size=(100, obs_dim)))
    norms[1].update(rng.normal(size=(100, goal_dim)))
    agent = DDPG(*build_nets(cfg, obs_dim, goal_dim, act_dim), *norms, cfg)
    batches = [
        Batch(
            rng.normal(size=(64, obs_dim)),
            rng.normal(size=(64, goal_dim)),
            rng.uniform(-1, 1, size=(64, act_dim)),
            -rng.integers(0, 2, size=64).astype(np.float64),
            rng.normal(size=(64, obs_dim)),
        )
        for _ in range(5)
    ]
    return agent, batches


@pytest.mark.parametrize("amp", ["bf16", "none"])
def test_working_copies_reproduce_the_autocast_update_bit_for_bit(amp):
    ours, batches = agent_and_batches(amp)
    reference = copy.deepcopy(ours)
    for b in batches:  # five updates, two of them with a polyak step
        assert float(ours.update(b)["critic_loss"]) == autocast_update(reference, b)
    for name, net in ours.modules().items():
        for p, q in zip(net.parameters(), reference.modules()[name].parameters(), strict=True):
            torch.testing.assert_close(p, q, rtol=0, atol=0)


def test_working_copies_follow_an_in_place_load():
    agent, batches = agent_and_batches("bf16")
    agent.update(batches[0])
    other = copy.deepcopy(agent.actor)
    with torch.no_grad():
        for p in other.parameters():
            p.add_(1.0)
    agent.actor.load_state_dict(other.state_dict())
    first_weight = agent.working["actor"].get()[0]
    assert first_weight.dtype == torch.bfloat16
    torch.testing.assert_close(first_weight, other.net[0].weight.detach().bfloat16(), rtol=0, atol=0)


@pytest.mark.parametrize("native, expected", [(True, "bf16"), (False, "none")])
def test_the_cpu_preset_takes_bf16_only_where_the_cpu_multiplies_it_in_hardware(
    monkeypatch, native, expected
):
    import agent.precision

    asked = []
    monkeypatch.setattr(agent.precision, "native_bf16", lambda device="cpu": asked.append(device) or native)
    assert cpu("push").amp == expected
    assert cpu("push", device="cuda:1").amp == expected and asked[-1] == "cuda:1"
    assert cpu("push", amp="bf16").amp == "bf16" and cpu("push", amp="none").amp == "none"  # asked for
