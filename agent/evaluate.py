"""Evaluate a policy on the unmodified env: coarse success on the final step."""

from __future__ import annotations

import numpy as np

from agent.envs import EPISODE_STEPS, make_env
from agent.goals import coarse_space_name, goal_space
from agent.policy import Policy


def evaluate_policy(policy: Policy, episodes: int = 100, seed: int = 123, n_envs: int = 10) -> dict:
    """Success rate (the env's own `is_success` on step 50) and mean final distance."""
    coarse = goal_space(policy.env, coarse_space_name(policy.env))
    envs = [make_env(policy.env) for _ in range(min(n_envs, episodes))]
    succ, dist = [], []
    done = 0
    while done < episodes:
        batch = envs[: min(len(envs), episodes - done)]
        obs = [e.reset(seed=seed + done + j)[0] for j, e in enumerate(batch)]
        infos: list[dict] = []
        for _ in range(EPISODE_STEPS):
            a = policy({k: np.stack([o[k] for o in obs]) for k in ("observation", "desired_goal")})
            steps = [e.step(a[j]) for j, e in enumerate(batch)]
            obs, infos = [s[0] for s in steps], [s[4] for s in steps]
        for o, info in zip(obs, infos, strict=True):
            succ.append(float(info["is_success"]))
            dist.append(float(np.linalg.norm(coarse.achieved(o["observation"]) - o["desired_goal"])))
        done += len(batch)
    for e in envs:
        e.close()
    return {
        "env": policy.env,
        "goal_space": policy.space.name,
        "success_rate": float(np.mean(succ)),
        "final_distance": float(np.mean(dist)),
        "episodes": len(succ),
        "seed": seed,
    }
