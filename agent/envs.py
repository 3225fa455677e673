"""Fetch envs by short name, and a wrapper that exposes them in a chosen goal space.

Training sees the wrapper: `desired_goal` is the Protoge of the env's goal,
`achieved_goal` and the reward come from the training space. `info["is_success"]`
stays the env's own coarse success, which is what evaluation reads, and
`info["coarse_goal"]` the env's own goal it is measured against. The wrapper keeps
gymnasium's contract (`gymnasium.utils.env_checker.check_env` passes), so HER
libraries can train on it; `agent.registry` gives its goal spaces gymnasium ids.
"""

from __future__ import annotations

import contextlib
import io

import gymnasium as gym
import numpy as np

# gymnasium-robotics 1.4.2 prints a notice about Adroit v1 rewards on import; it does
# not concern the Fetch v4 envs used here, so keep it out of every command's output.
with contextlib.redirect_stderr(io.StringIO()):
    import gymnasium_robotics

from agent.goals import ENVS, GoalSpace, goal_space
from agent.push_and_reach import ENV_ID as PUSH_AND_REACH_ID
from agent.push_and_reach import GRIP_TARGET_LIFT, GRIP_TARGET_RANGE, PushAndReachEnv

gym.register_envs(gymnasium_robotics)

ENV_IDS = {
    "push": "FetchPush-v4",
    "pickandplace": "FetchPickAndPlace-v4",
    "slide": "FetchSlide-v4",
    "reach": "FetchReach-v4",
    "pushandreach": PUSH_AND_REACH_ID,
}
EPISODE_STEPS = 50


def register() -> None:
    """Register `ProtoGE/PushAndReach-v0` with gymnasium (idempotent)."""
    if PUSH_AND_REACH_ID not in gym.registry:
        gym.register(
            id=PUSH_AND_REACH_ID,
            entry_point="agent.push_and_reach:PushAndReachEnv",
            max_episode_steps=EPISODE_STEPS,
        )


def env_id(env: str) -> str:
    if env not in ENV_IDS:
        raise ValueError(f"unknown env {env!r}; valid envs: {', '.join(ENVS)}")
    return ENV_IDS[env]


def make_env(env: str, **kwargs) -> gym.Env:
    """The unmodified gymnasium env (coarse goals), with its 50-step time limit."""
    register()
    return gym.make(env_id(env), **kwargs)


class ProtogeWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Presents a Fetch env in goal space `space`; `is_success` stays coarse.

    Observations hold exactly the keys and dtypes of `observation_space` (checkers and
    HER buffers allocate from it), so the env's own goal travels in
    `info[ProtogeWrapper.COARSE_GOAL]` instead. `space` is a GoalSpace or its
    `"env/space"` name (`"push/objgrip"`); the name is what `spec` records whenever
    `goal_space` rebuilds the space, which keeps `env.spec` JSON-serializable and
    `gym.make(env.spec)` able to make the same env again.
    """

    #: The `info` key holding the env's own (coarse) goal of the current episode.
    COARSE_GOAL = "coarse_goal"

    def __init__(self, env: gym.Env, space: GoalSpace | str):
        space = resolve_space(space)
        gym.utils.RecordConstructorArgs.__init__(self, space=_recorded_space(space))
        gym.Wrapper.__init__(self, env)
        _check_fits(env, space)
        self.space = space
        box = gym.spaces.Box(-np.inf, np.inf, shape=(space.dim,), dtype=np.float64)
        self.observation_space = gym.spaces.Dict(
            observation=env.observation_space["observation"], achieved_goal=box, desired_goal=box
        )

    def _convert(self, obs: dict) -> dict:
        return {
            "observation": obs["observation"],
            "achieved_goal": self.space.achieved(obs["observation"]),
            "desired_goal": self.space.protoge(obs["desired_goal"]),
        }

    def _with_coarse_goal(self, obs: dict, info: dict) -> dict:
        info[self.COARSE_GOAL] = obs["desired_goal"]
        return info

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        return self._convert(obs), self._with_coarse_goal(obs, info)

    def step(self, action):
        obs, _, terminated, truncated, info = self.env.step(action)
        info = self._with_coarse_goal(obs, info)
        obs = self._convert(obs)
        reward = float(self.space.reward(obs["achieved_goal"], obs["desired_goal"]))
        return obs, reward, terminated, truncated, info

    def compute_reward(self, achieved_goal, desired_goal, info=None) -> np.ndarray:
        """The training space's reward, batched as HER libraries call it.

        `achieved_goal` and `desired_goal` are (dim,) or (..., dim) and broadcast; the
        result is float32 of the leading shape ((N,) for (N, dim) inputs). `info` (a
        dict, or one per goal as SB3 passes them) is not needed: the reward depends
        on the goals alone.
        """
        a = np.asarray(achieved_goal, dtype=np.float64)
        g = np.asarray(desired_goal, dtype=np.float64)
        lead = np.broadcast_shapes(a.shape[:-1], g.shape[:-1])
        a = np.broadcast_to(a, lead + a.shape[-1:]).reshape(-1, a.shape[-1])
        g = np.broadcast_to(g, lead + g.shape[-1:]).reshape(-1, g.shape[-1])
        return self.space.reward(a, g).reshape(lead)


def resolve_space(space: GoalSpace | str) -> GoalSpace:
    """A GoalSpace as given, or the one an `"env/space"` name (what specs record) names."""
    if isinstance(space, GoalSpace):
        return space
    env, sep, name = space.partition("/")
    if not sep:
        raise ValueError(f"goal space {space!r}: expected 'env/space', e.g. 'push/objgrip'")
    return goal_space(env, name)


def _recorded_space(space: GoalSpace) -> GoalSpace | str:
    """`"env/space"` when `goal_space` rebuilds exactly `space`; else the object itself,
    so a hand-made space is still rebuilt faithfully (only not as JSON)."""
    try:
        rebuilt = goal_space(space.env, space.name)
    except ValueError:
        return space
    same = (
        rebuilt.achieved_index == space.achieved_index
        and rebuilt.criteria == space.criteria
        and np.array_equal(rebuilt.protoge_matrix, space.protoge_matrix)
        and np.array_equal(rebuilt.protoge_offset, space.protoge_offset)
    )
    return f"{space.env}/{space.name}" if same else space


def _check_fits(env: gym.Env, space: GoalSpace) -> None:
    """Refuse a space made for another env's observation or goal size, at construction."""
    obs_shape = env.observation_space["observation"].shape
    goal_shape = env.observation_space["desired_goal"].shape
    if obs_shape != (space.obs_dim,) or goal_shape != (space.coarse_dim,):
        raise ValueError(
            f"goal space {space.env}/{space.name} needs observations ({space.obs_dim},) and coarse goals "
            f"({space.coarse_dim},); the env has {obs_shape} and {goal_shape}"
        )


def make_goal_env(env: str, space: str, **kwargs) -> ProtogeWrapper:
    """`env` in goal space `space` (any `obj-<eps>` too; `agent.registry` ids name a fixed set)."""
    return ProtogeWrapper(make_env(env, **kwargs), goal_space(env, space))


def goal_bounds(env: gym.Env) -> tuple[np.ndarray, np.ndarray]:
    """The box the env samples coarse goals from: the lab refuses goals outside it."""
    u = env.unwrapped
    center = np.asarray(u.initial_gripper_xpos[:3], dtype=np.float64)
    r = float(u.target_range)
    if not u.has_object:  # Reach: a cube around the initial gripper position
        return center - r, center + r
    center = center + np.asarray(u.target_offset, dtype=np.float64)
    low = np.array([center[0] - r, center[1] - r, u.height_offset])
    high = np.array([center[0] + r, center[1] + r, u.height_offset])
    if u.target_in_the_air:
        high[2] += 0.45
    if isinstance(u, PushAndReachEnv):  # box part as Push, then the gripper target
        g = np.asarray(u.initial_gripper_xpos[:3]) + [0.0, 0.0, GRIP_TARGET_LIFT]
        low = np.concatenate([low, g - GRIP_TARGET_RANGE])
        high = np.concatenate([high, g + GRIP_TARGET_RANGE])
    return low, high


#: Fetch resamples an object start closer than this to the gripper (gymnasium-robotics `_reset_sim`).
OBJECT_START_CLEARANCE = 0.1


def object_start_bounds(env: gym.Env) -> tuple[np.ndarray, np.ndarray] | None:
    """The square the env draws the object's start from (None without an object).

    Fetch draws it uniformly around the gripper's start, +-obj_range in x and y, and
    redraws starts within OBJECT_START_CLEARANCE of the gripper.
    """
    u = env.unwrapped
    if not u.has_object:
        return None
    xy = np.asarray(u.initial_gripper_xpos[:2], dtype=np.float64)
    r = float(u.obj_range)
    z = float(u.height_offset)
    return np.array([xy[0] - r, xy[1] - r, z]), np.array([xy[0] + r, xy[1] + r, z])
