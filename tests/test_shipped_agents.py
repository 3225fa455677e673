"""Every agent in checkpoints/ loads and reproduces the eval.json shipped beside it."""

import json

import pytest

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
    assert result["success_rate"] == recorded["success_rate"], result
