"""One env, a start state and a goal: the simulation a lab tab owns.

No UI here. A rollout is computed whole (50 steps take ~50 ms) and returned as
immutable arrays the playback loop can scrub through at any speed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agent.envs import EPISODE_STEPS, goal_bounds, make_env, object_start_bounds
from agent.goals import coarse_space_name, goal_space
from agent.policy import Policy
from scenes.convert import body_poses

GOAL_STEP = 0.001  # the goal fields show millimetres: 0.425, not 0.42
#: A coordinate the env never varies (Push's table height), typed to two decimals, still
#: means that height.
FIXED_AXIS_SNAP = 0.005


class GoalError(ValueError):
    """A goal the env cannot have (outside its goal range, wrong size, not finite)."""


@dataclass(frozen=True)
class Rollout:
    poses: np.ndarray  # (T+1, B, 7) body poses per step
    object_path: np.ndarray  # (T+1, 3) object (Reach: gripper) positions
    achieved: np.ndarray  # (T+1, coarse_dim)
    success: np.ndarray  # (T+1,) bool: the env's own coarse success at each step
    goal: np.ndarray  # coarse goal
    seed: int

    @property
    def final_success(self) -> bool:
        return bool(self.success[-1])


class Simulator:
    def __init__(self, env: str, body_ids: np.ndarray | None = None):
        self.env_name = env
        self.env = make_env(env)
        self.u = self.env.unwrapped
        self.coarse = goal_space(env, coarse_space_name(env))
        self.body_ids = np.arange(self.u.model.nbody) if body_ids is None else body_ids
        self.low, self.high = goal_bounds(self.env)
        # The lead part's range (the object's target; Reach: the gripper's): a box in the world.
        self.region_low, self.region_high = (
            self.coarse.lead_point(self.low),
            self.coarse.lead_point(self.high),
        )
        self.start_region = object_start_bounds(self.env)
        self.seed = 0
        self.goal = np.zeros(self.coarse.dim)
        self.reset(0)

    def reset(self, seed: int) -> np.ndarray:
        """New start state (and the env's own random goal) from `seed`."""
        self.seed = int(seed)
        obs, _ = self.env.reset(seed=self.seed)
        self.goal = obs["desired_goal"].copy()
        return self.goal

    def check_goal(self, goal) -> np.ndarray:
        g = np.asarray(goal, dtype=np.float64).reshape(-1)
        if g.shape != (self.coarse.dim,):
            raise GoalError(f"goal needs {self.coarse.dim} numbers, got {g.shape[0]}")
        if not np.all(np.isfinite(g)):
            raise GoalError("goal must be finite numbers")
        fixed = (self.high - self.low < 1e-9) & (np.abs(g - self.low) <= FIXED_AXIS_SNAP)
        g = np.where(fixed, self.low, g)
        tol = 1e-6
        bad = (g < self.low - tol) | (g > self.high + tol)
        if bad.any():
            axes = "xyzxyz"
            i = int(np.argmax(bad))
            raise GoalError(
                f"goal {axes[i]}={g[i]:.3f} is outside the {self.env_name} goal range "
                f"[{self.low[i]:.3f}, {self.high[i]:.3f}]"
            )
        return g

    def set_goal(self, goal) -> np.ndarray:
        self.goal = self.check_goal(goal)
        return self.goal

    def random_goal(self, rng: np.random.Generator) -> np.ndarray:
        self.goal = rng.uniform(self.low, self.high)
        return self.goal

    def start_observation(self) -> np.ndarray:
        """The 25-D (Reach: 10-D) observation of the start state of `seed`."""
        obs, _ = self.env.reset(seed=self.seed)
        return obs["observation"].copy()

    def start_poses(self) -> np.ndarray:
        self.env.reset(seed=self.seed)
        return body_poses(self.u.data, self.body_ids)

    def rollout(self, policy: Policy) -> Rollout:
        """Play `policy` for one episode from the start state of `seed` to `goal`."""
        if policy.env != self.env_name:
            raise ValueError(f"agent was trained on {policy.env}, the scene is {self.env_name}")
        obs, _ = self.env.reset(seed=self.seed)
        self.u.goal = self.goal.copy()
        obs = self.u._get_obs()
        poses = [body_poses(self.u.data, self.body_ids)]
        achieved = [obs["achieved_goal"].copy()]
        success = [bool(self.coarse.success(obs["achieved_goal"], self.goal))]
        for _ in range(EPISODE_STEPS):
            obs, _, _, _, info = self.env.step(policy(obs))
            poses.append(body_poses(self.u.data, self.body_ids))
            achieved.append(obs["achieved_goal"].copy())
            success.append(bool(info["is_success"]))
        ach = np.array(achieved)
        return Rollout(
            np.array(poses), self.coarse.lead_point(ach), ach, np.array(success), self.goal.copy(), self.seed
        )

    def close(self) -> None:
        self.env.close()
