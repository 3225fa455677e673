"""Learner speed at the paper's size: this project's DDPG update against a plain fp32 one.

    .venv/bin/python bench/learner.py --seconds 30 --rounds 10    # ~3 minutes; writes docs/RESULTS.md

Both learners sample the same relabelled batches (`agent.relabel.sample_batch`) from
one buffer of real FetchPush episodes and run the same maths (3x512 LayerNorm MLPs,
batch 1000, clipped targets, action L2, polyak every 40). The plain reference is
the update as it is usually written: tensors built per field, for-loop Adam, the
critic's gradients computed in the actor pass and thrown away, `.item()` for logging
every step, polyak through a Python loop over parameters. The "autocast" row is this
project's bf16 update with torch.autocast in place of its bf16 working copies
(`agent.precision`), to show what those buy; it is `agent.oracles.autocast_update`,
the oracle tests/test_precision.py holds the working-copy update to. The rows are measured
interleaved in one process (round robin, best-of rounds), so machine noise hits them
alike and the ratios mean something on a shared machine.
"""

from __future__ import annotations

import argparse
import copy
import platform
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from agent.config import TrainConfig, paper  # noqa: E402
from agent.ddpg import DDPG  # noqa: E402
from agent.oracles import autocast_update  # noqa: E402
from agent.relabel import Batch, sample_batch  # noqa: E402
from agent.train import Trainer  # noqa: E402
from bench.results import publish  # noqa: E402
from bench.timing import best_of_rounds  # noqa: E402


class PlainDDPG:
    """The textbook fp32 update, kept deliberately free of this project's speed work."""

    def __init__(self, agent: DDPG, cfg: TrainConfig):
        self.cfg = cfg
        self.agent = agent  # for the normalizers only
        self.actor = copy.deepcopy(agent.actor)
        self.critic = copy.deepcopy(agent.critic)
        self.actor_target = copy.deepcopy(agent.actor)
        self.critic_target = copy.deepcopy(agent.critic)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.lr_actor, foreach=False)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=cfg.lr_critic, foreach=False)
        self.updates = 0

    def _inputs(self, obs: np.ndarray, goal: np.ndarray) -> torch.Tensor:
        a = self.agent
        o = np.clip((obs - a.obs_norm.mean) / a.obs_norm.std, -self.cfg.clip_obs, self.cfg.clip_obs)
        g = np.clip((goal - a.goal_norm.mean) / a.goal_norm.std, -self.cfg.clip_obs, self.cfg.clip_obs)
        return torch.tensor(np.concatenate([o, g], axis=1), dtype=torch.float32)

    def update(self, batch: Batch) -> dict[str, float]:
        cfg = self.cfg
        x = self._inputs(batch.obs, batch.goal)
        x_next = self._inputs(batch.next_obs, batch.goal)
        act = torch.tensor(batch.act, dtype=torch.float32)
        reward = torch.tensor(batch.reward, dtype=torch.float32)
        with torch.no_grad():
            next_q = self.critic_target(x_next, self.actor_target(x_next))
            target = torch.clamp(reward + cfg.gamma * next_q, -1.0 / (1.0 - cfg.gamma), 0.0)
        critic_loss = (self.critic(x, act) - target).pow(2).mean()
        self.critic_opt.zero_grad()
        critic_loss.backward()
        self.critic_opt.step()
        pi = self.actor(x)
        actor_loss = -self.critic(x, pi).mean() + cfg.action_l2 * pi.pow(2).mean()
        self.actor_opt.zero_grad()
        actor_loss.backward()
        self.actor_opt.step()
        self.updates += 1
        if self.updates % cfg.target_every == 0:
            with torch.no_grad():
                for net, tgt in ((self.actor, self.actor_target), (self.critic, self.critic_target)):
                    for p, tp in zip(net.parameters(), tgt.parameters(), strict=True):
                        tp.data.mul_(1 - cfg.polyak).add_(cfg.polyak * p.data)
        return {"critic_loss": critic_loss.item(), "actor_loss": actor_loss.item()}


def filled_trainer(cfg: TrainConfig, d: Path, episodes: int) -> Trainer:
    """A trainer whose buffer and normalizers hold `episodes` random-action episodes."""
    t = Trainer(cfg, d)
    while t.episodes < episodes:
        t.collect_episodes([])
    return t


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=20.0, help="measured seconds per learner")
    ap.add_argument("--rounds", type=int, default=3, help="round-robin rounds (best round is reported)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    base = paper("push", warmup_transitions=10**9, threads=args.threads)
    learners: dict[str, Callable[[], object]] = {}
    with tempfile.TemporaryDirectory() as d:
        t = filled_trainer(base, Path(d), 96)
        rng = np.random.default_rng(0)

        def batch() -> Batch:
            return sample_batch(t.buffer, base.batch_size, base.mix, t.space, rng)

        plain = PlainDDPG(t.agent, base)
        learners["plain fp32 (reference)"] = lambda: plain.update(batch())
        for amp in ("none", "bf16"):
            cfg = paper("push", amp=amp, threads=args.threads)
            agent = DDPG(
                copy.deepcopy(t.agent.actor),
                copy.deepcopy(t.agent.critic),
                t.agent.obs_norm,
                t.agent.goal_norm,
                cfg,
            )
            learners[f"protoge {'fp32' if amp == 'none' else amp}"] = lambda a=agent: a.update(batch())
            if amp == "bf16":
                old = copy.deepcopy(agent)
                learners["protoge bf16, autocast instead of working copies"] = lambda a=old: autocast_update(
                    a, batch()
                )
        for step in learners.values():  # warm up kernels and allocator
            for _ in range(3):
                step()
        best = best_of_rounds(learners, args.seconds, args.rounds)
    ref = best["plain fp32 (reference)"]
    lines = [
        f"Command: `.venv/bin/python bench/learner.py --seconds {args.seconds:g} --rounds {args.rounds}` "
        f"({time.strftime('%Y-%m-%d')}, {platform.processor() or platform.machine()}, "
        f"{args.threads} torch threads, torch {torch.__version__}). FetchPush OBJGRIP-fa, paper size "
        f"(3x512, batch {base.batch_size}), best of {args.rounds} interleaved rounds.",
        "",
        "| learner | gradient steps/s | samples/s | vs plain fp32 |",
        "|---|---|---|---|",
    ]
    for name, v in best.items():
        lines.append(f"| {name} | {v:.1f} | {v * base.batch_size:.0f} | {v / ref:.2f}x |")
    publish("learner", "Learner speed at the paper's size", lines, write=not args.no_write)


if __name__ == "__main__":
    main()
