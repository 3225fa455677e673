"""How exact torch's CPU LayerNorm backward is on bf16 activations, and what exactness would cost.

    .venv/bin/python bench/layernorm_grad.py      # ~20 seconds; writes docs/RESULTS.md

The bf16 learner (`agent.precision`) feeds LayerNorm bf16 activations with fp32 affine
parameters, as autocast does. The input gradient comes out close to an fp64 reference,
but the gamma and beta gradients are sums over the batch, and torch 2.13's CPU kernel
loses several per cent in them at the batch sizes used here (its fp32 kernel does not).
This bench measures that error against fp64 sums of the very same bf16 tensors, and
times the native backward against the cheapest exact replacement found: the native
kernel for the input gradient only, plus gamma and beta sums in fp32 with eager ops.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.results import publish  # noqa: E402
from bench.timing import rate  # noqa: E402

aten = torch.ops.aten
T = torch.Tensor
Grads = tuple[T, T, T]  # input, gamma, beta
EPS = 1e-5
SHAPES = ((1000, 512), (1024, 256), (4000, 512))  # paper preset, cpu preset, a larger batch


def make_case(rows: int, width: int, dtype: torch.dtype, seed: int) -> tuple[T, ...]:
    """Pre-LN activations, an upstream gradient, fp32 affine parameters and the saved statistics."""
    g = torch.Generator().manual_seed(seed)
    z = torch.randn(rows, width, generator=g).to(dtype)
    dy = torch.randn(rows, width, generator=g).to(dtype)
    gamma = torch.rand(width, generator=g) + 0.5
    beta = torch.randn(width, generator=g) * 0.1
    _, mean, rstd = aten.native_layer_norm(z, (width,), gamma, beta, EPS)
    return z, dy, gamma, beta, mean, rstd


def native(z: T, dy: T, gamma: T, beta: T, mean: T, rstd: T) -> Grads:
    return aten.native_layer_norm_backward(dy, z, (z.shape[1],), mean, rstd, gamma, beta, [True, True, True])


def exact_affine(z: T, dy: T, gamma: T, beta: T, mean: T, rstd: T) -> Grads:
    """Native input gradient; gamma and beta gradients summed in fp32."""
    (dx, _, _) = aten.native_layer_norm_backward(
        dy, z, (z.shape[1],), mean, rstd, gamma, beta, [True, False, False]
    )
    xhat_dy = torch.sub(z, mean).mul_(rstd).mul_(dy)
    return dx, xhat_dy.sum(0), dy.sum(0, dtype=torch.float32)


def upcast(z: T, dy: T, gamma: T, beta: T, mean: T, rstd: T) -> Grads:
    """torch's fp32 kernel on fp32 copies; the input gradient goes back to bf16 for the matmuls."""
    dx, dgamma, dbeta = native(z.float(), dy.float(), gamma, beta, mean, rstd)
    return dx.to(z.dtype), dgamma, dbeta


def reference(z: T, dy: T, gamma: T, beta: T, mean: T, rstd: T) -> Grads:
    """fp64 maths on the same (bf16-valued) tensors and the same saved statistics."""
    z, dy, m, s, gm = z.double(), dy.double(), mean.double(), rstd.double(), gamma.double()
    xhat = (z - m) * s
    dxhat = dy * gm
    dx = s * (dxhat - dxhat.mean(1, keepdim=True) - xhat * (dxhat * xhat).mean(1, keepdim=True))
    return dx, (dy * xhat).sum(0), dy.sum(0)


def rel_error(got: torch.Tensor, ref: torch.Tensor) -> float:
    """Largest error over the largest reference magnitude: scale-free, robust to near-zero entries."""
    return float((got.double() - ref).abs().max() / ref.abs().max())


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
