"""Fetch steps without gymnasium's per-step Python, bit-identical to `env.step`.

gymnasium-robotics spends about 40 % of a Fetch step outside the physics: wrappers,
joint lookups by name, fresh Jacobian arrays and Python loops over actuators and
welds. `FastFetch` does the same arithmetic in the same order on addresses resolved
once, so its observations equal the env's bit for bit (tests/test_fastfetch.py checks
every step of all five envs); resets and goal sampling still go through the env, so
seeding and episode starts are untouched.
"""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium_robotics.envs.fetch.fetch_env import MujocoFetchEnv
from gymnasium_robotics.utils.rotations import mat2euler

#: The fixed end-effector rotation gymnasium-robotics adds to every action.
ROT_CTRL = np.array([1.0, 0.0, 1.0, 0.0])
#: Action to mocap displacement (gymnasium-robotics' `pos_ctrl *= 0.05`).
POS_SCALE = 0.05


class FastFetch:
    """One Fetch env: `reset` through gymnasium, `step` straight on MuJoCo's arrays."""

    def __init__(self, env: gym.Env):
        u = env.unwrapped
        if not isinstance(u, MujocoFetchEnv):
            raise TypeError(f"FastFetch needs a gymnasium-robotics Fetch env, got {type(u).__name__}")
        m, d = u.model, u.data
        self.env, self.m, self.d = env, m, d
        self.low, self.high = env.action_space.low, env.action_space.high
        self.nstep = u.n_substeps
        self.dt = u.n_substeps * m.opt.timestep
        self.block_gripper = u.block_gripper
        self.has_object = u.has_object

        def joint(name: str) -> int:
            return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)

        def site(name: str) -> int:
            return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, name)

        # Actuators: position actuators take qpos + action, others the action itself.
        nu = m.nu
        self.ctrl_direct = m.actuator_biastype[:nu] == 0
        self.ctrl_qadr = m.jnt_qposadr[m.actuator_trnid[:nu, 0]]
        # Mocap welds: (mocap index, welded body) pairs.
        mocap, body = [], []
        for eq_type, b1, b2 in zip(m.eq_type, m.eq_obj1id, m.eq_obj2id, strict=True):
            if eq_type != mujoco.mjtEq.mjEQ_WELD:
                continue
            if m.body_mocapid[b1] != -1:
                mocap.append(m.body_mocapid[b1])
                body.append(b2)
            else:
                mocap.append(m.body_mocapid[b2])
                body.append(b1)
        self.weld_mocap, self.weld_body = np.array(mocap, dtype=np.intp), np.array(body, dtype=np.intp)
        self.finger_qadr = np.array(
            [m.jnt_qposadr[joint(f"robot0:{s}_gripper_finger_joint")] for s in ("l", "r")], dtype=np.intp
        )
        robot = [n for n in u._model_names.joint_names if n.startswith("robot")][-2:]
        self.grip_qadr = np.array([m.jnt_qposadr[joint(n)] for n in robot], dtype=np.intp)
        self.grip_dadr = np.array([m.jnt_dofadr[joint(n)] for n in robot], dtype=np.intp)
        self.grip_site = site("robot0:grip")
        self.object_site = site("object0") if self.has_object else -1
        self.jacp = np.zeros((3, m.nv))
        self.jacr = np.zeros((3, m.nv))

    def reset(self, seed: int | None = None) -> dict[str, np.ndarray]:
        return self.env.reset(seed=seed)[0]

    def _set_action(self, action: np.ndarray) -> None:
        m, d = self.m, self.d
        a = np.clip(action, self.low, self.high)
        pos = a[:3] * POS_SCALE
        grip = np.zeros(2, dtype=a.dtype) if self.block_gripper else np.array([a[3], a[3]])
        g = grip.astype(np.float64)
        if m.nu:  # Push, Slide and Reach have no actuators: the gripper is welded shut
            d.ctrl[:] = np.where(self.ctrl_direct, g, d.qpos[self.ctrl_qadr] + g)
        d.mocap_pos[self.weld_mocap] = d.xpos[self.weld_body]
        d.mocap_quat[self.weld_mocap] = d.xquat[self.weld_body]
        d.mocap_pos[:] = d.mocap_pos + pos.astype(np.float64)
        d.mocap_quat[:] = d.mocap_quat + ROT_CTRL

    def _velocity(self, site: int, rotational: bool = False) -> np.ndarray:
        if rotational:
            mujoco.mj_jacSite(self.m, self.d, None, self.jacr, site)
            return self.jacr @ self.d.qvel
        mujoco.mj_jacSite(self.m, self.d, self.jacp, None, site)
        return self.jacp @ self.d.qvel

    def observation(self) -> np.ndarray:
        """The env's `observation` vector, computed as `MujocoFetchEnv._get_obs` does."""
        d, dt = self.d, self.dt
        grip_pos = d.site_xpos[self.grip_site]
        grip_velp = self._velocity(self.grip_site) * dt
        gripper_state = d.qpos[self.grip_qadr]
        gripper_vel = d.qvel[self.grip_dadr] * dt
        if not self.has_object:
            return np.concatenate([grip_pos, gripper_state, grip_velp, gripper_vel])
        s = self.object_site
        object_pos = d.site_xpos[s]
        object_rot = mat2euler(d.site_xmat[s].reshape(3, 3))
        object_velp = self._velocity(s) * dt - grip_velp
        object_velr = self._velocity(s, rotational=True) * dt
        return np.concatenate(
            [
                grip_pos,
                object_pos,
                object_pos - grip_pos,
                gripper_state,
                object_rot,
                object_velp,
                object_velr,
                grip_velp,
                gripper_vel,
            ]
        )

    def step(self, action: np.ndarray) -> np.ndarray:
        """Apply `action` (4,), run the 20 physics substeps, return the next observation."""
        if np.shape(action) != (4,):
            raise ValueError(f"action must have shape (4,), got {np.shape(action)}")
        self._set_action(action)
        mujoco.mj_step(self.m, self.d, nstep=self.nstep)
        if self.block_gripper:
            self.d.qpos[self.finger_qadr] = 0.0
            mujoco.mj_forward(self.m, self.d)
        return self.observation()
