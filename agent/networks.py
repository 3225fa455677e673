"""Actor and critic: MLPs with LayerNorm before each activation (the paper's nets)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn


def mlp(inp: int, out: int, hidden: int, layers: int) -> nn.Sequential:
    mods: list[nn.Module] = []
    width = inp
    for _ in range(layers):
        mods += [nn.Linear(width, hidden), nn.LayerNorm(hidden), nn.ReLU()]
        width = hidden
    mods.append(nn.Linear(width, out))
    return nn.Sequential(*mods)


def mlp_apply(net: nn.Sequential, params: Sequence[torch.Tensor], x: torch.Tensor) -> torch.Tensor:
    """`net(x)` for a net built by `mlp`, computed with `params` in place of its own.

    `params` follow `net.parameters()` order. The learner passes bf16 copies of the
    Linear weights, cast once per optimizer step instead of on every forward pass.
    ReLU runs in place: LayerNorm's backward needs its input, not its output.
    """
    it = iter(params)
    for m in net:
        if isinstance(m, nn.Linear):
            x = F.linear(x, next(it), next(it))
        elif isinstance(m, nn.LayerNorm):
            x = F.layer_norm(x, m.normalized_shape, next(it), next(it), m.eps)
        else:
            x = F.relu(x, inplace=True)
    return x


class Actor(nn.Module):
    """pi(o, g) -> action in [-1, 1]^act_dim. Inputs arrive already normalized."""

    def __init__(self, in_dim: int, act_dim: int, hidden: int = 512, layers: int = 3):
        super().__init__()
        self.net = mlp(in_dim, act_dim, hidden, layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(x))

    def apply_params(self, params: Sequence[torch.Tensor], x: torch.Tensor) -> torch.Tensor:
        return torch.tanh(mlp_apply(self.net, params, x))


class Critic(nn.Module):
    """Q(o, g, a). Inputs arrive already normalized; actions are in [-1, 1]."""

    def __init__(self, in_dim: int, act_dim: int, hidden: int = 512, layers: int = 3):
        super().__init__()
        self.net = mlp(in_dim + act_dim, 1, hidden, layers)

    def forward(self, x: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([x, a], dim=-1)).squeeze(-1)

    def apply_params(self, params: Sequence[torch.Tensor], x: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return mlp_apply(self.net, params, torch.cat([x, a], dim=-1)).squeeze(-1)
