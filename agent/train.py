"""The training loop: N lockstep envs, HER relabelling, DDPG, evaluation, checkpoints.

What the run directory holds and how it is written is agent.runstate's; checkpoints
and resume state are written together at episode-batch boundaries, so a resumed run
continues bit-identically from the last one.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from agent import checkpoint as ckpt
from agent import rundir, runstate
from agent.config import TrainConfig
from agent.ddpg import DDPG, build_nets
from agent.envs import EPISODE_STEPS, ProtogeWrapper, make_env
from agent.evaluate import run_episodes
from agent.fastfetch import FastFetch
from agent.goals import GoalSpace, coarse_space_name, goal_space
from agent.normalizer import Normalizer
from agent.relabel import SOURCE_NAMES, goal_sources, reached_by_source, sample_batch
from agent.replay import EpisodeBuffer

EVAL_SEED_BASE = 1_000_003
PENDING = "pending."  # resume/ tensors: update metrics a stop saved between evaluations


class Cancelled(Exception):
    """The run was asked to stop (SIGTERM); `--resume` goes on from what it saved."""


class TrainingError(RuntimeError):
    """Training cannot go on (e.g. NaN losses); the last good checkpoint is kept."""


@dataclass
class World:
    """What a run trains with: its envs, evaluation envs, replay buffer and learner.

    `Trainer` is given one, so a bench or a test can hand it a world of its own (a
    smaller buffer, a stub env, a learner it wants to watch); `build_world` is the one
    the CLI uses.
    """

    envs: list[FastFetch]
    eval_envs: list[ProtogeWrapper]
    buffer: EpisodeBuffer
    agent: DDPG


def build_world(cfg: TrainConfig) -> World:
    """The run's world as `cfg` describes it; also sets torch's threads and initial-weight seed."""
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)  # the networks' initial weights
    space = goal_space(cfg.env, cfg.goal)
    envs = [FastFetch(make_env(cfg.env)) for _ in range(cfg.n_envs)]
    eval_envs = [ProtogeWrapper(make_env(cfg.env), space) for _ in range(min(cfg.n_envs, cfg.eval_episodes))]
    obs_dim, act_dim = space.obs_dim, envs[0].env.action_space.shape[0]
    capacity = max(cfg.n_envs, cfg.buffer_transitions // EPISODE_STEPS)
    buffer = EpisodeBuffer(capacity, EPISODE_STEPS, obs_dim, space.dim, act_dim)
    actor, critic = build_nets(cfg, obs_dim, space.dim, act_dim)
    agent = DDPG(actor, critic, Normalizer(obs_dim, cfg.clip_obs), Normalizer(space.dim, cfg.clip_obs), cfg)
    return World(envs, eval_envs, buffer, agent)


class Trainer:
    """Trains one run directory's world: collection, relabelling, updates, evaluation, saving."""

    def __init__(self, cfg: TrainConfig, run_dir: Path, init: Path | None = None, world: World | None = None):
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        world = world if world is not None else build_world(cfg)
        self.envs, self.eval_envs, self.buffer, self.agent = (
            world.envs,
            world.eval_envs,
            world.buffer,
            world.agent,
        )
        self.rng = np.random.default_rng(cfg.seed)
        self.space: GoalSpace = goal_space(cfg.env, cfg.goal)
        self.coarse: GoalSpace = goal_space(cfg.env, coarse_space_name(cfg.env))
        self.act_dim = int(self.envs[0].env.action_space.shape[0])
        self.collect_rng = np.random.default_rng([cfg.seed, 1])  # the collector thread's (overlap)
        self.episodes = 0
        self.resumed_at: int | None = None  # the saved state's episodes this trainer goes on from
        self.env_steps = 0
        self.wall = 0.0
        self.update_credit = 0.0
        self.train_successes: list[float] = []
        self.evals = 0
        self.first_reset = True
        # Rows of each batch by goal source; sources are assigned by position (relabel.py).
        self.batch_sources = goal_sources(cfg.batch_size, cfg.mix)
        self.reached = np.zeros((3, 2), dtype=np.int64)  # since the last evaluation
        # Set by a signal handler (the CLI's SIGTERM): the loop saves at the next batch
        # boundary and stops, so a cancel loses nothing of what was trained.
        self.stop_requested = False
        self.saved_at: int | None = None  # episodes of the last state written to resume/
        self.pending: list[dict[str, torch.Tensor]] = []  # update metrics a stop saved mid-interval
        if init is not None:
            tensors, loaded = runstate.read_transfer_source(Path(init), self.space)
            self.agent.load_policy_state(tensors, loaded["checkpoint"])
            self.cfg = dataclasses.replace(cfg, extra={**cfg.extra, "init_source": loaded})
        self.behaviour = copy.deepcopy(self.agent.actor).requires_grad_(False)  # acts while the actor learns

    # -- the loop -----------------------------------------------------------
    def collect_episodes(self, metrics_acc: list[dict[str, torch.Tensor]]) -> None:
        """Run one episode in each env and the gradient steps those transitions pay for.

        Sequential mode learns as transitions arrive (the policy improves within the
        episode). With `cfg.overlap` the episodes run in a second thread on a frozen
        copy of the actor while this thread takes the same number of gradient steps
        on the buffer, which holds exactly what it holds in sequential mode: MuJoCo
        and torch release the GIL, so both cores work. Either way a run is
        deterministic given its seed.
        """
        cfg = self.cfg
        warm = self.env_steps < max(cfg.warmup_transitions, cfg.n_envs * EPISODE_STEPS)
        per_step = 0 if warm else cfg.n_envs  # new transitions per lockstep step
        if cfg.overlap and not warm:
            self.behaviour.load_state_dict(self.agent.actor.state_dict())
            self.agent.prepare()
            result: dict[str, Any] = {}

            def collect() -> None:
                try:
                    result["episodes"] = self._rollout(False, self.collect_rng, self.behaviour)
                except BaseException as e:  # re-raised in the learner's thread
                    result["error"] = e

            worker = threading.Thread(target=collect, name="collector", daemon=True)
            worker.start()
            try:
                self._learn(per_step * EPISODE_STEPS, metrics_acc)
            finally:
                worker.join()
            if "error" in result:
                raise result["error"]
            episodes = result["episodes"]
        else:
            episodes = self._rollout(
                warm, self.rng, self.agent.actor, lambda: self._learn(per_step, metrics_acc)
            )
        obs, ag, dg, act, success = episodes
        self.buffer.store(obs, ag, dg, act)
        self.agent.obs_norm.update(obs)
        self.agent.goal_norm.update(
            np.concatenate([ag.reshape(-1, self.space.dim), dg.reshape(-1, self.space.dim)])
        )
        self.env_steps += cfg.n_envs * EPISODE_STEPS
        self.episodes += cfg.n_envs
        self.train_successes.extend(success.tolist())

    def _learn(self, transitions: float, metrics_acc: list[dict[str, torch.Tensor]]) -> None:
        """Gradient steps for `transitions` new transitions, at the configured ratio."""
        cfg = self.cfg
        self.update_credit += transitions / cfg.transitions_per_update
        with self.agent.pipelined():  # `cfg.actor_thread`; every step is done after the block
            while self.update_credit >= 1.0:
                self.update_credit -= 1.0
                batch = sample_batch(self.buffer, cfg.batch_size, cfg.mix, self.space, self.rng)
                self.reached += reached_by_source(batch.reward, self.batch_sources)
                metrics_acc.append(self.agent.update(batch))

    def _rollout(
        self,
        warm: bool,
        rng: np.random.Generator,
        actor: torch.nn.Module,
        after_step: Callable[[], None] | None = None,
    ) -> tuple[np.ndarray, ...]:
        """One episode per env with exploration: (obs, ag, dg, act, final coarse success)."""
        cfg, n, T = self.cfg, self.cfg.n_envs, EPISODE_STEPS
        obs = np.zeros((n, T + 1, self.space.obs_dim))
        dg = np.zeros((n, T, self.space.dim))
        act = np.zeros((n, T, self.act_dim))
        coarse_goal = np.zeros((n, self.coarse.dim))
        for i, env in enumerate(self.envs):
            o = env.reset(seed=cfg.seed * 10_000 + i if self.first_reset else None)
            obs[i, 0], coarse_goal[i] = o["observation"], o["desired_goal"]
        self.first_reset = False
        dg[:] = self.space.protoge(coarse_goal)[:, None]
        for t in range(T):
            if warm:
                a = rng.uniform(-1, 1, (n, self.act_dim))
            else:
                a = self.agent.act(obs[:, t], dg[:, t], actor)
                a = np.clip(a + cfg.noise * rng.standard_normal(a.shape), -1, 1)
                rand = rng.random(n) < cfg.epsilon
                a[rand] = rng.uniform(-1, 1, (int(rand.sum()), self.act_dim))
            act[:, t] = a
            for i, env in enumerate(self.envs):
                obs[i, t + 1] = env.step(a[i])
            if not np.all(np.isfinite(obs[:, t + 1])):
                raise TrainingError("NaN or Inf in observations; stopping with the last good checkpoint")
            if after_step is not None:
                after_step()
        ag = self.space.achieved(obs.reshape(-1, obs.shape[-1])).reshape(n, T + 1, -1)
        success = self.coarse.success_unchecked(self.coarse.achieved(obs[:, T]), coarse_goal)
        return obs, ag, dg, act, success.astype(np.float64)

    def evaluate(self, episodes: int, seed_base: int) -> dict[str, float]:
        """Deterministic policy, coarse success (the env's own) on the final step."""
        return run_episodes(
            self.eval_envs,
            lambda b: self.agent.act(b["observation"], b["desired_goal"]),
            episodes,
            seed_base,
            self.coarse,
            info_goal_key=ProtogeWrapper.COARSE_GOAL,
        )

    def run(self, progress: Callable[[Trainer, dict], None] | None = None) -> dict[str, Any]:
        """Train to `cfg.episodes`; progress.json ends as done, failed (with the error) or cancelled.

        A cancel is SIGTERM: the CLI sets `stop_requested`, and the run saves its whole
        state at the end of the batch of episodes under way and raises `Cancelled`, so
        `--resume` goes on from there, as if it had not stopped (a second SIGTERM stops at
        once, from the last save). SIGKILL leaves "running" behind, which readers see
        through: the recorded pid and start time no longer name a live process
        (`agent.rundir.owner_alive`).
        """
        self.run_dir.mkdir(parents=True, exist_ok=True)
        with runstate.exclusive(self.run_dir):
            return self._run(progress)

    def _run(self, progress: Callable[[Trainer, dict], None] | None) -> dict[str, Any]:
        cfg = self.cfg
        # Checked again under the lock: a trainer that held it while this one loaded may
        # have saved past the state loaded here, and going on would undo its work.
        on_disk = runstate.resume_episodes(self.run_dir)
        if on_disk != self.resumed_at:
            loaded = "a new run" if self.resumed_at is None else f"resumed at {self.resumed_at} episodes"
            raise runstate.RunBusy(
                f"{self.run_dir}: its saved state is at {on_disk} episodes, and this trainer is "
                f"{loaded}: another trainer saved here meanwhile, or a new run would overwrite one"
            )
        ckpt.remove_stale_temps(self.run_dir, runstate.OWN)
        # Lines a killed attempt wrote after the state this run starts from (all, when fresh).
        runstate.truncate_metrics(self.run_dir, self.episodes)
        runstate.write_config(self.run_dir, cfg)
        last: dict[str, Any] = {}
        acc, self.pending = self.pending, []  # a stop between evaluations saved these
        updates_at_eval, steps_at_eval, wall_at_eval = self.agent.updates, self.env_steps, self.wall
        self._write_progress(rundir.RUNNING)
        try:
            while self.episodes < cfg.episodes:
                if self.stop_requested:
                    if self.saved_at != self.episodes and self.episodes > 0:
                        self._mean_losses(acc)  # a diverged run keeps its last good state
                        self.save(acc)
                    raise Cancelled(f"stopped and saved at {self.episodes} episodes")
                t0 = time.perf_counter()
                self.collect_episodes(acc)
                self.wall += time.perf_counter() - t0
                due = self.episodes // cfg.eval_every > (self.episodes - cfg.n_envs) // cfg.eval_every
                if due or self.episodes >= cfg.episodes:
                    last = self._evaluate_and_save(acc, updates_at_eval, steps_at_eval, wall_at_eval)
                    acc = []
                    updates_at_eval, steps_at_eval, wall_at_eval = (
                        self.agent.updates,
                        self.env_steps,
                        self.wall,
                    )
                if progress is not None:
                    progress(self, last)
                self._write_progress(rundir.RUNNING, last)
        except Cancelled:
            self._write_progress(rundir.CANCELLED, last)
            raise
        except BaseException as e:
            self._write_progress(rundir.FAILED, last, error=f"{type(e).__name__}: {e}")
            raise
        self._write_progress(rundir.DONE, last)
        return last

    @staticmethod
    def _mean_losses(acc: list[dict[str, torch.Tensor]]) -> dict[str, float]:
        """Each update metric's mean since the last evaluation; non-finite ones stop the run
        before anything is saved, so the last good state stays the one on disk."""
        losses = {}
        for key in acc[0] if acc else ():
            v = torch.stack([m[key] for m in acc]).mean().item()
            if not math.isfinite(v):
                raise TrainingError(f"{key} became {v}; stopping with the last good checkpoint")
            losses[key] = v
        return losses

    def _evaluate_and_save(self, acc, updates0: int, steps0: int, wall0: float) -> dict[str, Any]:
        losses = self._mean_losses(acc)
        t0 = time.perf_counter()
        n_eval = self.cfg.eval_episodes
        ev = self.evaluate(n_eval, EVAL_SEED_BASE + self.evals * n_eval)
        self.evals += 1
        eval_s = time.perf_counter() - t0
        span = max(self.wall - wall0, 1e-9)
        window = self.train_successes[-max(self.cfg.eval_every, self.cfg.n_envs) :]
        line = {
            "episodes": self.episodes,
            "env_steps": self.env_steps,
            "updates": self.agent.updates,
            "wall_s": round(self.wall, 2),
            "test_success": ev["success_rate"],
            "test_final_distance": ev["final_distance"],
            "train_success": float(np.mean(window)) if window else 0.0,
            "updates_per_s": (self.agent.updates - updates0) / span,
            "transitions_per_s": (self.env_steps - steps0) / span,
            "eval_s": round(eval_s, 2),
            **losses,
            # Share of sampled rows whose (relabelled) goal the transition reaches.
            **{
                f"reached_{name}": float(hit / rows)
                for name, (hit, rows) in zip(SOURCE_NAMES, self.reached, strict=True)
                if rows
            },
        }
        self.reached[:] = 0
        self.wall += eval_s
        runstate.append_metrics(self.run_dir, line)
        self.save()
        return line

    def _write_progress(self, status: str, last: dict | None = None, error: str | None = None) -> None:
        fields = {
            "episodes": self.episodes,
            "total_episodes": self.cfg.episodes,
            "env_steps": self.env_steps,
            "updates": self.agent.updates,
            "wall_s": round(self.wall, 2),
            "test_success": (last or {}).get("test_success"),
        }
        if error is not None:
            fields["error"] = error[:2000]
        ckpt.atomic_write_json(
            self.run_dir / rundir.PROGRESS, rundir.progress_record(status, os.getpid(), **fields)
        )

    # -- state (agent.runstate puts these into the run directory) ----------------
    def counters(self) -> dict[str, Any]:
        """The trainer's own counters and RNG states (JSON), for `resume/`."""
        return {
            "episodes": self.episodes,
            "env_steps": self.env_steps,
            "wall": self.wall,
            "update_credit": self.update_credit,
            "updates": self.agent.updates,
            "evals": self.evals,
            "first_reset": self.first_reset,
            # At least the window the next evaluation averages (a stop may save mid-interval).
            "train_successes": self.train_successes[-max(1000, self.cfg.eval_every, self.cfg.n_envs) :],
            "rng": self.rng.bit_generator.state,
            "collect_rng": self.collect_rng.bit_generator.state,
            "env_rngs": [e.env.unwrapped.np_random.bit_generator.state for e in self.envs],
        }

    def load_counters(self, c: dict[str, Any]) -> None:
        self.episodes, self.env_steps, self.wall = c["episodes"], c["env_steps"], c["wall"]
        self.update_credit, self.evals = c["update_credit"], c["evals"]
        self.first_reset, self.train_successes = c["first_reset"], list(c["train_successes"])
        self.rng.bit_generator.state = c["rng"]
        if "collect_rng" in c:  # absent in resume files written before the overlap mode
            self.collect_rng.bit_generator.state = c["collect_rng"]
        for e, s in zip(self.envs, c["env_rngs"], strict=True):
            e.env.unwrapped.np_random.bit_generator.state = s

    def save(self, pending: list[dict[str, torch.Tensor]] | None = None) -> None:
        """`pending`: the update metrics since the last evaluation, when a stop saves between
        evaluations; the next evaluation's line then averages the same values as a run that
        never stopped (they go into resume/ as float32 arrays, exactly)."""
        counters = self.counters()
        learner = self.agent.state()
        if pending:
            counters["reached"] = self.reached.tolist()
            counters["pending"] = list(pending[0])  # in their order: the metrics line keeps it
            learner |= {PENDING + k: torch.stack([m[k] for m in pending]).cpu().numpy() for k in pending[0]}
        runstate.save(
            self.run_dir,
            policy=self.agent.policy_state(),
            learner=learner,
            replay=self.buffer.state(),
            counters=counters,
            meta=runstate.policy_meta(self.cfg, self.space, self.act_dim, counters),
        )
        self.saved_at = self.episodes

    def load_resume(self) -> None:
        learner, replay, counters, source = runstate.read_resume(self.run_dir)
        names = counters.get("pending", [])
        if names:  # saved by a stop between evaluations
            columns = [torch.from_numpy(learner.pop(PENDING + k)).to(self.agent.device) for k in names]
            self.pending = [dict(zip(names, row, strict=True)) for row in zip(*columns, strict=True)]
            self.reached[:] = np.asarray(counters["reached"], dtype=np.int64)
        self.agent.load_state(learner, source, updates=counters["updates"])
        self.buffer.load_state(replay)
        self.load_counters(counters)
        self.resumed_at = self.saved_at = self.episodes
