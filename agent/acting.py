"""The one way a trained agent acts (and values a goal): training evaluation, `load_policy`,
`protoge eval` and the lab all call these, so a bf16 run's own evaluation curve and an
evaluation of its checkpoint compute the same actions.

Inputs are normalized in fp32 torch ((x - mean) / std, clipped); the actor and critic
then run under the run's precision: fp32, or bf16 autocast for `amp="bf16"` runs, as
the training loop's rollouts did.
"""

from __future__ import annotations

import contextlib

import numpy as np
import torch
from torch import nn

from agent.normalizer import Normalizer


class InputNorm:
    """[obs, goal] normalization as fp32 tensors, rebuilt only when the statistics changed."""

    def __init__(self, obs_norm: Normalizer, goal_norm: Normalizer, clip: float, device: torch.device):
        self.obs_norm, self.goal_norm = obs_norm, goal_norm
        self.clip = clip
        self.device = device
        self._cache: tuple[float, torch.Tensor, torch.Tensor] | None = None

    def tensors(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(mean, 1/std) over [obs, goal]."""
        key = float(self.obs_norm.count + self.goal_norm.count)
        if self._cache is None or self._cache[0] != key:
            mean = np.concatenate([self.obs_norm.mean, self.goal_norm.mean])
            std = np.concatenate([self.obs_norm.std, self.goal_norm.std])
            self._cache = (
                key,
                torch.as_tensor(mean, dtype=torch.float32, device=self.device),
                torch.as_tensor(1.0 / std, dtype=torch.float32, device=self.device),
            )
        return self._cache[1], self._cache[2]

    def __call__(self, obs: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        mean, inv = self.tensors()
        return ((torch.cat([obs, goal], dim=-1) - mean) * inv).clamp_(-self.clip, self.clip)

    def of_arrays(self, obs: np.ndarray, goal: np.ndarray) -> torch.Tensor:
        o = torch.from_numpy(np.ascontiguousarray(obs, dtype=np.float32)).to(self.device)
        g = torch.from_numpy(np.ascontiguousarray(goal, dtype=np.float32)).to(self.device)
        return self(o, g)


def precision(amp: str, device: torch.device) -> contextlib.AbstractContextManager:
    """The run's acting precision: bf16 autocast for `amp="bf16"`, else fp32."""
    if amp == "bf16":
        return torch.autocast(device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()


@torch.no_grad()
def act(actor: nn.Module, norm: InputNorm, amp: str, obs: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Deterministic actions (N, act_dim) for observations (N, obs_dim) and goals (N, goal_dim)."""
    with precision(amp, norm.device):
        a = actor(norm.of_arrays(obs, goal))
    return a.float().cpu().numpy()


@torch.no_grad()
def value(
    actor: nn.Module, critic: nn.Module, norm: InputNorm, amp: str, obs: np.ndarray, goal: np.ndarray
) -> np.ndarray:
    """V(s, g) = Q(s, pi(s, g), g) for N (obs, goal) pairs in one batched pass: (N,)."""
    with precision(amp, norm.device):
        x = norm.of_arrays(obs, goal)
        q = critic(x, actor(x))
    return q.float().cpu().numpy()
