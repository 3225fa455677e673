"""K actor or critic networks of one shape held as one: stacked weights, batched matmuls.

A pack (agent.packed_ddpg) trains K runs' networks in one process. Member k's networks are the k-th
slices of these tensors, laid out in the order `agent.networks.mlp` gives its
parameters, so a member converts to and from an ordinary `Actor`/`Critic` by zipping
parameter lists. Why one update over K slices is K independent updates: the packed
loss is the sum of the members' losses, and d(sum)/d(loss_k) = 1, so slice k gets
exactly its own gradient; Adam and the polyak lerp are elementwise, so one fused step
over the stacked tensors is K separate steps.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn


class StackedLinear(nn.Module):
    """K Linear layers: weight (K, out, in), bias (K, out); x (K, B, in) -> (K, B, out)."""

    cast_to_compute = True  # agent.precision: bf16 working copies, like nn.Linear

    def __init__(self, k: int, inp: int, out: int):
        super().__init__()
        self.weight = nn.Parameter(torch.zeros(k, out, inp))
        self.bias = nn.Parameter(torch.zeros(k, out))

    @staticmethod
    def apply_params(w: torch.Tensor, b: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(b.unsqueeze(1), x, w.transpose(1, 2))


class StackedLayerNorm(nn.Module):
    """K LayerNorms over the last dim, each with its own affine parameters (K, width).

    As in a single run under bf16 (agent.precision), the affine parameters stay fp32 and
    the affine step runs in fp32 on the normalized bf16 activations; its result is cast
    back to the activations' dtype for the next matmul.
    """

    def __init__(self, k: int, width: int, eps: float = 1e-5):
        super().__init__()
        self.width, self.eps = width, eps
        self.weight = nn.Parameter(torch.ones(k, width))
        self.bias = nn.Parameter(torch.zeros(k, width))

    def apply_params(self, w: torch.Tensor, b: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        y = F.layer_norm(x, (self.width,), eps=self.eps)
        return torch.addcmul(b.unsqueeze(1), y, w.unsqueeze(1)).to(x.dtype)


class StackedMLP(nn.Module):
    """K copies of `agent.networks.mlp(inp, out, hidden, layers)`, parameters in its order."""

    def __init__(self, k: int, inp: int, out: int, hidden: int, layers: int):
        super().__init__()
        mods: list[nn.Module] = []
        width = inp
        for _ in range(layers):
            mods += [StackedLinear(k, width, hidden), StackedLayerNorm(k, hidden), nn.ReLU()]
            width = hidden
        mods.append(StackedLinear(k, width, out))
        self.net = nn.ModuleList(mods)
        self.k = k

    def apply_params(self, params: Sequence[torch.Tensor], x: torch.Tensor) -> torch.Tensor:
        it = iter(params)
        for m in self.net:
            if isinstance(m, (StackedLinear, StackedLayerNorm)):
                x = m.apply_params(next(it), next(it), x)
            else:
                x = F.relu(x, inplace=True)
        return x

    @torch.no_grad()
    def load_member(self, k: int, net: nn.Module) -> None:
        """Copy an ordinary net (Actor, Critic or their `mlp`) into slice k."""
        for stacked, p in zip(self.parameters(), net.parameters(), strict=True):
            stacked[k].copy_(p)

    @torch.no_grad()
    def store_member(self, k: int, net: nn.Module) -> None:
        """Copy slice k into an ordinary net of the same shape."""
        for stacked, p in zip(self.parameters(), net.parameters(), strict=True):
            p.copy_(stacked[k])


class StackedActor(nn.Module):
    """K actors: pi_k(x_k) in [-1, 1]^act_dim for x (K, B, in)."""

    def __init__(self, k: int, in_dim: int, act_dim: int, hidden: int, layers: int):
        super().__init__()
        self.mlp = StackedMLP(k, in_dim, act_dim, hidden, layers)

    def apply_params(self, params: Sequence[torch.Tensor], x: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.mlp.apply_params(params, x))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.apply_params(list(self.parameters()), x)


class StackedCritic(nn.Module):
    """K critics: Q_k(x_k, a_k) for x (K, B, in), a (K, B, act_dim) -> (K, B)."""

    def __init__(self, k: int, in_dim: int, act_dim: int, hidden: int, layers: int):
        super().__init__()
        self.mlp = StackedMLP(k, in_dim + act_dim, 1, hidden, layers)

    def apply_params(self, params: Sequence[torch.Tensor], x: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return self.mlp.apply_params(params, torch.cat([x, a], dim=-1)).squeeze(-1)

    def forward(self, x: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return self.apply_params(list(self.parameters()), x, a)
