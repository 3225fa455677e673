"""Packed learners against separate ones: do K stacked runs learn faster than K processes?

    .venv/bin/python bench/pack.py --seconds 20 --rounds 3    # ~4 minutes; writes docs/RESULTS.md

Each arrangement trains 4 `cpu`-preset Push learners (3x256, batch 1024, the preset's precision; each
member samples its own relabelled batches from its own buffer) for a fixed time, in
worker processes started together, and reports the aggregate gradient steps per second
summed over the 4 runs (a run's training transitions/s is twice that: the preset's
2 transitions per step). Separate runs are timed one learner per process; an
arrangement of 2 processes runs both at once, as a sweep with `--workers 2` would.
Only the learner is timed: it is about three quarters of a run's time, and packing
cannot save collection work (each member steps its own envs).
Arrangements are interleaved over rounds and the best round kept (bench.timing).
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

RUNS = 4
#: (label, processes, runs per process, packed, torch threads per process)
ARRANGEMENTS = (
    ("separate: 2 processes at a time, 1 thread each", 2, 1, False, 1),
    ("separate: 1 process at a time, 2 threads", 1, 1, False, 2),
    ("pack of 4, 1 thread", 1, 4, True, 1),
    ("pack of 4, 2 threads", 1, 4, True, 2),
    ("2 packs of 2 at once, 1 thread each", 2, 2, True, 1),
)


def learners(runs: int, packed: bool, threads: int, first_seed: int):
    """A step function: one gradient step of each of `runs` learners (one pack, or one by one)."""
    import numpy as np
    import torch

    from agent.config import cpu
    from agent.envs import EPISODE_STEPS
    from agent.goals import goal_space
    from agent.packed_ddpg import PackedDDPG, fresh_member
    from agent.relabel import sample_batch
    from agent.replay import EpisodeBuffer

    torch.set_num_threads(threads)
    space = goal_space("push", "objgrip")
    members, buffers, rngs = [], [], []
    for i in range(runs):
        cfg = cpu("push", seed=first_seed + i, threads=threads)
        rng = np.random.default_rng(cfg.seed)
        m = fresh_member(cfg, space.obs_dim, space.dim, 4)
        buf = EpisodeBuffer(200, EPISODE_STEPS, space.obs_dim, space.dim, 4)
        # States scattered around a table position, goals near what they achieve: about
        # as many rewards 0 as real batches have; the learner's cost does not depend on it.
        obs = rng.normal(0, 0.1, (200, EPISODE_STEPS + 1, space.obs_dim))
        obs[..., :3] += (1.3, 0.75, 0.5)
        ag = space.achieved(obs.reshape(-1, space.obs_dim)).reshape(200, EPISODE_STEPS + 1, -1)
        dg = ag[:, :-1] + rng.normal(0, 0.05, ag[:, :-1].shape)
        buf.store(obs, ag, dg, rng.uniform(-1, 1, (200, EPISODE_STEPS, 4)))
        m.obs_norm.update(obs)
        m.goal_norm.update(ag)
        members.append(m), buffers.append(buf), rngs.append(rng)
    batch = cfg.batch_size

    def batches():
        return [sample_batch(b, batch, cfg.mix, space, r) for b, r in zip(buffers, rngs, strict=True)]

    if packed:
        pack = PackedDDPG(members)

        def step() -> None:
            pack.update(batches())
    else:

        def step() -> None:
            for m, b in zip(members, batches(), strict=True):
                m.update(b)

    for _ in range(3):
        step()
    return step


def worker(runs: int, packed: bool, threads: int, seconds: float, first_seed: int) -> None:
    """Time `runs` learners and print gradient steps/s summed over them."""
    step = learners(runs, packed, threads, first_seed)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds or n < 3:
        step()
        n += 1
    print(json.dumps({"steps_per_s": n * runs / (time.perf_counter() - t0)}))


#: torch ops by what they are, for the profile: where a step's time goes.
OP_KINDS = {
    "matmul": ("aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm"),
    "LayerNorm kernels": ("aten::native_layer_norm", "aten::native_layer_norm_backward"),
    "elementwise and reductions": (
        "aten::mul",
        "aten::addcmul",
        "aten::add_",
        "aten::add",
        "aten::sub",
        "aten::threshold_backward",
        "aten::clamp_min_",
        "aten::sum",
        "aten::tanh",
        "aten::tanh_backward",
        "aten::pow",
        "aten::mean",
        "aten::clamp",
        "aten::clamp_",
        "aten::neg",
        "aten::mse_loss",
        "aten::cat",
    ),
    "optimizer": ("aten::_fused_adam_", "aten::_foreach_lerp_", "aten::_foreach_copy_"),
}


def profile(steps: int = 10) -> list[str]:
    """Self CPU time per op kind: a pack of 4 against 4 learners one by one (1 thread, this process)."""
    from torch.profiler import profile as torch_profile

    rows = {}
    for label, packed in (("4 learners one by one", False), ("pack of 4", True)):
        step = learners(RUNS, packed, 1, 0)
        with torch_profile() as prof:
            for _ in range(steps):
                step()
        by_kind = dict.fromkeys([*OP_KINDS, "other (dispatch, copies, views, Python)"], 0.0)
        total = 0.0
        for ev in prof.key_averages():
            t = ev.self_cpu_time_total / 1e3 / steps  # ms per step of all 4
            total += t
            kind = next((k for k, ops in OP_KINDS.items() if ev.key in ops), None)
            by_kind[kind or "other (dispatch, copies, views, Python)"] += t
        rows[label] = (by_kind, total)
    labels = list(rows)
    lines = [
        f"| ms per step of all {RUNS} runs (1 thread, torch.profiler self time) | {' | '.join(labels)} |"
    ]
    lines.append("|---|" + "---|" * len(labels))
    for kind in rows[labels[0]][0]:
        lines.append(f"| {kind} | " + " | ".join(f"{rows[k][0][kind]:.1f}" for k in labels) + " |")
    lines.append("| total | " + " | ".join(f"{rows[k][1]:.1f}" for k in labels) + " |")
    return lines


def measure(processes: int, runs: int, packed: bool, threads: int, seconds: float) -> float:
    """Aggregate member gradient steps/s of `processes` workers started together."""
    cmd = [sys.executable, __file__, "--worker", str(runs), str(int(packed)), str(threads), str(seconds)]
    procs = [
        subprocess.Popen([*cmd, str(10 * p)], stdout=subprocess.PIPE, text=True, cwd=ROOT)
        for p in range(processes)
    ]
    total = 0.0
    for p in procs:
        out, _ = p.communicate()
        if p.returncode != 0:
            raise RuntimeError(f"worker failed ({p.returncode})")
        total += json.loads(out.strip().splitlines()[-1])["steps_per_s"]
    return total


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--worker":
        runs, packed, threads, seconds, seed = sys.argv[2:7]
        worker(int(runs), bool(int(packed)), int(threads), float(seconds), int(seed))
        return
    from bench.results import publish

    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=20.0, help="measured seconds per arrangement and round")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    where = profile()
    print("\n".join(where), flush=True)
    best = {label: 0.0 for label, *_ in ARRANGEMENTS}
    for r in range(args.rounds):
        for label, processes, runs, packed, threads in ARRANGEMENTS:
            best[label] = max(best[label], measure(processes, runs, packed, threads, args.seconds))
        print(f"round {r + 1}:", {k: round(v, 1) for k, v in best.items()}, flush=True)
    ref = max(best[label] for label, _, _, packed, _ in ARRANGEMENTS if not packed)
    from agent.config import cpu

    precision = "bf16" if cpu("push").amp == "bf16" else "fp32"
    lines = [
        f"Command: `.venv/bin/python bench/pack.py --seconds {args.seconds:g} --rounds {args.rounds}` "
        f"({time.strftime('%Y-%m-%d')}, {platform.processor() or platform.machine()}, torch "
        f"{__import__('torch').__version__}). {RUNS} `cpu`-preset Push OBJGRIP-fa learners (3x256, batch "
        f"1024, {precision}), each on its own buffer; best of {args.rounds} interleaved rounds.",
        "",
        f"| arrangement of {RUNS} runs | gradient steps/s, all runs | vs best separate |",
        "|---|---|---|",
    ]
    for label, v in best.items():
        lines.append(f"| {label} | {v:.1f} | {v / ref:.2f}x |")
    lines += ["", "Where the time goes (same command, in its own process first):", "", *where]
    publish("pack", "Packed runs against separate runs (learner)", lines, write=not args.no_write)


if __name__ == "__main__":
    main()
