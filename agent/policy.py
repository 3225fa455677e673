"""`load_policy`: a trained agent that drives the unmodified gymnasium-robotics envs."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from agent import acting, runstate
from agent import checkpoint as ckpt
from agent.goals import GoalSpace, goal_space
from agent.networks import Actor, Critic
from agent.normalizer import Normalizer


class Policy:
    """Maps the env's *native* observation dict to actions in [-1, 1].

    `desired_goal` is in the env's own coarse space; the Protoge map of the training
    space is applied here, so callers never see the finer goal. Acting goes through
    `agent.acting` at the run's precision (`meta["amp"]`), exactly as training did.
    """

    def __init__(
        self,
        actor: Actor,
        critic: Critic | None,
        norm: acting.InputNorm,
        space: GoalSpace,
        meta: dict[str, Any],
    ):
        self.actor = actor.eval()
        self.critic = critic.eval() if critic is not None else None
        self.norm = norm
        self.space = space
        self.meta = meta
        self.amp = "bf16" if meta.get("amp") == "bf16" else "none"
        config = meta.get("config") if isinstance(meta.get("config"), dict) else {}
        gamma = config.get("gamma", 0.98)
        self.gamma = float(gamma) if isinstance(gamma, int | float) and 0.0 < gamma < 1.0 else 0.98

    @property
    def env(self) -> str:
        return self.space.env

    def protoge(self, coarse_goal: np.ndarray) -> np.ndarray:
        return self.space.protoge(coarse_goal)

    def _inputs(self, obs: np.ndarray, coarse_goal: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
        o = np.asarray(obs, dtype=np.float64)
        single = o.ndim == 1
        o2, g2 = np.atleast_2d(o), np.atleast_2d(self.space.protoge(coarse_goal))
        if o2.shape[1] != self.space.obs_dim:
            raise ValueError(f"observation: expected (N, {self.space.obs_dim}), got {o.shape}")
        return o2, g2, single

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        o, g, single = self._inputs(obs["observation"], obs["desired_goal"])
        a = acting.act(self.actor, self.norm, self.amp, o, g)
        return a[0] if single else a

    def value(self, observation: np.ndarray, coarse_goals: np.ndarray) -> np.ndarray:
        """The critic's V(s, protoge(g)) for one state and N coarse goals, in one pass: (N,).

        Clipped to the critic's target range [-1/(1-gamma), 0]: rewards are -1 a step
        until the goal holds, so a value v means about log(1 + v(1-gamma))/log(gamma)
        steps to go (`steps_to_go`).
        """
        if self.critic is None:
            raise ValueError("this checkpoint holds no critic, so it has no value map")
        goals = np.atleast_2d(np.asarray(coarse_goals, dtype=np.float64))
        o = np.broadcast_to(np.asarray(observation, dtype=np.float64), (goals.shape[0], self.space.obs_dim))
        o, g, _ = self._inputs(o, goals)
        v = acting.value(self.actor, self.critic, self.norm, self.amp, o, g)
        return np.clip(v, -1.0 / (1.0 - self.gamma), 0.0)

    def steps_to_go(self, value: np.ndarray) -> np.ndarray:
        """The number of -1 rewards whose discounted sum is `value` (inf at the bound)."""
        x = 1.0 + np.asarray(value, dtype=np.float64) * (1.0 - self.gamma)
        with np.errstate(divide="ignore"):
            return np.log(np.maximum(x, 0.0)) / np.log(self.gamma)


POLICY_TENSORS = tuple(f"{name}." for name in (*ckpt.POLICY_PARTS, *ckpt.NORMALIZERS))


def load_policy(path: str | Path) -> Policy:
    """Load a policy from a run directory or a checkpoint directory (safetensors + JSON)."""
    tensors, meta, directory = runstate.read_policy(Path(path))
    where = str(directory / ckpt.META)
    env, space_name = _field(meta, "env", str, where), _field(meta, "goal_space", str, where)
    try:
        space = goal_space(env, space_name)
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
    stray = sorted(k for k in tensors if not k.startswith(POLICY_TENSORS))
    if stray:  # not a policy checkpoint, or one written by something else: say so, not guess
        raise ckpt.CheckpointError(f"{where}: {ckpt.WEIGHTS} holds {stray[0]}, which a policy does not use")
    _check_shapes(Actor, "actor", tensors, obs_dim + goal_dim, act_dim, hidden, layers, where)
    actor = Actor(obs_dim + goal_dim, act_dim, hidden, layers)
    ckpt.load_module("actor", actor, tensors, str(directory))
    critic = None
    if any(k.startswith("critic.") for k in tensors):
        _check_shapes(Critic, "critic", tensors, obs_dim + goal_dim, act_dim, hidden, layers, where)
        critic = Critic(obs_dim + goal_dim, act_dim, hidden, layers)
        ckpt.load_module("critic", critic, tensors, str(directory))
    obs_norm, goal_norm = Normalizer(obs_dim, clip), Normalizer(goal_dim, clip)
    ckpt.load_normalizer("obs_norm", obs_norm, tensors, str(directory))
    ckpt.load_normalizer("goal_norm", goal_norm, tensors, str(directory))
    norm = acting.InputNorm(obs_norm, goal_norm, clip, torch.device("cpu"))
    return Policy(actor, critic, norm, space, meta)


def _check_shapes(
    net: type, prefix: str, tensors: dict, in_dim: int, act_dim: int, hidden: int, layers: int, where: str
) -> None:
    """The `prefix.*` tensors must be the ones meta.json's sizes imply, checked before any network
    is built: a meta.json claiming hidden=8192 beside small weights must not allocate that net.

    The expected shapes come from the net built on the meta device (no memory), so they
    follow agent/networks.py.
    """
    with torch.device("meta"):
        shapes = net(in_dim, act_dim, hidden, layers).state_dict()
    expected = {f"{prefix}.{k}": tuple(v.shape) for k, v in shapes.items()}
    got = {k: tuple(v.shape) for k, v in tensors.items() if k.startswith(prefix + ".")}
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
