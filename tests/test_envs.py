"""Goal spaces agree with the real gymnasium-robotics envs; PushAndReach works; every env
the project exposes (wrapped goal spaces, registered ids) keeps gymnasium's contract."""

import re
import subprocess
import sys
import warnings
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import agent  # registers PushAndReach and the goal-space ids
from agent.envs import ProtogeWrapper, goal_bounds, make_env, make_goal_env
from agent.goals import ENVS, GoalSpace, coarse_space_name, goal_space, space_names
from agent.registry import goal_env_ids

#: Every (env, goal space) pair `make_goal_env` accepts, with 0.03 for `obj-<eps>`.
GOAL_PAIRS = [(env, space.replace("<eps>", "0.03")) for env in ENVS for space in space_names(env)]
#: The checker's warnings that are not faults: Fetch's observation boxes are unbounded
#: by design, and checking a wrapped env (what users get) rather than `.unwrapped`.
BENIGN_WARNINGS = re.compile(
    r"observation space (minimum|maximum) value is -?infinity|is different from the unwrapped"
)


@pytest.mark.parametrize("env", ["push", "pickandplace", "slide", "reach", "pushandreach"])
def test_coarse_space_matches_env(env):
    e = make_env(env)
    space = goal_space(env, coarse_space_name(env))
    rng = np.random.default_rng(0)
    compared = {True: 0, False: 0}  # the env's own verdicts the space was held to

    def agrees(obs, reward, info):
        np.testing.assert_array_equal(space.achieved(obs["observation"]), obs["achieved_goal"])
        ok = bool(space.success(obs["achieved_goal"], obs["desired_goal"]))
        assert ok == bool(info["is_success"])
        assert space.reward(obs["achieved_goal"], obs["desired_goal"]) == reward
        compared[ok] += 1

    for t in range(120):
        if t % 40 == 0:
            obs, _ = e.reset(seed=t)
        obs, reward, _, _, info = e.step(rng.uniform(-1, 1, 4))
        agrees(obs, reward, info)
    # Random actions (almost) never succeed: success is compared where the env itself
    # reports it, with the goal placed where the achieved goal rests.
    obs, _ = e.reset(seed=3)
    e.unwrapped.goal = space.achieved(obs["observation"]).copy()
    obs, reward, _, _, info = e.step(np.zeros(4))
    agrees(obs, reward, info)
    assert compared[True] >= 1 and compared[False] >= 1, compared


def test_wrapper_uses_protoge_and_keeps_coarse_success():
    e = make_goal_env("push", "objgrip")
    obs, info = e.reset(seed=0)
    assert obs.keys() == e.observation_space.keys()
    assert obs["desired_goal"].shape == (6,)
    coarse = info[ProtogeWrapper.COARSE_GOAL]
    np.testing.assert_array_equal(coarse, e.unwrapped.goal)
    np.testing.assert_allclose(obs["desired_goal"][:3], coarse)
    np.testing.assert_allclose(obs["desired_goal"][3:], coarse + [0, 0, 0.05])
    obs, reward, _, _, info = e.step(np.zeros(4))
    assert reward in (-1.0, 0.0) and "is_success" in info
    assert obs.keys() == e.observation_space.keys() and obs in e.observation_space
    np.testing.assert_array_equal(info[ProtogeWrapper.COARSE_GOAL], coarse)
    assert e.observation_space["desired_goal"].shape == (6,)


