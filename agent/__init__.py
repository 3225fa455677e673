"""ProtoGE agents: goal spaces with Protoge maps, DDPG + HER, checkpoints.

Importing this package registers `ProtoGE/PushAndReach-v0` and the goal-space ids
(`ProtoGE/FetchPush-OBJGRIP-v0`, ...; `agent.registry`) with gymnasium.

`load_policy` is imported on first use (PEP 562): it needs torch, which takes longer
to import than everything else here, and a gymnasium user who only makes the envs,
or a module such as `agent.goals`, should not pay for it.
"""

from typing import TYPE_CHECKING, Any

from agent.envs import make_env, make_goal_env
from agent.goals import GoalSpace, goal_space
from agent.registry import goal_env_id, register

if TYPE_CHECKING:
    from agent.policy import Policy, load_policy

register()

_LAZY = {"load_policy": "agent.policy", "Policy": "agent.policy"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value  # later lookups skip this function
        return value
    raise AttributeError(f"module 'agent' has no attribute {name!r}")


__all__ = [
    "GoalSpace",
    "Policy",
    "goal_env_id",
    "goal_space",
    "load_policy",
    "make_env",
    "make_goal_env",
    "register",
]
