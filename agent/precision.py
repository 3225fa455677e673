"""Working copies of a net's parameters in the compute dtype: bf16 without autocast.

Autocast re-casts every Linear weight to bf16 on every forward pass and every weight
gradient back to fp32 one tensor at a time: about 110 small casts per DDPG update at
the paper's size. Here the fp32 parameters stay the optimizer's masters; the Linear
weights get one bf16 copy, re-cast with a single foreach copy after each optimizer
step (target nets: after each polyak step), and the gradients go back to the masters
with a single foreach copy. The maths is autocast's: the same bf16 matmuls, LayerNorm
on bf16 inputs with fp32 affine parameters, losses in fp32.
"""

from __future__ import annotations

import torch
from torch import nn

#: What a run in bf16 on a device without bf16 units is told (`protoge train`, sweeps).
EMULATED = (
    "this device has no bf16 units (AMX, AVX512-BF16; on a GPU, compute capability 8), so it "
    "emulates bf16: the update runs ~37x slower than in fp32 (bench/learner.py on an AVX2 CPU)"
)


def native_bf16(device: str = "cpu") -> bool:
    """Whether `device` multiplies bf16 in hardware, so that bf16 pays: on a CPU, AMX tiles or
    AVX512-BF16; on a GPU, compute capability 8 (Ampere) or later.

    Why ask: where the CPU has neither (AVX2 only, e.g. an AMD EPYC Zen 3), oneDNN emulates
    bf16 and a learner update runs 37x slower than in fp32 (`bench/learner.py`, 2026-12-18:
    0.34 against 12.7 gradient steps/s at the paper's size), where on an AMX CPU it was 2.6x
    faster. The `cpu` preset takes bf16 only where this holds.
    """
    if device.startswith("cuda"):
        if not torch.cuda.is_available():
            return False
        index = int(device.partition(":")[2] or torch.cuda.current_device())
        return torch.cuda.get_device_capability(index)[0] >= 8  # torch's own check counts emulation
    probes = ("_is_amx_tile_supported", "_is_avx512_bf16_supported")  # torch.cpu's own checks
    return any(getattr(torch.cpu, name, lambda: False)() for name in probes)


def check_device(device: str) -> None:
    """ValueError unless torch can compute on `device` in this process: a sweep asks this of
    every run before it starts one, so a spec naming a GPU fails at once, not run by run."""
    if not device.startswith("cuda"):
        return
    if not torch.cuda.is_available():
        raise ValueError(f"device {device!r}: torch.cuda.is_available() is False (a CPU build of torch?)")
    index = int(device.partition(":")[2] or 0)
    if index >= torch.cuda.device_count():
        raise ValueError(f"device {device!r}: this machine has {torch.cuda.device_count()} CUDA device(s)")


class WorkingParams:
    """The tensors `net` computes with during learning, in `net.parameters()` order.

    Cast: nn.Linear's parameters, and those of any module that sets `cast_to_compute`
    (agent.stacked's batched Linear layers).
    """

    def __init__(self, net: nn.Module, dtype: torch.dtype):
        self.masters = list(net.parameters())
        cast = {
            id(p)
            for m in net.modules()
            if isinstance(m, nn.Linear) or getattr(m, "cast_to_compute", False)
            for p in m.parameters(recurse=False)
        }
        self.params = [
            p.detach().to(dtype).requires_grad_(p.requires_grad) if id(p) in cast and p.dtype != dtype else p
            for p in self.masters
        ]
        self._copies = [(w, m) for w, m in zip(self.params, self.masters, strict=True) if w is not m]
        self._versions = self._master_versions()
        self._grads: list[torch.Tensor] | None = None
        self._frozen: list[torch.Tensor] | None = None

    def _master_versions(self) -> list[int]:
        return [m._version for _, m in self._copies]

    def get(self) -> list[torch.Tensor]:
        """The working tensors, re-cast first if a master was changed in place since.

        In-place edits (a checkpoint load, a polyak step) bump a tensor's version
        counter; the fused Adam kernel does not, which is why `step` refreshes itself.
        """
        if self._copies and self._master_versions() != self._versions:
            self.refresh()
        return self.params

    @torch.no_grad()
    def refresh(self) -> None:
        if self._copies:
            torch._foreach_copy_([w for w, _ in self._copies], [m for _, m in self._copies])
            self._versions = self._master_versions()

    @torch.no_grad()
    def frozen(self) -> list[torch.Tensor]:
        """A copy of the working tensors now, which no later step changes: what a thread
        computes with while another steps these parameters (they change in place)."""
        current = self.get()
        if self._frozen is None:
            self._frozen = [p.detach().clone() for p in current]
        else:
            torch._foreach_copy_(self._frozen, current)
        return self._frozen

    def step(self, loss: torch.Tensor, opt: torch.optim.Optimizer) -> None:
        """Gradients of `loss` into the masters' `.grad`, one `opt` step, fresh copies.

        `autograd.grad` computes only the paths that reach these parameters, so a loss
        that flows through another net (the actor's, through the critic) costs no
        weight gradients there, and no `.grad` needs zeroing: it is overwritten.
        """
        grads = torch.autograd.grad(loss, self.params)
        if self._grads is None:
            self._grads = [torch.empty_like(m) for m in self.masters]
            for m, g in zip(self.masters, self._grads, strict=True):
                m.grad = g
        torch._foreach_copy_(self._grads, list(grads))
        opt.step()
        self.refresh()