def _check_env_strictly(env: gym.Env) -> None:
    """`check_env`, with every warning it raises that is not in BENIGN_WARNINGS a failure."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    faults = [str(w.message) for w in caught if not BENIGN_WARNINGS.search(str(w.message))]
    assert not faults, faults


@pytest.mark.parametrize(("env", "space"), GOAL_PAIRS, ids=[f"{e}-{s}" for e, s in GOAL_PAIRS])
def test_goal_env_passes_check_env(env, space):
    _check_env_strictly(make_goal_env(env, space))


@pytest.mark.parametrize("env_id", [*goal_env_ids(), "ProtoGE/PushAndReach-v0"])
def test_registered_env_passes_check_env(env_id):
    _check_env_strictly(gym.make(env_id))


def test_wrapper_spec_rebuilds_the_env():
    e = make_goal_env("slide", "OBJ-0.030")
    assert e.spec.additional_wrappers[-1].kwargs == {"space": "slide/obj-0.03"}
    assert '"slide/obj-0.03"' in e.spec.to_json()
    assert gym.make(e.spec).space.criteria == e.space.criteria
    # A hand-made space is recorded as itself: still rebuilt, only not as a name.
    objgrip = goal_space("push", "objgrip")
    loose = replace(objgrip, criteria=objgrip.criteria[:1])  # named objgrip, tests less
    w = ProtogeWrapper(make_env("push"), loose)
    assert isinstance(w.spec.additional_wrappers[-1].kwargs["space"], GoalSpace)
    assert gym.make(w.spec).space.criteria == loose.criteria
    with pytest.raises(ValueError, match="needs observations"):
        ProtogeWrapper(make_env("reach"), "push/objgrip")
    with pytest.raises(ValueError, match="'env/space'"):
        ProtogeWrapper(make_env("push"), "objgrip")


def test_compute_reward_on_batches():
    e = make_goal_env("push", "objgrip")
    rng = np.random.default_rng(0)
    g = rng.uniform(0, 1, (7, 6))
    a = g + rng.uniform(-0.06, 0.06, (7, 6))
    want = goal_space("push", "objgrip").reward(a, g)
    assert 0.0 in want and -1.0 in want  # both outcomes occur
    for info in (None, {}, [{}] * 7, np.array([{} for _ in range(7)])):
        r = e.compute_reward(a, g, info)
        assert r.shape == (7,) and r.dtype == np.float32
        np.testing.assert_array_equal(r, want)
    assert e.compute_reward(a[0], g[0], {}).shape == ()
    assert e.compute_reward(a.reshape(7, 1, 6), g.reshape(7, 1, 6), {}).shape == (7, 1)
    np.testing.assert_array_equal(
        e.compute_reward(a, g[0], {}), goal_space("push", "objgrip").reward(a, g[0])
    )


@pytest.mark.parametrize("env_id", list(goal_env_ids()))
def test_registered_env_episode_keeps_coarse_success(env_id):
    env, space_name = goal_env_ids()[env_id]
    space, coarse = goal_space(env, space_name), goal_space(env, coarse_space_name(env))
    e = gym.make(env_id)
    assert e.spec == gym.spec(env_id) and e.unwrapped.spec.id == env_id
    rng = np.random.default_rng(0)
    obs, info = e.reset(seed=1)
    achieved, desired, rewards = [], [], []
    for t in range(1, 51):
        obs, reward, terminated, truncated, info = e.step(rng.uniform(-1, 1, 4))
        assert obs in e.observation_space and not terminated and truncated == (t == 50)
        np.testing.assert_allclose(obs["desired_goal"], space.protoge(info["coarse_goal"]))
        assert reward == space.reward(obs["achieved_goal"], obs["desired_goal"])
        ok = coarse.success(coarse.achieved(obs["observation"]), info["coarse_goal"])
        assert bool(info["is_success"]) == bool(ok)
        achieved.append(obs["achieved_goal"])
        desired.append(obs["desired_goal"])
        rewards.append(reward)
    batch = e.compute_reward(np.stack(achieved), np.stack(desired), [{}] * 50)
    np.testing.assert_array_equal(batch, rewards)
    # A coarse goal that the resting start state reaches: success is the coarse one,
    # whatever the finer training space says of the same state.
    obs, info = e.reset(seed=2)
    e.unwrapped.goal = coarse.achieved(obs["observation"]).copy()
    obs, reward, _, _, info = e.step(np.zeros(4))
    assert info["is_success"] == 1.0
    assert bool(coarse.success(coarse.achieved(obs["observation"]), info["coarse_goal"]))
    assert reward == space.reward(obs["achieved_goal"], obs["desired_goal"])
    if env != "pushandreach" and space_name in ("objgrip", "all"):
        assert reward == -1.0  # the start's gripper is not above the box: no Protoge reached


def test_registration_is_idempotent():
    before = dict(gym.registry)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # gymnasium warns when an id is registered again
        agent.register()
        agent.register()
    assert gym.registry.keys() == before.keys()


def test_package_top_exports_without_importing_torch_eagerly():
    code = (
        "import sys, agent; assert 'torch' not in sys.modules; "
        "from agent import goal_space, load_policy; assert load_policy.__module__ == 'agent.policy'; "
        "assert goal_space('push', 'objgrip').dim == 6"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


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
