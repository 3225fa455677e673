"""FastFetch must be gymnasium-robotics, bit for bit, on every step of every env."""

from __future__ import annotations

import numpy as np
import pytest

from agent.envs import ENV_IDS, EPISODE_STEPS, make_env
from agent.fastfetch import FastFetch


@pytest.mark.parametrize("env", sorted(ENV_IDS))
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_observations_bit_identical(env: str, dtype) -> None:
    ref, fast = make_env(env), FastFetch(make_env(env))
    rng = np.random.default_rng(7)
    for episode in range(2):
        o_ref = ref.reset(seed=episode)[0]["observation"]
        o_fast = fast.reset(seed=episode)["observation"]
        assert np.array_equal(o_ref, o_fast)
        for t in range(EPISODE_STEPS):
            # Out-of-range actions too: both must clip them the same way.
            a = (rng.uniform(-1.3, 1.3, 4)).astype(dtype)
            o_ref = ref.step(a)[0]["observation"]
            o_fast = fast.step(a)
            assert o_fast.dtype == o_ref.dtype
            assert np.array_equal(o_ref, o_fast), f"{env} episode {episode} step {t}"
    assert np.array_equal(ref.unwrapped.data.qpos, fast.d.qpos)


def test_refuses_other_envs_and_bad_actions() -> None:
    import gymnasium as gym

    with pytest.raises(TypeError, match="Fetch env"):
        FastFetch(gym.make("CartPole-v1"))
    fast = FastFetch(make_env("push"))
    fast.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        fast.step(np.zeros(3))
