"""Training throughput at the `paper` and `cpu` presets, written into docs/RESULTS.md.

    .venv/bin/python bench/throughput.py            # ~2 minutes on a 2-core CPU

Measures, for each preset on FetchPush (OBJGRIP, futureactual):
- collection: environment transitions/s of the N lockstep envs with the actor acting;
- learning: gradient steps/s (and replayed samples/s) of the DDPG update on batches
  relabelled from a filled buffer, the way the training loop calls it;
- the training rate that follows from those two if they add up in time, and the
  measured rate of the real loop, sequential and with the collector thread (overlap).
Run it on an otherwise idle machine: every number is wall-clock.
"""

from __future__ import annotations

import argparse
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from agent.config import cpu, paper  # noqa: E402
from agent.relabel import sample_batch  # noqa: E402
from agent.train import Trainer  # noqa: E402
from bench.results import write_block  # noqa: E402


def measure(cfg, seconds: float) -> dict[str, float]:
    with tempfile.TemporaryDirectory() as d:
        t = Trainer(cfg, Path(d))
        # Fill the buffer with one warm-up episode batch (random actions, no learning).
        t.collect_episodes([])
        n, T = cfg.n_envs, 50
        obs = np.stack([e.reset(seed=i)["observation"] for i, e in enumerate(t.envs)])
        goal = np.stack([t.space.protoge(e.env.unwrapped.goal) for e in t.envs])
        steps, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds / 2 or steps < T:
            a = t.agent.act(obs, goal)
            for i, e in enumerate(t.envs):
                obs[i] = e.step(a[i])
            steps += n
        collect = steps / (time.perf_counter() - t0)
        for _ in range(3):  # warm up allocator and kernels
            t.agent.update(sample_batch(t.buffer, cfg.batch_size, cfg.mix, t.space, t.rng))
        k, t0 = 0, time.perf_counter()
        last = None
        while time.perf_counter() - t0 < seconds / 2 or k < 5:
            last = t.agent.update(sample_batch(t.buffer, cfg.batch_size, cfg.mix, t.space, t.rng))
            k += 1
        last["q"].item()  # wait for the last step
        updates = k / (time.perf_counter() - t0)
    per_transition = 1.0 / collect + 1.0 / (cfg.transitions_per_update * updates)
    return {
        "collect_transitions_s": collect,
        "updates_s": updates,
        "samples_s": updates * cfg.batch_size,
        "train_transitions_s": 1.0 / per_transition,
    }


def loop_rates(seconds: float, rounds: int = 2) -> dict[str, float]:
    """Transitions/s of the real training loop (collect + learn) at the cpu preset's ratio."""
    modes = {
        "sequential, 2 threads": dict(overlap=False, threads=2),
        "overlap, learner 1 thread": dict(overlap=True, threads=1),
        "overlap, learner 2 threads": dict(overlap=True, threads=2),
    }
    trainers = {}
    dirs = []
    for name, kw in modes.items():
        d = tempfile.TemporaryDirectory()
        dirs.append(d)
        t = Trainer(cpu("push", **kw), Path(d.name))
        while t.env_steps <= t.cfg.warmup_transitions:  # past warm-up: learning from here on
            t.collect_episodes([])
        trainers[name] = t
    best = dict.fromkeys(modes, 0.0)
    for _ in range(rounds):
        for name, t in trainers.items():
            torch.set_num_threads(t.cfg.threads)
            steps0, t0 = t.env_steps, time.perf_counter()
            while time.perf_counter() - t0 < seconds / rounds:
                t.collect_episodes([])
            best[name] = max(best[name], (t.env_steps - steps0) / (time.perf_counter() - t0))
            print(name, round(best[name], 1), flush=True)
    for d in dirs:
        d.cleanup()
    torch.set_num_threads(2)
    return best


def learner_grid(seconds: float) -> list[tuple[int, int, str, float]]:
    """Replayed samples/s of one update by (width, batch, amp): what the cpu preset picks from."""
    out = []
    for hidden in (256, 512):
        for batch in (1024, 2048):
            for amp in ("none", "bf16"):
                cfg = cpu("push", hidden=hidden, batch_size=batch, amp=amp, warmup_transitions=0, threads=2)
                r = measure(cfg, seconds)
                out.append((hidden, batch, amp, r["samples_s"]))
                print(hidden, batch, amp, round(r["samples_s"]), flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=30.0, help="time per preset and phase pair")
    ap.add_argument("--no-write", action="store_true")
    ap.add_argument("--grid", action="store_true", help="also measure the learner grid behind the cpu preset")
    args = ap.parse_args()
    rows = []
    for name, cfg in (
        ("paper", paper("push", warmup_transitions=0, threads=2)),
        ("cpu", cpu("push", warmup_transitions=0, threads=2)),
    ):
        torch.manual_seed(0)
        r = measure(cfg, args.seconds)
        rows.append((name, cfg, r))
        print(name, {k: round(v, 1) for k, v in r.items()}, flush=True)
    lines = [
        f"Command: `.venv/bin/python bench/throughput.py --seconds {args.seconds:g}"
        f"{' --grid' if args.grid else ''}` "
        f"({time.strftime('%Y-%m-%d')}, {platform.processor() or platform.machine()}, "
        f"{torch.get_num_threads()} torch threads, torch {torch.__version__}).",
        "",
        "| preset | nets | batch | amp | envs | collect transitions/s | gradient steps/s "
        "| replayed samples/s | training transitions/s at the preset's ratio |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, cfg, r in rows:
        lines.append(
            f"| {name} | {cfg.layers}x{cfg.hidden} | {cfg.batch_size} | {cfg.amp} | {cfg.n_envs} | "
            f"{r['collect_transitions_s']:.0f} | {r['updates_s']:.1f} | {r['samples_s']:.0f} | "
            f"{r['train_transitions_s']:.0f} |"
        )
    lines += [
        "",
        "The whole training loop at the cpu preset's ratio (Trainer.collect_episodes after warm-up, "
        "measured interleaved, best of 2 rounds): sequential learning vs the collector thread "
        "(`--overlap true`) beside the learner.",
        "",
        "| loop | training transitions/s |",
        "|---|---|",
    ]
    lines += [f"| {k} | {v:.0f} |" for k, v in loop_rates(args.seconds).items()]
    if args.grid:
        lines += [
            "",
            "Learner grid (FetchPush OBJGRIP, 3 hidden layers, 2 threads): replayed samples/s of "
            "the update, the quantity that decides how fast Push learns per wall-clock second.",
            "",
            "| width | batch | amp | samples/s |",
            "|---|---|---|---|",
        ]
        lines += [f"| {h} | {b} | {a} | {v:.0f} |" for h, b, a, v in learner_grid(args.seconds / 2)]
    if not args.no_write:
        write_block("throughput", "Training throughput", lines)


if __name__ == "__main__":
    main()
