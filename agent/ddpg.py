"""DDPG for goal-conditioned actor and critic, with the paper's target clipping.

The update reads top to bottom: target, critic loss, actor loss, polyak step. It
returns detached tensors so that the hot loop never waits on a host sync; the caller
turns them into floats when it logs.
"""

from __future__ import annotations

import contextlib
import copy
from collections.abc import Iterator
from concurrent import futures
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np
import torch
from torch import nn

from agent import acting
from agent import checkpoint as ckpt
from agent.config import TrainConfig
from agent.networks import Actor, Critic
from agent.normalizer import Normalizer
from agent.precision import WorkingParams, check_device
from agent.relabel import Batch


def build_nets(cfg: TrainConfig, obs_dim: int, goal_dim: int, act_dim: int) -> tuple[Actor, Critic]:
    return (
        Actor(obs_dim + goal_dim, act_dim, cfg.hidden, cfg.layers),
        Critic(obs_dim + goal_dim, act_dim, cfg.hidden, cfg.layers),
    )


class DDPG:
    def __init__(
        self,
        actor: Actor,
        critic: Critic,
        obs_norm: Normalizer,
        goal_norm: Normalizer,
        cfg: TrainConfig,
    ):
        self.cfg = cfg
        self.device = torch.device(cfg.device)
        check_device(cfg.device)
        self.actor = actor.to(self.device)
        self.critic = critic.to(self.device)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.obs_norm = obs_norm
        self.goal_norm = goal_norm
        setup_learning(self)
        self.updates = 0
        self._pipeline: Pipeline | None = None
        self.input_norm = acting.InputNorm(obs_norm, goal_norm, cfg.clip_obs, self.device)

    # -- inputs and acting (agent.acting: the one path every caller acts through) --
    def inputs(self, obs: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        return self.input_norm(obs, goal)

    def prepare(self) -> None:
        """Build the input-normalization tensors now, before two threads read them."""
        self.input_norm.tensors()

    def act(self, obs: np.ndarray, goal: np.ndarray, actor: nn.Module | None = None) -> np.ndarray:
        """Deterministic actions (N, act_dim) of `actor` (default: the learning one)."""
        return acting.act(actor or self.actor, self.input_norm, self.cfg.amp, obs, goal)

    # -- learning -----------------------------------------------------------
    def to_tensors(self, batch: Batch) -> tuple[torch.Tensor, ...]:
        # One host array, one copy into torch, then views: fewer small allocations.
        flat = np.concatenate(
            [batch.obs, batch.goal, batch.act, batch.reward[:, None], batch.next_obs], axis=1
        ).astype(np.float32, copy=False)
        t = torch.from_numpy(flat).to(self.device, non_blocking=True)
        o, g, a = batch.obs.shape[1], batch.goal.shape[1], batch.act.shape[1]
        return torch.split(t, [o, g, a, 1, o], dim=1)

    def update(self, batch: Batch) -> dict[str, torch.Tensor]:
        """One update; inside `pipelined()` its actor step may still be running on return."""
        return learn(self, *self.to_tensors(batch), pipeline=self._pipeline)

    @contextlib.contextmanager
    def pipelined(self) -> Iterator[None]:
        """Updates in this block hand their actor steps to the actor thread when
        `cfg.actor_thread` is set; on exit every one of them has finished."""
        if not self.cfg.actor_thread or self._pipeline is not None:
            yield
            return
        self._pipeline = Pipeline()
        try:
            yield
        finally:
            pipeline, self._pipeline = self._pipeline, None
            pipeline.close()

    def polyak_update(self) -> None:
        polyak_update(self)

    # -- state --------------------------------------------------------------
    def modules(self) -> dict[str, nn.Module]:
        return {
            "actor": self.actor,
            "critic": self.critic,
            "actor_target": self.actor_target,
            "critic_target": self.critic_target,
        }

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"actor_opt": self.actor_opt, "critic_opt": self.critic_opt}

    # -- state (agent.runstate puts it into checkpoint/ and resume/) -------------
    def policy_state(self) -> dict[str, np.ndarray]:
        """What acting and valuing need: actor, critic and input normalizers (`checkpoint/`)."""
        out: dict[str, np.ndarray] = {}
        for name in ckpt.POLICY_PARTS:
            out.update(ckpt.module_arrays(name, getattr(self, name)))
        for name in ckpt.NORMALIZERS:
            out.update(ckpt.normalizer_arrays(name, getattr(self, name)))
        return out

    def state(self) -> dict[str, np.ndarray]:
        """Everything the learner needs to go on bit for bit (`resume/`): policy, targets, Adam."""
        out = self.policy_state()
        for name in ("actor_target", "critic_target"):
            out.update(ckpt.module_arrays(name, getattr(self, name)))
        for name, opt in self.optimizers().items():
            out.update(optimizer_arrays(name, opt))
        return out

    def load_policy_state(self, state: dict[str, np.ndarray], source: str) -> None:
        """Load a policy (transfer, `--init`); the targets start as copies of it."""
        for name in ckpt.POLICY_PARTS:
            ckpt.load_module(name, getattr(self, name), state, source)
        for name in ckpt.NORMALIZERS:
            ckpt.load_normalizer(name, getattr(self, name), state, source)
        self.actor_target.load_state_dict(self.actor.state_dict())
        self.critic_target.load_state_dict(self.critic.state_dict())

    def load_state(self, state: dict[str, np.ndarray], source: str, updates: int) -> None:
        """Inverse of `state` (names and shapes checked); the working copies follow in place."""
        for name in (*ckpt.POLICY_PARTS, "actor_target", "critic_target"):
            ckpt.load_module(name, getattr(self, name), state, source)
        for name in ckpt.NORMALIZERS:
            ckpt.load_normalizer(name, getattr(self, name), state, source)
        for name, opt in self.optimizers().items():
            load_optimizer_arrays(name, opt, state)
        self.updates = updates


