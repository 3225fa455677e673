"""DDPG for K runs at once: agent.ddpg's update over stacked networks (agent.stacked).

Each member is an ordinary DDPG (its own normalizers; its caller keeps its buffer and
RNG); only the networks, targets and optimizer state are stacked, and `push_members` /
`member_optimizer_arrays` give each member's state back in a single run's layout.
Every member must share the network shape and learning hyper-parameters
(`SHARED_FIELDS`): the fused Adam takes one learning rate per tensor, the batched
matmuls one shape. Runs of different seeds, relabel strategies, and goal spaces or
envs of equal obs and goal dims can share a pack.

Why the trainer does not pack runs: on this 2-core CPU a pack of 4 is slower than the
same 4 learners one after another (bench/pack.py, docs/RESULTS.md "Packed runs"): the
update is bound by per-element work that stacking does not shrink, and the
per-member LayerNorm affine cannot use the fused kernel. On a GPU, where an update of
this size is bound by kernel launches, stacking is the usual win; that is not measured.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from agent.config import TrainConfig
from agent.ddpg import (
    DDPG,
    build_nets,
    learn,
    load_optimizer_arrays,
    optimizer_arrays,
    polyak_update,
    setup_learning,
)
from agent.normalizer import Normalizer
from agent.relabel import Batch
from agent.stacked import StackedActor, StackedCritic

#: Config fields every member of a pack must share (the rest: seed, goal, relabel, env,
#: eval and episode counts may differ, as long as obs and goal dims agree).
SHARED_FIELDS = (
    "n_envs",
    "hidden",
    "layers",
    "batch_size",
    "transitions_per_update",
    "target_every",
    "polyak",
    "lr_actor",
    "lr_critic",
    "action_l2",
    "gamma",
    "clip_obs",
    "amp",
    "device",
    "warmup_transitions",
    "threads",
)


class PackedDDPG:
    """K DDPG learners as one; `members[k]` starts as the run's own single-run networks."""

    def __init__(self, members: Sequence[DDPG]):
        if not members:
            raise ValueError("a pack needs at least one member")
        cfg = members[0].cfg
        for m in members[1:]:
            for f in SHARED_FIELDS:
                if getattr(m.cfg, f) != getattr(cfg, f):
                    raise ValueError(f"pack members differ in {f}: {getattr(m.cfg, f)} vs {getattr(cfg, f)}")
        if len({m.actor.net[0].in_features for m in members}) != 1:
            raise ValueError("pack members need equal obs + goal dims (one stacked input layer)")
        if len({m.updates for m in members}) != 1:
            raise ValueError("pack members must start from the same update count (Adam's step is shared)")
        self.cfg, self.k = cfg, len(members)
        self.members = list(members)
        self.device = members[0].device
        in_dim = members[0].actor.net[0].in_features
        act_dim = members[0].actor.net[-1].out_features
        self.actor = StackedActor(self.k, in_dim, act_dim, cfg.hidden, cfg.layers).to(self.device)
        self.critic = StackedCritic(self.k, in_dim, act_dim, cfg.hidden, cfg.layers).to(self.device)
        self.actor_target = StackedActor(self.k, in_dim, act_dim, cfg.hidden, cfg.layers).to(self.device)
        self.critic_target = StackedCritic(self.k, in_dim, act_dim, cfg.hidden, cfg.layers).to(self.device)
        for stacked in (self.actor_target, self.critic_target):
            stacked.requires_grad_(False)
        self.pull_members()
        setup_learning(self)
        self.updates = members[0].updates
        self._norm_key: tuple | None = None

    # -- members <-> stacked ------------------------------------------------------
    modules = DDPG.modules  # the same four nets by the same names (it reads only attributes)

    def pull_members(self) -> None:
        """Stacked networks <- each member's own (at the start, and after a member loads state)."""
        for k, m in enumerate(self.members):
            for name, stacked in self.modules().items():
                stacked.mlp.load_member(k, getattr(m, name).net)
        self._norm_key = None  # a member may have loaded new statistics of the same count

    def push_members(self) -> None:
        """Each member's own networks <- its slice (before a member evaluates or saves)."""
        for k, m in enumerate(self.members):
            for name, stacked in self.modules().items():
                stacked.mlp.store_member(k, getattr(m, name).net)
            m.updates = self.updates

    def member_optimizer_arrays(self, k: int) -> dict[str, np.ndarray]:
        """Member k's Adam state in a single run's layout (`agent.ddpg.optimizer_arrays`)."""
        out = {}
        for prefix, opt in (("actor_opt", self.actor_opt), ("critic_opt", self.critic_opt)):
            for name, arr in optimizer_arrays(prefix, opt).items():
                out[name] = arr if name.endswith(".step") else arr[k]
        return out

    def load_member_optimizer_arrays(self, k: int, state: dict[str, np.ndarray]) -> None:
        """Slice k of the stacked Adam state <- a single run's resume arrays.

        The step count is one number per tensor, so members resume from equal update
        counts (a pack starts and stops together).
        """
        for prefix, opt in (("actor_opt", self.actor_opt), ("critic_opt", self.critic_opt)):
            params = list(opt.param_groups[0]["params"])
            if not opt.state:
                # Materialize the stacked state from this member, then overwrite slice by slice.
                load_optimizer_arrays(
                    prefix,
                    opt,
                    {
                        key: (v if key.endswith(".step") else np.broadcast_to(v, (self.k, *v.shape)).copy())
                        for key, v in state.items()
                        if key.startswith(prefix + ".")
                    },
                )
            for i, p in enumerate(params):
                st = opt.state[p]
                for key in ("exp_avg", "exp_avg_sq"):
                    st[key][k].copy_(torch.from_numpy(np.array(state[f"{prefix}.{i}.{key}"])))
                st["step"].copy_(torch.from_numpy(np.array(state[f"{prefix}.{i}.step"])))

    # -- inputs ---------------------------------------------------------------------
    def _norm_tensors(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(K, 1, in) mean and 1/std over [obs, goal], rebuilt when a member's statistics move."""
        key = tuple(m.obs_norm.count + m.goal_norm.count for m in self.members)
        if self._norm_key != key:
            pairs = [m.input_norm.tensors() for m in self.members]
            self._mean = torch.stack([p[0] for p in pairs]).unsqueeze(1)
            self._inv = torch.stack([p[1] for p in pairs]).unsqueeze(1)
            self._norm_key = key
        return self._mean, self._inv

    def inputs(self, obs: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        mean, inv = self._norm_tensors()
        clip = self.cfg.clip_obs
        return ((torch.cat([obs, goal], dim=-1) - mean) * inv).clamp_(-clip, clip)

    # -- learning -----------------------------------------------------------------
    def to_tensors(self, batches: Sequence[Batch]) -> tuple[torch.Tensor, ...]:
        flat = np.stack(
            [np.concatenate([b.obs, b.goal, b.act, b.reward[:, None], b.next_obs], axis=1) for b in batches]
        ).astype(np.float32, copy=False)
        t = torch.from_numpy(flat).to(self.device, non_blocking=True)
        b0 = batches[0]
        o, g, a = b0.obs.shape[1], b0.goal.shape[1], b0.act.shape[1]
        return torch.split(t, [o, g, a, 1, o], dim=2)

    def update(self, batches: Sequence[Batch]) -> dict[str, torch.Tensor]:
        """One gradient step of every member on its own batch; metrics are (K,) tensors."""
        return learn(self, *self.to_tensors(batches))

    def polyak_update(self) -> None:
        polyak_update(self)


def fresh_member(cfg: TrainConfig, obs_dim: int, goal_dim: int, act_dim: int) -> DDPG:
    """A member's own single-run learner, its initial weights seeded as a single run's are."""
    torch.manual_seed(cfg.seed)
    actor, critic = build_nets(cfg, obs_dim, goal_dim, act_dim)
    return DDPG(actor, critic, Normalizer(obs_dim, cfg.clip_obs), Normalizer(goal_dim, cfg.clip_obs), cfg)
