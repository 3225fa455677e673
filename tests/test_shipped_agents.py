"""Every agent in checkpoints/ loads and reproduces the eval.json shipped beside it."""

import json

import pytest
import torch

from agent.evaluate import evaluate_policy
from agent.policy import load_policy
from tests.conftest import REPO

SHIPPED = sorted(p for p in (REPO / "checkpoints").iterdir() if p.is_dir() and not p.name.startswith("."))


def test_the_default_agent_is_shipped():
    assert REPO / "checkpoints" / "push-objgrip-futureactual" in SHIPPED


@pytest.mark.parametrize("directory", SHIPPED, ids=lambda p: p.name)
def test_shipped_agent_reproduces_its_eval(directory):
    recorded = json.loads((directory / "eval.json").read_text())
    policy = load_policy(directory)
    env, _, rest = directory.name.partition("-")
    assert policy.env == env == recorded["env"]
    assert rest.startswith(policy.space.name + "-")  # <env>-<space>-<relabel>
    result = evaluate_policy(policy, episodes=recorded["episodes"], seed=recorded["seed"])
    if policy.amp == "bf16" and not torch.cpu._is_amx_tile_supported():
        # Every shipped eval.json was measured with oneDNN's AMX bf16 kernels. Other kernels
        # (emulated bf16 on an AVX2 CPU) round differently, and a chaotic task flips the odd
        # episode (Slide: 171 of 200 on an AMD EPYC against 170): the same agent, to 1 %.
        assert abs(result["success_rate"] - recorded["success_rate"]) <= 0.01 + 1e-9, result
    else:
        assert result["success_rate"] == recorded["success_rate"], result
