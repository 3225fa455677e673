"""Goal spaces agree with the real gymnasium-robotics envs; PushAndReach works."""

import gymnasium as gym
import numpy as np
import pytest

import agent  # noqa: F401  (registers PushAndReach)
from agent.envs import goal_bounds, make_env, make_goal_env
from agent.goals import coarse_space_name, goal_space


@pytest.mark.parametrize("env", ["push", "pickandplace", "slide", "reach", "pushandreach"])
def test_coarse_space_matches_env(env):
    e = make_env(env)
    space = goal_space(env, coarse_space_name(env))
    rng = np.random.default_rng(0)
    obs, _ = e.reset(seed=3)
    successes = 0
    for t in range(120):
        if t % 40 == 0:
            obs, _ = e.reset(seed=t)
        obs, reward, _, _, info = e.step(rng.uniform(-1, 1, 4))
        np.testing.assert_array_equal(space.achieved(obs["observation"]), obs["achieved_goal"])
        ok = space.success(obs["achieved_goal"], obs["desired_goal"])
        assert bool(ok) == bool(info["is_success"])
        assert space.reward(obs["achieved_goal"], obs["desired_goal"]) == reward
        successes += int(ok)
    # Success on the goal itself must also agree (random actions rarely succeed).
    obs["observation"][list(space.achieved_index)] = obs["desired_goal"]
    assert space.success(space.achieved(obs["observation"]), obs["desired_goal"])


def test_wrapper_uses_protoge_and_keeps_coarse_success():
    e = make_goal_env("push", "objgrip")
    obs, _ = e.reset(seed=0)
    assert obs["desired_goal"].shape == (6,)
    np.testing.assert_allclose(obs["desired_goal"][:3], obs["coarse_goal"])
    np.testing.assert_allclose(obs["desired_goal"][3:], obs["coarse_goal"] + [0, 0, 0.05])
    obs, reward, _, _, info = e.step(np.zeros(4))
    assert reward in (-1.0, 0.0) and "is_success" in info
    assert e.observation_space["desired_goal"].shape == (6,)


def test_push_and_reach():
    e = gym.make("ProtoGE/PushAndReach-v0")
    o1, _ = e.reset(seed=7)
    o2, _ = e.reset(seed=7)
    o3, _ = e.reset(seed=8)
    np.testing.assert_array_equal(o1["desired_goal"], o2["desired_goal"])
    np.testing.assert_array_equal(o1["observation"], o2["observation"])
    assert not np.array_equal(o1["desired_goal"], o3["desired_goal"])
    assert o1["desired_goal"].shape == (6,) and o1["achieved_goal"].shape == (6,)
    u = e.unwrapped
    g = o1["desired_goal"]
    both = np.concatenate([g[:3] + 0.01, g[3:] - 0.01])
    box_only = np.concatenate([g[:3], g[3:] + 0.1])
    grip_only = np.concatenate([g[:3] + 0.1, g[3:]])
    assert u._is_success(both, g) == 1.0
    assert u._is_success(box_only, g) == 0.0
    assert u._is_success(grip_only, g) == 0.0
    low, high = goal_bounds(e)
    assert low.shape == (6,) and np.all(low <= g) and np.all(g <= high)
    assert g[5] > 0.4  # the gripper target is above the table top
    # Both targets are visible sites in the scene.
    import mujoco

    for name in ("target0", "target1"):
        assert mujoco.mj_name2id(u.model, mujoco.mjtObj.mjOBJ_SITE, name) >= 0
    assert e.spec.max_episode_steps == 50