def setup_learning(learner) -> None:
    """Optimizers, target bound and bf16 working copies for `learner`'s networks (DDPG or a pack)."""
    cfg = learner.cfg
    fused = learner.device.type in ("cpu", "cuda")
    learner.actor_opt = torch.optim.Adam(learner.actor.parameters(), lr=cfg.lr_actor, fused=fused)
    learner.critic_opt = torch.optim.Adam(learner.critic.parameters(), lr=cfg.lr_critic, fused=fused)
    learner.q_min = -1.0 / (1.0 - cfg.gamma)
    learner.compute_dtype = torch.bfloat16 if cfg.amp == "bf16" else torch.float32
    learner.working = {
        name: WorkingParams(net, learner.compute_dtype) for name, net in learner.modules().items()
    }


def learn(
    learner, obs, goal, act, reward, next_obs, pipeline: Pipeline | None = None
) -> dict[str, torch.Tensor]:
    """One DDPG step: target, critic loss, actor loss, polyak every `target_every` steps.

    `learner` is a DDPG with (B, dim) tensors or an agent.packed_ddpg.PackedDDPG with
    (K, B, dim): every mean runs over the batch axis, and a pack's K losses are summed
    before the gradient, which gives each member exactly its own.

    With a `pipeline` the actor's step is handed to its thread and runs beside the next
    update's critic step (see `Pipeline`); its loss tensor is filled in when it is done.
    """
    reward = reward.squeeze(-1)
    dt, w = learner.compute_dtype, learner.working
    x = learner.inputs(obs, goal).to(dt)
    x_next = learner.inputs(next_obs, goal).to(dt)
    critic_loss, q = _critic_step(learner, x, x_next, act.to(dt), reward)
    if pipeline is None:
        # The actor's loss flows through the freshly stepped critic.
        actor_loss = _actor_step(learner, x, w["critic"].get())
    else:
        actor_loss = pipeline.hand_over(learner, x)
    learner.updates += 1
    if learner.updates % learner.cfg.target_every == 0:
        if pipeline is not None:
            pipeline.drain()  # the polyak step reads the online actor
        learner.polyak_update()
    return {"critic_loss": critic_loss, "actor_loss": actor_loss, "q": q}


def _critic_step(learner, x, x_next, act, reward) -> tuple[torch.Tensor, torch.Tensor]:
    """Reads the target nets and the critic, writes the critic: never the online actor."""
    w, cfg = learner.working, learner.cfg
    with torch.no_grad():
        a_next = learner.actor_target.apply_params(w["actor_target"].get(), x_next)
        next_q = learner.critic_target.apply_params(w["critic_target"].get(), x_next, a_next).float()
        target = (reward + cfg.gamma * next_q).clamp(learner.q_min, 0.0)
    q = learner.critic.apply_params(w["critic"].get(), x, act).float()
    critic_loss = (q - target).pow(2).mean(dim=-1)
    w["critic"].step(critic_loss.sum(), learner.critic_opt)
    return critic_loss.detach(), q.detach().mean(dim=-1)


