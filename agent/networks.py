"""Actor and critic: MLPs with LayerNorm before each activation (the paper's nets)."""

from __future__ import annotations

import torch
from torch import nn


def mlp(inp: int, out: int, hidden: int, layers: int) -> nn.Sequential:
    mods: list[nn.Module] = []
    width = inp
    for _ in range(layers):
        mods += [nn.Linear(width, hidden), nn.LayerNorm(hidden), nn.ReLU()]
        width = hidden
    mods.append(nn.Linear(width, out))
    return nn.Sequential(*mods)


class Actor(nn.Module):
    """pi(o, g) -> action in [-1, 1]^act_dim. Inputs arrive already normalized."""

    def __init__(self, in_dim: int, act_dim: int, hidden: int = 512, layers: int = 3):
        super().__init__()
        self.net = mlp(in_dim, act_dim, hidden, layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(x))


class Critic(nn.Module):
    """Q(o, g, a). Inputs arrive already normalized; actions are in [-1, 1]."""

    def __init__(self, in_dim: int, act_dim: int, hidden: int = 512, layers: int = 3):
        super().__init__()
        self.net = mlp(in_dim + act_dim, 1, hidden, layers)

    def forward(self, x: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([x, a], dim=-1)).squeeze(-1)
