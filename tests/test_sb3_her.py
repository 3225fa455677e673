"""Stable-Baselines3's DDPG + HerReplayBuffer trains on the registered goal-space ids.

The ids exist so that other libraries can use the Protoge goal spaces; this is the
check that one of the most used ones does. A few hundred steps with tiny nets cannot
learn the task, so the test checks what HER relies on instead: the buffer's relabelled
goals come from the training space's achieved goals (not only Protoges), their rewards
are the goal space's own reward for them, and the trained model acts in the action box.
"""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import DDPG, HerReplayBuffer
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from agent.envs import ProtogeWrapper  # importing agent registers the ids
from agent.goals import goal_space
from agent.registry import goal_env_ids

STEPS, LEARNING_STARTS, BATCH = 300, 100, 256
#: id -> (env, goal space): a Protoge id (6-D OBJGRIP goals encoding FetchPush's 3-D
#: ones) and the new task's native id.
CASES = {
    "ProtoGE/FetchPush-OBJGRIP-v0": goal_env_ids()["ProtoGE/FetchPush-OBJGRIP-v0"],
    "ProtoGE/PushAndReach-v0": ("pushandreach", "objgrip"),
}


def _train(env_id: str) -> DDPG:
    model = DDPG(
        "MultiInputPolicy",
        gym.make(env_id),
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs={"n_sampled_goal": 4, "goal_selection_strategy": "future"},
        learning_starts=LEARNING_STARTS,
        batch_size=32,
        buffer_size=STEPS,
        gamma=0.98,
        policy_kwargs={"net_arch": [16, 16]},
        device="cpu",
        seed=0,
    )
    return model.learn(STEPS)


@pytest.mark.parametrize("env_id", list(CASES))
def test_sb3_env_checker_accepts_the_id(env_id):
    # SB3's own checker also tests that compute_reward is vectorized as HER needs.
    # It calls compute_reward on the env it is given, and gymnasium's wrappers no
    # longer forward attributes, so PushAndReach (no ProtogeWrapper on top) is checked
    # unwrapped; SB3's buffer finds the method through `get_wrapper_attr` either way.
    # The checker reports what it dislikes as warnings: accepting means none.
    env = gym.make(env_id)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_check_env(env if isinstance(env, ProtogeWrapper) else env.unwrapped)
    assert not caught, [str(w.message) for w in caught]


@pytest.mark.parametrize("env_id", list(CASES))
def test_sb3_ddpg_her_trains_on_the_id(env_id):
    space = goal_space(*CASES[env_id])
    model = _train(env_id)
    assert model.num_timesteps == STEPS
    batch = model.replay_buffer.sample(BATCH)
    achieved = batch.next_observations["achieved_goal"].numpy()  # (B, dim)
    desired = batch.observations["desired_goal"].numpy()  # (B, dim)
    rewards = batch.rewards.numpy()[:, 0]  # (B,)
    assert desired.shape == (BATCH, space.dim)
    np.testing.assert_array_equal(rewards, space.reward(achieved, desired))
    assert set(np.unique(rewards)) == {-1.0, 0.0}  # relabelling reaches some goals
    # Each episode has one real goal; relabelled ones are the episode's later achieved
    # goals in the training space, which for a Protoge space are mostly not Protoges.
    episodes = STEPS // 50
    assert len(np.unique(desired, axis=0)) > episodes
    coarse = (desired - space.protoge_offset) @ np.linalg.pinv(space.protoge_matrix)  # (B, coarse_dim)
    is_protoge = np.all(np.isclose(space.protoge(coarse), desired), axis=-1)
    if space.dim > space.coarse_dim:  # real goals are 1 / (n_sampled_goal + 1) of a batch
        assert 0 < is_protoge.mean() < 0.5
    env = model.get_env()
    obs = env.reset()
    for _ in range(5):
        action, _ = model.predict(obs, deterministic=True)
        assert action.shape == (1, 4) and np.all(np.abs(action) <= 1.0)
        obs, _, _, infos = env.step(action)
        assert "is_success" in infos[0]
