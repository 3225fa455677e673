"""Where the bf16 update's time goes at the paper's size, and how close its matmuls run to this CPU's best.

    .venv/bin/python bench/learner_breakdown.py       # ~1 minute; writes docs/RESULTS.md

Two measurements that bound what further learner work can buy here. A torch.profiler
trace of the update (this project's bf16 update, FetchPush OBJGRIP-fa, 3x512, batch
1000) splits its op time into matrix products, LayerNorm, ReLU, Adam, dtype copies and
the rest, and gives the matrix products' achieved rate (the profiler's FLOP count over
their time). A bare bf16 matmul at the update's main shape and at larger shapes shows
the best rate this machine's cores reach with the same oneDNN kernels.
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
from torch.autograd.profiler_util import EventList
from torch.profiler import ProfilerActivity, profile

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from agent.config import paper  # noqa: E402
from agent.ddpg import DDPG  # noqa: E402
from agent.relabel import Batch, sample_batch  # noqa: E402
from bench.learner import filled_trainer  # noqa: E402
from bench.results import publish  # noqa: E402
from bench.timing import rate  # noqa: E402

CATEGORIES = {
    "matrix products": ("aten::mm", "aten::addmm"),
    "LayerNorm forward and backward": ("aten::native_layer_norm", "aten::native_layer_norm_backward"),
    "ReLU forward and backward": ("aten::clamp_min_", "aten::threshold_backward", "aten::relu_"),
    "Adam (kernel and Optimizer.step)": (
        "aten::_fused_adam_",
        "Optimizer.step#Adam.step",
        "aten::_foreach_add_",
    ),
    "dtype casts and copies": ("aten::copy_", "aten::_to_copy"),
}
MATMUL_SHAPES = ((1000, 512, 512), (4000, 512, 512), (2048, 2048, 2048))


def _trace(agent: DDPG, batches: list[Batch], updates: int, flops: bool) -> EventList:
    with profile(activities=[ProfilerActivity.CPU], with_flops=flops) as prof:
        for i in range(updates):
            agent.update(batches[i % len(batches)])
    return prof.key_averages()


def op_split(updates: int) -> tuple[dict[str, float], float, float]:
    """(share of op time per category, ms of op time per update, matmul TFLOP/s in the update).

    FLOP counting slows the profiled ops severalfold, so the FLOPs come from a second
    trace and the times from one without it.
    """
    cfg = paper("push", warmup_transitions=10**9, amp="bf16")
    with tempfile.TemporaryDirectory() as d:
        t = filled_trainer(cfg, Path(d), 96)
        rng = np.random.default_rng(0)
        batches = [sample_batch(t.buffer, cfg.batch_size, cfg.mix, t.space, rng) for _ in range(4)]
        for b in batches * 2:
            t.agent.update(b)
        events = _trace(t.agent, batches, updates, flops=False)
        counted = _trace(t.agent, batches, updates, flops=True)
    total = sum(e.self_cpu_time_total for e in events)
    split = {
        c: sum(e.self_cpu_time_total for e in events if e.key in names) / total
        for c, names in CATEGORIES.items()
    }
    split["everything else"] = 1.0 - sum(split.values())
    matmuls = CATEGORIES["matrix products"]
    mm_s = sum(e.self_cpu_time_total for e in events if e.key in matmuls) * 1e-6
    mm_flops = sum(e.flops for e in counted if e.key in matmuls)
    return split, total / updates / 1e3, mm_flops / mm_s / 1e12


def matmul_rate(m: int, n: int, k: int, seconds: float) -> float:
    a = torch.randn(m, k, dtype=torch.bfloat16)
    b = torch.randn(n, k, dtype=torch.bfloat16)
    for _ in range(5):
        a @ b.t()
    return rate(lambda: a @ b.t(), seconds) * 2 * m * n * k / 1e12


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--updates", type=int, default=40)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    split, ms, in_update = op_split(args.updates)
    lines = [
        f"Command: `.venv/bin/python bench/learner_breakdown.py` ({time.strftime('%Y-%m-%d')}, "
        f"{platform.processor() or platform.machine()}, {args.threads} torch threads, "
        f"torch {torch.__version__}). torch.profiler over {args.updates} bf16 updates at the paper's "
        f"size: {ms:.1f} ms of op time per update.",
        "",
        "| part of the update | share of op time |",
        "|---|---|",
        *(f"| {c} | {s * 100:.0f} % |" for c, s in split.items()),
        "",
        "| bf16 matmul | TFLOP/s |",
        "|---|---|",
        f"| inside the update (all its mm/addmm) | {in_update:.2f} |",
        *(f"| bare {m}x{k} @ {k}x{n} | {matmul_rate(m, n, k, 2.0):.2f} |" for m, n, k in MATMUL_SHAPES),
    ]
    publish("learner-breakdown", "Where the learner's time goes", lines, write=not args.no_write)


if __name__ == "__main__":
    main()
