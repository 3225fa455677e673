"""`load_policy`: a trained agent that drives the unmodified gymnasium-robotics envs."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from agent import checkpoint as ckpt
from agent.goals import GoalSpace, goal_space
from agent.networks import Actor
from agent.normalizer import Normalizer


class Policy:
    """Maps the env's *native* observation dict to actions in [-1, 1].

    `desired_goal` is in the env's own coarse space; the Protoge map of the training
    space is applied here, so callers never see the finer goal.
    """

    def __init__(
        self,
        actor: Actor,
        obs_norm: Normalizer,
        goal_norm: Normalizer,
        space: GoalSpace,
        meta: dict[str, Any],
    ):
        self.actor = actor.eval()
        self.obs_norm = obs_norm
        self.goal_norm = goal_norm
        self.space = space
        self.meta = meta

    @property
    def env(self) -> str:
        return self.space.env

    def protoge(self, coarse_goal: np.ndarray) -> np.ndarray:
        return self.space.protoge(coarse_goal)

    @torch.no_grad()
    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        o = np.asarray(obs["observation"], dtype=np.float64)
        single = o.ndim == 1
        goal = self.space.protoge(obs["desired_goal"])
        o2, g2 = np.atleast_2d(o), np.atleast_2d(goal)
        if o2.shape[1] != self.space.obs_dim:
            raise ValueError(f"observation: expected (N, {self.space.obs_dim}), got {o.shape}")
        x = np.concatenate([self.obs_norm.normalize(o2), self.goal_norm.normalize(g2)], axis=1)
        a = self.actor(torch.as_tensor(x, dtype=torch.float32)).numpy()
        return a[0] if single else a


def load_policy(path: str | Path) -> Policy:
    """Load a policy from a run directory or a checkpoint directory (safetensors + JSON)."""
    directory = ckpt.resolve_checkpoint(Path(path))
    tensors, meta = ckpt.read_tensor_dir(directory)
    where = str(directory / ckpt.META)
    try:
        space = goal_space(_field(meta, "env", str, where), _field(meta, "goal_space", str, where))
    except ValueError as e:
        raise ckpt.CheckpointError(f"{where}: {e}") from None
    hidden = _number(meta, "hidden", int, 1, 8192, where)
    layers = _number(meta, "layers", int, 1, 16, where)
    obs_dim = _number(meta, "obs_dim", int, 1, 1000, where)
    goal_dim = _number(meta, "goal_dim", int, 1, 1000, where)
    act_dim = _number(meta, "act_dim", int, 1, 64, where)
    clip = _number(meta, "clip_obs", float, 1e-3, 1e6, where) if "clip_obs" in meta else 5.0
    if (obs_dim, goal_dim) != (space.obs_dim, space.dim):
        raise ckpt.CheckpointError(
            f"{where}: dimensions ({obs_dim}, {goal_dim}) do not fit {space.env}/{space.name}"
        )
    _check_actor_shapes(tensors, obs_dim + goal_dim, act_dim, hidden, layers, where)
    actor = Actor(obs_dim + goal_dim, act_dim, hidden, layers)
    ckpt.load_module("actor", actor, tensors, str(directory))
    obs_norm, goal_norm = Normalizer(obs_dim, clip), Normalizer(goal_dim, clip)
    ckpt.load_normalizer("obs_norm", obs_norm, tensors, str(directory))
    ckpt.load_normalizer("goal_norm", goal_norm, tensors, str(directory))
    return Policy(actor, obs_norm, goal_norm, space, meta)


def _check_actor_shapes(
    tensors: dict[str, np.ndarray], in_dim: int, act_dim: int, hidden: int, layers: int, where: str
) -> None:
    """The `actor.*` tensors must be the ones meta.json's sizes imply, checked before any network
    is built: a meta.json claiming hidden=8192 beside small weights must not allocate that net.

    The expected shapes come from an Actor on the meta device (no memory), so they follow
    agent/networks.py.
    """
    with torch.device("meta"):
        shapes = Actor(in_dim, act_dim, hidden, layers).state_dict()
    expected = {f"actor.{k}": tuple(v.shape) for k, v in shapes.items()}
    got = {k: tuple(v.shape) for k, v in tensors.items() if k.startswith("actor.")}
    sizes = f"hidden={hidden}, layers={layers}, obs_dim+goal_dim={in_dim}, act_dim={act_dim}"
    missing, unexpected = sorted(set(expected) - set(got)), sorted(set(got) - set(expected))
    if missing or unexpected:
        what = f"lacks {missing[0]}" if missing else f"holds {unexpected[0]}, which they do not use"
        raise ckpt.CheckpointError(f"{where}: {sizes} do not fit {ckpt.WEIGHTS}: it {what}")
    for name, shape in expected.items():
        if got[name] != shape:
            raise ckpt.CheckpointError(
                f"{where}: {sizes} need {name} of shape {shape}, {ckpt.WEIGHTS} holds {got[name]}"
            )


def _field(meta: dict, name: str, kind: type, where: str):
    value = meta.get(name)
    if not isinstance(value, kind) or isinstance(value, bool):
        raise ckpt.CheckpointError(f"{where}: field {name!r} must be a {kind.__name__}, got {value!r}")
    return value


def _number(meta: dict, name: str, kind: type, lo: float, hi: float, where: str):
    value = meta.get(name)
    ok_types = (int,) if kind is int else (int, float)
    if not isinstance(value, ok_types) or isinstance(value, bool) or not lo <= value <= hi:
        raise ckpt.CheckpointError(
            f"{where}: field {name!r} must be a {kind.__name__} in [{lo}, {hi}], got {value!r}"
        )
    return kind(value)
