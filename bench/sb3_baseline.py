"""Stable-Baselines3 DDPG + HER on FetchPush-v4 at the `cpu` preset's size, for comparison.

SB3 is not a project dependency; give it its own venv (pip takes the local CPU torch
wheel for the exact pin):

    python3 -m venv /tmp/sb3venv && /tmp/sb3venv/bin/pip install torch==2.13.0 \\
        'stable-baselines3>=2.3' gymnasium-robotics==1.4.2 'mujoco<3.12'
    /tmp/sb3venv/bin/python bench/sb3_baseline.py --seed 0 --minutes 20

Matched to the `cpu` preset: 8 envs, 3x256 actor and critic, batch 1024, one
gradient step per 2 transitions, HER `future` with 4 sampled goals (80 % relabelled,
the paper's `future`), lr 1e-3, gamma 0.98, Gaussian noise 0.1, 2,000 random warm-up
transitions, 2 torch threads. SB3 has no Protoge, so it trains on the coarse goal,
as OBJ-f does. Target updates: SB3 moves the targets every step, so tau = 0.05 / 40
matches the preset's 0.05 every 40 steps. Test success is measured like the
project's: 24 deterministic episodes, the env's own `is_success` on the last step,
every 100 training episodes; wall_s excludes nothing but process start-up. The
metrics land in runs/e2e/sb3-s<seed>/metrics.jsonl for bench/end_to_end.py.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

with contextlib.redirect_stderr(io.StringIO()):
    import gymnasium_robotics

from stable_baselines3 import DDPG, HerReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.noise import NormalActionNoise

gym.register_envs(gymnasium_robotics)
RUNS = Path(__file__).resolve().parent.parent / "runs" / "e2e"
N_ENVS, EVAL_EVERY, EVAL_EPISODES = 8, 100, 24


def evaluate(model: DDPG, env: gym.Env, episodes: int, seed: int) -> float:
    wins = 0.0
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        for _ in range(50):
            action, _ = model.predict(obs, deterministic=True)
            obs, _, _, _, info = env.step(action)
        wins += float(info["is_success"])
    return wins / episodes


class EvalAndStop(BaseCallback):
    """Evaluate every EVAL_EVERY episodes; stop at the target or when the time is up."""

    def __init__(self, out: Path, minutes: float, target: float):
        super().__init__()
        self.out, self.deadline, self.target = out, minutes * 60, target
        self.eval_env = gym.make("FetchPush-v4")
        self.t0 = time.perf_counter()
        self.next_eval, self.evals = EVAL_EVERY * 50, 0

    def _on_step(self) -> bool:
        steps = self.num_timesteps
        if steps < self.next_eval:
            return True
        self.next_eval += EVAL_EVERY * 50
        success = evaluate(self.model, self.eval_env, EVAL_EPISODES, 1_000_003 + self.evals * EVAL_EPISODES)
        self.evals += 1
        wall = time.perf_counter() - self.t0
        line = {
            "episodes": steps // 50,
            "env_steps": steps,
            "wall_s": round(wall, 2),
            "test_success": success,
        }
        with open(self.out / "metrics.jsonl", "a") as f:
            f.write(json.dumps(line) + "\n")
        print(line, flush=True)
        return success < self.target and wall < self.deadline


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--minutes", type=float, default=20.0)
    ap.add_argument("--target", type=float, default=0.9)
    args = ap.parse_args()
    torch.set_num_threads(2)
    out = RUNS / f"sb3-s{args.seed}"
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.jsonl").unlink(missing_ok=True)
    env = make_vec_env("FetchPush-v4", n_envs=N_ENVS, seed=args.seed)
    model = DDPG(
        "MultiInputPolicy",
        env,
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs=dict(n_sampled_goal=4, goal_selection_strategy="future"),
        learning_rate=1e-3,
        buffer_size=1_000_000,
        learning_starts=2000,
        batch_size=1024,
        tau=0.05 / 40,
        gamma=0.98,
        train_freq=(1, "step"),  # one step of all 8 envs = 8 transitions ...
        gradient_steps=N_ENVS // 2,  # ... pays 4 gradient steps: one per 2 transitions
        action_noise=NormalActionNoise(np.zeros(4), 0.1 * np.ones(4)),
        policy_kwargs=dict(net_arch=[256, 256, 256]),
        seed=args.seed,
        device="cpu",
        verbose=0,
    )
    # Its own venv lacks this project's packages, so the temp + rename is spelled out here.
    tmp = out / ".config.json.tmp"
    tmp.write_text(json.dumps({"library": "stable-baselines3", **vars(args)}, indent=1))
    os.replace(tmp, out / "config.json")
    model.learn(total_timesteps=10**8, callback=EvalAndStop(out, args.minutes, args.target))


if __name__ == "__main__":
    main()
