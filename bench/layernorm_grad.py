"""How exact torch's CPU LayerNorm backward is on bf16 activations, and what exactness would cost.

    .venv/bin/python bench/layernorm_grad.py      # ~20 seconds; writes docs/RESULTS.md

The bf16 learner (`agent.precision`) feeds LayerNorm bf16 activations with fp32 affine
parameters, as autocast does. The input gradient comes out close to an fp64 reference,
but the gamma and beta gradients are sums over the batch, and torch 2.13's CPU kernel
loses several per cent in them at the batch sizes used here (its fp32 kernel does not).
This bench measures that error against fp64 sums of the very same bf16 tensors, and
times the native backward against the cheapest exact replacement found: the native
kernel for the input gradient only, plus gamma and beta sums in fp32 with eager ops.
The variants and the reference live in `agent.oracles` (tests/test_layernorm_grad.py
holds them to torch's fp32 kernel).
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from agent.oracles import exact_affine, make_case, native, reference, rel_error, upcast  # noqa: E402
from bench.results import publish  # noqa: E402
from bench.timing import rate  # noqa: E402

SHAPES = ((1000, 512), (1024, 256), (4000, 512))  # paper preset, cpu preset, a larger batch


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seconds", type=float, default=1.0, help="timing per variant and shape")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    lines = [
        f"Command: `.venv/bin/python bench/layernorm_grad.py` ({time.strftime('%Y-%m-%d')}, "
        f"{platform.processor() or platform.machine()}, {args.threads} torch threads, torch "
        f"{torch.__version__}). Largest error over the largest fp64 reference value, same tensors.",
        "",
        "| batch x width | dtype | backward | input grad | gamma grad | beta grad | us per call |",
        "|---|---|---|---|---|---|---|",
    ]
    for rows, width in SHAPES:
        for dtype in (torch.bfloat16, torch.float32):
            case = make_case(rows, width, dtype, seed=0)
            ref = reference(*case)
            variants = {"torch native": native}
            if dtype == torch.bfloat16:
                variants["native input grad + fp32 sums"] = exact_affine
                variants["fp32 kernel on upcast copies"] = upcast
            for name, fn in variants.items():
                errs = [rel_error(g, r) for g, r in zip(fn(*case), ref, strict=True)]
                us = 1e6 / rate(lambda fn=fn, case=case: fn(*case), args.seconds)
                dt = str(dtype).removeprefix("torch.")
                cells = " | ".join(f"{e:.1e}" for e in errs)
                lines.append(f"| {rows}x{width} | {dt} | {name} | {cells} | {us:.0f} |")
    publish("layernorm-grad", "LayerNorm backward on bf16 activations", lines, write=not args.no_write)


if __name__ == "__main__":
    main()
