"""Reference implementations that this project's fast paths are held to.

Each function here is the slow, plainly written version of something the learner
does faster: the tests hold the fast code to it (tests/test_precision.py,
tests/test_layernorm_grad.py) and the benches measure against it (bench/learner.py,
bench/layernorm_grad.py). One definition serves both, so what is timed is what is
tested. Nothing here imports app/ or bench/.

- `autocast_update`: the DDPG update with torch.autocast on the modules, as it was
  written before `agent.precision`'s bf16 working copies.
- `make_case`, `native`, `exact_affine`, `upcast`, `reference`, `rel_error`: LayerNorm's
  backward on bf16 activations, torch's kernel and exact variants beside an fp64
  reference on the very same tensors.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from agent import acting

if TYPE_CHECKING:
    from agent.ddpg import DDPG
    from agent.relabel import Batch

aten = torch.ops.aten
T = torch.Tensor
Grads = tuple[T, T, T]  # input, gamma, beta
EPS = 1e-5


def autocast_update(agent: DDPG, batch: Batch) -> float:
    """`agent`'s update as it was written before `agent.precision`: torch.autocast on the modules.

    The bench's "autocast" row, and the oracle that tests/test_precision.py holds the
    working-copy update to, bit for bit. Returns the critic loss.
    """
    cfg = agent.cfg

    def cast():
        return acting.precision(cfg.amp, agent.device)

    obs, goal, act, reward, next_obs = agent.to_tensors(batch)
    x, x_next = agent.inputs(obs, goal), agent.inputs(next_obs, goal)
    with torch.no_grad(), cast():
        next_q = agent.critic_target(x_next, agent.actor_target(x_next)).float()
        target = (reward.squeeze(1) + cfg.gamma * next_q).clamp(agent.q_min, 0.0)
    with cast():
        critic_loss = (agent.critic(x, act).float() - target).pow(2).mean()
    agent.critic_opt.zero_grad()
    critic_loss.backward()
    agent.critic_opt.step()
    agent.critic.requires_grad_(False)
    with cast():
        pi = agent.actor(x)
        actor_loss = -agent.critic(x, pi).float().mean() + cfg.action_l2 * pi.float().pow(2).mean()
    agent.actor_opt.zero_grad()
    actor_loss.backward()
    agent.actor_opt.step()
    agent.critic.requires_grad_(True)
    agent.updates += 1
    if agent.updates % cfg.target_every == 0:
        agent.polyak_update()
    return float(critic_loss.detach())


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
    """torch's own LayerNorm backward kernel, all three gradients."""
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
