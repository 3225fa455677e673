"""Gymnasium ids for the goal spaces, so any gymnasium user can `gym.make` them.

`import agent` registers, e.g., `ProtoGE/FetchPush-OBJGRIP-v0`: FetchPush-v4 whose
`desired_goal` is the OBJGRIP Protoge of the env's goal, with OBJGRIP's `achieved_goal`,
reward and `compute_reward`, while `info["is_success"]` stays FetchPush's own coarse
success (the one the paper tests with). An id is `ProtoGE/<task>-<SPACE>-v0` with the
space as the paper writes it (`OBJ`, `OBJGRIP`, `ALL`, `OBJ-0.03`).

Each id reuses its env's own registration (entry point, kwargs, 50-step limit) and adds
`ProtogeWrapper` as gymnasium's `additional_wrappers`. That keeps one plain wrapper
chain (the env checker, order enforcing and time limit sit below the wrapper, as in
the base env), and it makes `gym.make(id).spec == gym.spec(id)`, so a made env's spec
rebuilds it and serializes to JSON. Spaces outside this finite set (any `obj-<eps>`)
stay available through `agent.make_goal_env`.
"""

from __future__ import annotations

import gymnasium as gym

from agent.envs import ProtogeWrapper, env_id
from agent.envs import register as register_push_and_reach
from agent.goals import goal_space

#: The task part of an id: the gymnasium-robotics name without its version.
TASKS = {
    "push": "FetchPush",
    "pickandplace": "FetchPickAndPlace",
    "slide": "FetchSlide",
    "pushandreach": "PushAndReach",
}
#: The goal spaces given an id. The figures' spaces for the three Fetch tasks, with
#: OBJ-0.03 (the paper's Slide epsilon) for all three; PushAndReach's OBJGRIP is its
#: native space, which `ProtoGE/PushAndReach-v0` already is, so it adds only ALL.
REGISTERED_SPACES = {
    "push": ("obj", "objgrip", "all", "obj-0.03"),
    "pickandplace": ("obj", "objgrip", "all", "obj-0.03"),
    "slide": ("obj", "objgrip", "all", "obj-0.03"),
    "pushandreach": ("all",),
}


def goal_env_id(env: str, space: str) -> str:
    """The id of `env` in goal space `space`, e.g. `ProtoGE/FetchSlide-OBJ-0.03-v0`."""
    if env not in TASKS:
        raise ValueError(f"no goal-space ids for env {env!r}; envs with ids: {', '.join(TASKS)}")
    return f"ProtoGE/{TASKS[env]}-{goal_space(env, space).label()}-v0"


def goal_env_ids() -> dict[str, tuple[str, str]]:
    """Every registered goal-space id -> (env, canonical space name), in table order."""
    return {
        goal_env_id(env, space): (env, goal_space(env, space).name)
        for env, spaces in REGISTERED_SPACES.items()
        for space in spaces
    }


def register() -> None:
    """Register `ProtoGE/PushAndReach-v0` and every goal-space id (idempotent)."""
    register_push_and_reach()
    for id_, (env, space) in goal_env_ids().items():
        if id_ not in gym.registry:
            _register_goal_env(id_, env, space)


def _register_goal_env(id_: str, env: str, space: str) -> None:
    base = gym.spec(env_id(env))
    wrapper = ProtogeWrapper.wrapper_spec(space=f"{env}/{space}")
    gym.register(
        id=id_,
        entry_point=base.entry_point,
        kwargs=dict(base.kwargs),
        max_episode_steps=base.max_episode_steps,
        order_enforce=base.order_enforce,
        disable_env_checker=base.disable_env_checker,
        additional_wrappers=base.additional_wrappers + (wrapper,),
    )


__all__ = ["REGISTERED_SPACES", "TASKS", "goal_env_id", "goal_env_ids", "register"]