def _actor_step(learner, x, critic_params: list[torch.Tensor]) -> torch.Tensor:
    """The actor's step through `critic_params`; its gradient is taken with respect to the
    actor's parameters only."""
    w, cfg = learner.working, learner.cfg
    pi = learner.actor.apply_params(w["actor"].get(), x)
    q_pi = learner.critic.apply_params(critic_params, x, pi).float()
    actor_loss = -q_pi.mean(dim=-1) + cfg.action_l2 * pi.float().pow(2).mean(dim=(-2, -1))
    w["actor"].step(actor_loss.sum(), learner.actor_opt)
    return actor_loss.detach()


class Pipeline:
    """A burst of updates whose actor steps run on a second thread (`cfg.actor_thread`).

    Update t's critic step needs only the critic and the target nets, never the online
    actor, so it can run while update t-1's actor step is still going, provided that
    step reads a copy of the critic as critic step t-1 left it. Each update therefore
    waits for the previous actor step, copies the critic, and hands its own actor step
    over. The two threads then touch disjoint tensors and each op runs on one thread as
    before: the arithmetic is the sequential update's bit for bit, whatever the
    scheduling. Anything that reads the actor (acting, polyak, checkpoints) comes after
    `drain` (polyak) or `close` (the `pipelined` block's exit).
    """

    def __init__(self) -> None:
        self._pending: Future | None = None

    def hand_over(self, learner, x: torch.Tensor) -> torch.Tensor:
        self.drain()  # the last actor step read the critic copy overwritten next
        critic = learner.working["critic"].frozen()
        loss = torch.empty((), device=learner.device)  # a DDPG's actor loss (packs do not pipeline)
        threads = torch.get_num_threads()  # this thread's, now: the step must run as it would here

        def step() -> None:
            torch.set_num_threads(threads)
            loss.copy_(_actor_step(learner, x, critic))

        self._pending = _ACTOR_THREAD.submit(step)
        return loss

    def drain(self) -> None:
        """Wait for the actor step in flight (and raise its error, if it failed). A signal
        that interrupts the wait leaves it pending: `close` still waits for it."""
        if self._pending is not None:
            try:
                self._pending.result()
            finally:
                if self._pending.done():
                    self._pending = None

    def close(self) -> None:
        """`drain`, waiting out the step in flight even when a signal (the CLI's SIGTERM,
        Ctrl-C) interrupts the wait: after this no thread writes the actor."""
        interrupted: BaseException | None = None
        while self._pending is not None and not self._pending.done():
            try:
                futures.wait([self._pending])
            except BaseException as e:  # re-raised once the step is done
                interrupted = e
        try:
            self.drain()
        finally:
            if interrupted is not None:
                raise interrupted


#: The actor steps' thread, one per process: learners in several threads queue on it, and
#: each joins only its own steps.
_ACTOR_THREAD = ThreadPoolExecutor(1, "actor")


@torch.no_grad()
def polyak_update(learner) -> None:
    """target <- (1 - polyak) target + polyak online, one foreach lerp per net (elementwise)."""
    for online, target in ((learner.actor, learner.actor_target), (learner.critic, learner.critic_target)):
        torch._foreach_lerp_(list(target.parameters()), list(online.parameters()), learner.cfg.polyak)


def optimizer_arrays(prefix: str, opt: torch.optim.Optimizer) -> dict[str, np.ndarray]:
    out = {}
    for i, st in opt.state_dict()["state"].items():
        for k, v in st.items():
            out[f"{prefix}.{i}.{k}"] = v.detach().float().cpu().numpy().reshape(v.shape)
    return out


def load_optimizer_arrays(prefix: str, opt: torch.optim.Optimizer, state: dict[str, np.ndarray]) -> None:
    sd = opt.state_dict()
    new_state: dict[int, dict[str, torch.Tensor]] = {}
    for key, arr in state.items():
        if not key.startswith(prefix + "."):
            continue
        _, i, k = key.split(".", 2)
        new_state.setdefault(int(i), {})[k] = torch.from_numpy(np.array(arr))
    sd["state"] = new_state
    opt.load_state_dict(sd)
