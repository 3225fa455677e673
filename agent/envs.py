"""Fetch envs by short name, and a wrapper that exposes them in a chosen goal space.

Training sees the wrapper: `desired_goal` is the Protoge of the env's goal,
`achieved_goal` and the reward come from the training space. `info["is_success"]`
stays the env's own coarse success, which is what evaluation reads.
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


class ProtogeWrapper(gym.Wrapper):
    """Presents a Fetch env in goal space `space`; `is_success` stays coarse."""

    def __init__(self, env: gym.Env, space: GoalSpace):
        super().__init__(env)
        self.space = space
        obs_space = env.observation_space
        box = gym.spaces.Box(-np.inf, np.inf, shape=(space.dim,), dtype=np.float64)
        self.observation_space = gym.spaces.Dict(
            observation=obs_space["observation"], achieved_goal=box, desired_goal=box
        )

    def _convert(self, obs: dict) -> dict:
        return {
            "observation": obs["observation"],
            "achieved_goal": self.space.achieved(obs["observation"]),
            "desired_goal": self.space.protoge(obs["desired_goal"]),
            "coarse_goal": obs["desired_goal"],
        }

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        return self._convert(obs), info

    def step(self, action):
        obs, _, terminated, truncated, info = self.env.step(action)
        obs = self._convert(obs)
        reward = float(self.space.reward(obs["achieved_goal"], obs["desired_goal"]))
        return obs, reward, terminated, truncated, info

    def compute_reward(self, achieved_goal, desired_goal, info=None):
        return self.space.reward(achieved_goal, desired_goal)


def make_goal_env(env: str, space: str, **kwargs) -> ProtogeWrapper:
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
    if u.goal.shape[0] == 6:  # PushAndReach: box part as Push, then the gripper target
        from agent.push_and_reach import GRIP_TARGET_LIFT, GRIP_TARGET_RANGE

        g = np.asarray(u.initial_gripper_xpos[:3]) + [0.0, 0.0, GRIP_TARGET_LIFT]
        low = np.concatenate([low, g - GRIP_TARGET_RANGE])
        high = np.concatenate([high, g + GRIP_TARGET_RANGE])
    return low, high
