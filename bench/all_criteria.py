"""Which ALL criteria does a final state miss, and by how much, per dimension?

Why ALL does not learn (issue "Results 2"): if even the states that reach the coarse
goal seldom reach its ALL Protoge, the Protoge asks for something a competent pusher
does not do, and no amount of training on it helps. This rolls a policy out on the
unmodified env (the shipped OBJGRIP agent by default, which solves Push) and, on each
final step, measures every ALL dim against the ALL Protoge of the episode's coarse goal.

    python bench/all_criteria.py --agent checkpoints/push-objgrip-futureactual --episodes 100
    python bench/all_criteria.py --agent checkpoints/push-objgrip-futureactual --space all-paper
"""

from __future__ import annotations

import argparse
import dataclasses
import json

import numpy as np

from agent.envs import EPISODE_STEPS, make_env
from agent.goals import FEATURE_THRESHOLD, OBS_NAMES, Criterion, GoalSpace, goal_space
from agent.policy import load_policy


def final_states(agent: str, episodes: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Final observations (N, 25), coarse goals (N, 3) and coarse success (N,)."""
    policy = load_policy(agent)
    env = make_env(policy.env)
    obs_all, goals, succ = [], [], []
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        for _ in range(EPISODE_STEPS):
            obs, _, _, _, info = env.step(policy(obs))
        obs_all.append(obs["observation"])
        goals.append(obs["desired_goal"])
        succ.append(bool(info["is_success"]))
    env.close()
    return np.array(obs_all), np.array(goals), np.array(succ)


def paper_all(env: str) -> GoalSpace:
    """ALL with the paper's hard-coded thresholds: element-wise 0.05 on every dim it adds
    (object_rel_pos, fingers, Euler angles, velocities), for comparison on the same states."""
    space = goal_space(env, "all")
    others = tuple(i for i in range(25) if i not in (*range(0, 3), *range(3, 6)))
    criteria = (space.criteria[0], space.criteria[1], Criterion(others, "linf", FEATURE_THRESHOLD))
    return dataclasses.replace(space, criteria=criteria)


def criteria_report(space: GoalSpace, obs: np.ndarray, coarse_goal: np.ndarray) -> dict:
    """Per criterion: share of states that meet it; per dim: share within threshold and median |diff|."""
    ach, goal = space.achieved(obs), space.protoge(coarse_goal)
    crits = {}
    dims = {}
    for c in space.criteria:
        diff = ach[:, list(c.dims)] - goal[:, list(c.dims)]
        size = np.linalg.norm(diff, axis=1) if c.norm == "l2" else np.abs(diff).max(axis=1)
        part = OBS_NAMES[space.achieved_index[c.dims[0]]].split(".")[0]
        crits[f"{part} ({len(c.dims)} dims)"] = {
            "met": float(np.mean(size < c.threshold)),
            "threshold": c.threshold,
        }
        for j, d in enumerate(c.dims):
            a = np.abs(diff[:, j])
            dims[OBS_NAMES[space.achieved_index[d]]] = {
                "within": float(np.mean(a < c.threshold)),
                "median_abs": float(np.median(a)),
                "p90_abs": float(np.quantile(a, 0.9)),
            }
    return {
        "states": len(obs),
        "all_met": float(np.mean(space.success(ach, goal))),
        "criteria": crits,
        "dims": dims,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--agent", default="checkpoints/push-objgrip-futureactual")
    p.add_argument(
        "--space",
        default="all",
        help="goal space whose Protoge final states are checked on ('all-paper': "
        "ALL with the paper's thresholds)",
    )
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=123)
    args = p.parse_args()
    env = load_policy(args.agent).env
    space = paper_all(env) if args.space == "all-paper" else goal_space(env, args.space)
    obs, goals, succ = final_states(args.agent, args.episodes, args.seed)
    out = {
        "agent": args.agent,
        "space": args.space,
        "coarse_success": float(succ.mean()),
        "all_final_states": criteria_report(space, obs, goals),
        "coarse_successes_only": criteria_report(space, obs[succ], goals[succ]) if succ.any() else None,
    }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
