"""Evaluate a policy: coarse success (the env's own `is_success`) on the final step."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from agent.envs import EPISODE_STEPS, make_env
from agent.goals import GoalSpace, coarse_space_name, goal_space
from agent.policy import Policy
from agent.stats import wilson_interval


def run_episodes(
    envs: list,
    act: Callable[[dict[str, np.ndarray]], np.ndarray],
    episodes: int,
    seed: int,
    coarse: GoalSpace,
    info_goal_key: str | None = None,
    progress: Callable[[int], None] | None = None,
    per_episode: bool = False,
) -> dict:
    """Play `episodes` episodes on `envs` in lockstep batches, episode k reset with seed + k.

    `act` maps batched {observation, desired_goal} to actions. The final distance is
    measured to the env's own coarse goal: the observation's `desired_goal` for the
    unmodified env, or `info[info_goal_key]` for a wrapper whose `desired_goal` is a
    Protoge (ProtogeWrapper.COARSE_GOAL; the observation holds only declared keys).
    `progress(done)` is called after each batch; it may raise to stop early.
    `per_episode` adds each episode's success ("successes"): two agents evaluated with one
    seed face the same episodes, so their outcomes pair episode by episode.
    """
    succ, dist = [], []
    done = 0
    while done < episodes:
        batch = envs[: min(len(envs), episodes - done)]
        obs = [e.reset(seed=seed + done + j)[0] for j, e in enumerate(batch)]
        infos: list[dict] = []
        for _ in range(EPISODE_STEPS):
            a = act({k: np.stack([o[k] for o in obs]) for k in ("observation", "desired_goal")})
            steps = [e.step(a[j]) for j, e in enumerate(batch)]
            obs, infos = [s[0] for s in steps], [s[4] for s in steps]
        for o, info in zip(obs, infos, strict=True):
            succ.append(float(info["is_success"]))
            goal = o["desired_goal"] if info_goal_key is None else info[info_goal_key]
            dist.append(float(np.linalg.norm(coarse.achieved(o["observation"]) - goal)))
        done += len(batch)
        if progress is not None:
            progress(done)
    out = {
        "success_rate": float(np.mean(succ)),
        "final_distance": float(np.mean(dist)),
        "episodes": len(succ),
    }
    return {**out, "successes": [bool(v) for v in succ]} if per_episode else out


def evaluate_policy(
    policy: Policy,
    episodes: int = 100,
    seed: int = 123,
    n_envs: int = 10,
    progress: Callable[[int], None] | None = None,
    per_episode: bool = False,
) -> dict:
    """Success rate and mean final distance of `policy` on the unmodified env.

    Episode k starts from `reset(seed=seed + k)`: start state and goal as the env draws
    them, so two policies evaluated with one seed face the same episodes. The rate comes
    with its 95 % Wilson interval (`success_ci95`), so a score is read with its noise.
    """
    if episodes < 1:
        raise ValueError(f"an evaluation needs at least 1 episode, got {episodes}")
    if seed < 0:  # gymnasium refuses it, deep inside a reset
        raise ValueError(f"the seed must be >= 0, got {seed}")
    coarse = goal_space(policy.env, coarse_space_name(policy.env))
    envs = [make_env(policy.env) for _ in range(min(n_envs, episodes))]
    try:
        result = run_episodes(
            envs, policy, episodes, seed, coarse, progress=progress, per_episode=per_episode
        )
    finally:
        for e in envs:
            e.close()
    interval = wilson_interval(round(result["success_rate"] * result["episodes"]), result["episodes"])
    return {
        "env": policy.env,
        "goal_space": policy.space.name,
        **result,
        "success_ci95": [round(v, 4) for v in interval],
        "seed": seed,
    }
