"""PushAndReach: the Push scene with a 6-D goal [box target, gripper target].

The paper's transfer task (its Figure 4): push the box to its target *and* end with
the gripper at a second target. The box target is sampled exactly as in FetchPush;
the gripper target FetchReach-style, as the initial gripper position plus
U(-0.15, 0.15)^3, lifted by 0.15 m so that it is never below the table top (Push's
gripper starts 1.6 cm above the table, FetchReach's 0.2 m higher). Success: both parts
within 0.05 m (L2).
"""

from __future__ import annotations

import mujoco
import numpy as np
from gymnasium_robotics.envs.fetch.push import MODEL_XML_PATH, MujocoFetchPushEnv

from agent.goals import COARSE_THRESHOLD

ENV_ID = "ProtoGE/PushAndReach-v0"
#: Lift applied to the Reach-style gripper target so it stays above the table.
GRIP_TARGET_LIFT = 0.15
GRIP_TARGET_RANGE = 0.15


class PushAndReachEnv(MujocoFetchPushEnv):
    """FetchPush-v4 with a second target for the gripper (site `target1`)."""

    def _initialize_simulation(self) -> None:
        # Same model as FetchPush plus a green site that shows the gripper target.
        spec = mujoco.MjSpec.from_file(self.fullpath)
        spec.worldbody.add_site(
            name="target1",
            pos=[0, 0, 0.5],
            size=[0.02, 0.02, 0.02],
            rgba=[0, 1, 0, 1],
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
        )
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        # The rest is MujocoRobotEnv._initialize_simulation, which only knows XML paths.
        self._model_names = self._utils.MujocoModelNames(self.model)
        self.model.vis.global_.offwidth = self.width
        self.model.vis.global_.offheight = self.height
        self._env_setup(initial_qpos=self.initial_qpos)
        self.initial_time = self.data.time
        self.initial_qpos = np.copy(self.data.qpos)
        self.initial_qvel = np.copy(self.data.qvel)

    def _sample_goal(self) -> np.ndarray:
        box = super()._sample_goal()
        grip = self.initial_gripper_xpos[:3] + self.np_random.uniform(
            -GRIP_TARGET_RANGE, GRIP_TARGET_RANGE, size=3
        )
        grip[2] += GRIP_TARGET_LIFT
        return np.concatenate([box, grip])

    def _get_obs(self) -> dict[str, np.ndarray]:
        obs = super()._get_obs()
        grip = obs["observation"][0:3]
        obs["achieved_goal"] = np.concatenate([obs["achieved_goal"], grip])
        if self.goal.size == 0:  # during __init__, before the first goal exists
            obs["desired_goal"] = np.zeros(6)
        return obs

    def step(self, action):
        # gymnasium-robotics returns the reward as a numpy float32 scalar, which
        # Stable-Baselines3's env checker refuses ("must be a float"); a Python float
        # has the same value and satisfies both checkers.
        obs, reward, terminated, truncated, info = super().step(action)
        return obs, float(reward), terminated, truncated, info

    def compute_reward(self, achieved_goal, goal, info):
        return self._is_success(achieved_goal, goal) - 1.0

    def _is_success(self, achieved_goal, desired_goal):
        a = np.asarray(achieved_goal)
        g = np.asarray(desired_goal)
        box = np.linalg.norm(a[..., :3] - g[..., :3], axis=-1) < COARSE_THRESHOLD
        grip = np.linalg.norm(a[..., 3:] - g[..., 3:], axis=-1) < COARSE_THRESHOLD
        return (box & grip).astype(np.float32)

    def _render_callback(self) -> None:
        offset = (self.data.site_xpos - self.model.site_pos).copy()
        for name, target in (("target0", self.goal[:3]), ("target1", self.goal[3:])):
            sid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, name)
            self.model.site_pos[sid] = target - offset[sid]
        mujoco.mj_forward(self.model, self.data)


__all__ = ["ENV_ID", "MODEL_XML_PATH", "PushAndReachEnv"]
