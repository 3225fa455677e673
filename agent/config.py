"""Training configuration: one frozen dataclass, presets as functions."""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field
from typing import Any

RELABEL_STRATEGIES = ("future", "futureactual")
_DEVICE = re.compile(r"^(cpu|cuda(:\d+)?)$")
PRESETS = ("paper", "cpu")


@dataclass(frozen=True, kw_only=True)
class RelabelMix:
    """Fractions of each training batch by goal source; the rest keeps the real goal."""

    future: float = 0.8
    """A goal achieved later in the same episode (HER's `future`)."""
    actual: float = 0.0
    """The (Protoge-encoded) desired goal of a random stored transition."""

    def __post_init__(self) -> None:
        if self.future < 0 or self.actual < 0 or self.future + self.actual > 1:
            raise ValueError(f"relabel fractions must be >= 0 and sum to <= 1, got {self}")

    @property
    def real(self) -> float:
        return 1.0 - self.future - self.actual


def relabel_mix(strategy: str) -> RelabelMix:
    """The paper's mixes: `future` 80/0/20, `futureactual` 40/40/20."""
    if strategy == "future":
        return RelabelMix(future=0.8, actual=0.0)
    if strategy == "futureactual":
        return RelabelMix(future=0.4, actual=0.4)
    raise ValueError(f"unknown relabel strategy {strategy!r}; valid: {', '.join(RELABEL_STRATEGIES)}")


#: How an error names each field type (a config.json or a sweep spec is written by people).
_TYPE_NAMES = {
    bool: "true or false",
    int: "an integer",
    float: "a finite number",
    str: "a string",
    dict: "an object",
}


def type_need(f: dataclasses.Field, value: Any) -> str | None:
    """None when `value` suits field `f` (its default's type), else what it must be.

    An int is a fine float; a bool is no number, although Python counts it as an int.
    """
    kind = dict if f.default is dataclasses.MISSING else type(f.default)
    if kind is bool:
        ok = isinstance(value, bool)
    elif isinstance(value, bool):
        ok = False
    elif kind is float:
        ok = isinstance(value, int | float) and math.isfinite(value)
    else:
        ok = isinstance(value, kind)
    return None if ok else _TYPE_NAMES.get(kind, f"a {kind.__name__}")


def _check_types(cfg: Any) -> None:
    """config.json is a file anyone may have edited: a width of 256.5 must not reach torch."""
    for f in dataclasses.fields(cfg):
        need = type_need(f, getattr(cfg, f.name))
        if need:
            raise ValueError(f"{f.name} must be {need}, got {getattr(cfg, f.name)!r}")


@dataclass(frozen=True, kw_only=True)
class TrainConfig:
    """Everything a training run depends on; saved as the run's config.json."""

    env: str = "push"
    """Short env name: push, pickandplace, slide, reach, pushandreach."""
    goal: str = "objgrip"
    """Training goal space (obj, objgrip, all, obj-<eps>, grip)."""
    relabel: str = "futureactual"
    """Relabelling strategy: future or futureactual."""
    seed: int = 0
    preset: str = "paper"
    """Name of the preset the other fields started from (recorded, not applied)."""
    episodes: int = 5000
    """Training episodes in total (summed over parallel envs)."""
    n_envs: int = 12
    """Parallel training envs, stepped in lockstep."""
    hidden: int = 512
    """Width of the 3 hidden layers of actor and critic."""
    layers: int = 3
    batch_size: int = 1000
    transitions_per_update: float = 2.0
    """Environment transitions per gradient step (the paper: one step per 2)."""
    target_every: int = 40
    """Gradient steps between target-network updates."""
    polyak: float = 0.05
    """Target update factor: target <- (1 - polyak) target + polyak online."""
    lr_actor: float = 1e-3
    lr_critic: float = 1e-3
    action_l2: float = 0.1
    gamma: float = 0.98
    noise: float = 0.1
    """Std of the Gaussian exploration noise on actions in [-1, 1]."""
    epsilon: float = 0.3
    """Probability of a uniformly random exploration action."""
    warmup_transitions: int = 5000
    """Random-action transitions collected before learning starts. Not in the paper: the
    authors' later library (mrl's ProtoGE config) explores 5,000 steps at random first, and
    without it the first updates see a buffer of a few episodes. A transfer (`--init`) run
    takes the same warm-up as scratch, so both arms of Figure 4 start alike."""
    buffer_transitions: int = 1_000_000
    clip_obs: float = 5.0
    """Normalized inputs are clipped to [-clip_obs, clip_obs]."""
    eval_every: int = 100
    """Training episodes between evaluations (and checkpoints)."""
    eval_episodes: int = 24
    amp: str = "none"
    """Network precision: none (fp32) or bf16 (learner: bf16 copies of fp32 masters, agent/precision.py;
    acting: autocast)."""
    overlap: bool = False
    """Collect the next episodes in a second thread while the learner trains (same ratio)."""
    threads: int = 0
    """torch intra-op threads (0: leave torch's default)."""
    actor_thread: bool = False
    """Take each actor step on a second thread while this one takes the next critic step:
    two cores busy with one hand-over per update, where two OpenMP threads meet at every
    kernel. The arithmetic is one thread's (agent/ddpg.py, `Pipeline`)."""
    device: str = "cpu"
    extra: dict[str, Any] = field(default_factory=dict)
    """Free-form notes carried into config.json (e.g. the transfer source)."""

    def __post_init__(self) -> None:
        from agent.goals import canonical_space_name, goal_space

        _check_types(self)
        goal_space(self.env, self.goal)  # raises on unknown env/space names
        # One spelling per space (`OBJGRIP`, `obj-0.050` -> `objgrip`, `obj`), so config.json
        # and the checkpoint name it alike and a resume or a sweep sees one run, not two.
        object.__setattr__(self, "goal", canonical_space_name(self.env, self.goal))
        relabel_mix(self.relabel)
        if not _DEVICE.match(self.device):
            raise ValueError(f"device must be cpu, cuda or cuda:N, got {self.device!r}")
        if self.amp not in ("none", "bf16"):
            raise ValueError(f"amp must be 'none' or 'bf16', got {self.amp!r}")
        for name in (
            "episodes",
            "n_envs",
            "hidden",
            "layers",
            "batch_size",
            "target_every",
            "eval_every",
            "eval_episodes",
        ):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name, ok, need in (
            ("transitions_per_update", self.transitions_per_update > 0, "> 0"),
            ("epsilon", 0 <= self.epsilon <= 1, "in [0, 1]"),
            ("polyak", 0 < self.polyak <= 1, "in (0, 1]"),
            ("gamma", 0 < self.gamma < 1, "in (0, 1)"),
        ):
            if not ok:
                raise ValueError(f"{name} must be {need}, got {getattr(self, name)!r}")

    @property
    def mix(self) -> RelabelMix:
        return relabel_mix(self.relabel)

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> TrainConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"config has unknown fields: {', '.join(sorted(unknown))}")
        return cls(**d)


#: Fields that change how a run computes, not what it learns: a resumed run may take new ones
#: (the actor thread changes nothing in the numbers; the thread count only the rounding of
#: parallel reductions).
EXECUTION_FIELDS = ("threads", "device", "actor_thread")


def paper(env: str = "push", **overrides: Any) -> TrainConfig:
    """The paper's settings (section 3, 'Implementation Highlights'; the rest as in Plappert
    et al., as the paper says), except the random warm-up (`warmup_transitions`), which is in
    neither: it follows the authors' later library."""
    base = dict(
        env=env,
        preset="paper",
        n_envs=12,
        hidden=512,
        layers=3,
        batch_size=1000,
        transitions_per_update=2.0,
        target_every=40,
        polyak=0.05,
        lr_actor=1e-3,
        lr_critic=1e-3,
        action_l2=0.1,
        gamma=0.98,
        noise=0.1,
        epsilon=0.0 if env == "slide" else 0.3,
        amp="none",
    )
    return TrainConfig(**{**base, **overrides})


#: What the `cpu` preset changes relative to `paper` (measurements: docs/RESULTS.md).
#: threads=1, actor_thread=True. On the AMX CPU (bf16): two OpenMP threads fall to 0.12-0.20
#: of their speed when another process takes part of a core (a lab tab, a second run); one
#: thread keeps its speed there but is 17-27 % slower alone; one thread plus the actor thread
#: computes the same numbers as one thread, is level with two alone (0.90-1.0 of their speed)
#: and keeps 0.70-0.74 of its own beside a busy core. On an AVX2-only CPU (fp32): two threads
#: fall to 0.02-0.03, one thread is 29-39 % slower alone, the actor thread 8-11 % side by side
#: (`bench/actor_overlap.py`) and keeps 0.67-0.78 beside a busy core
#: (`bench/contention.py`, RESULTS "Threads under contention"). Lab jobs and shared sweeps
#: turn the actor thread off.
#: amp: bf16 where the device multiplies it in hardware (2.6-3.0x the plain fp32 update on an
#: AMX CPU), fp32 elsewhere (emulated bf16 is 37x slower): `agent.precision.native_bf16`.
CPU_CHANGES: dict[str, Any] = dict(
    preset="cpu",
    n_envs=8,
    hidden=256,
    batch_size=1024,
    warmup_transitions=2000,
    threads=1,
    actor_thread=True,
)


def cpu(env: str = "push", **overrides: Any) -> TrainConfig:
    """Tuned for a 2-core CPU: narrower nets, in bf16 where the CPU has bf16 units, at the
    paper's replay ratio.

    Everything else (update ratio, targets, learning rates, exploration) is the paper's.
    The precision is the one field that depends on the machine; a run records the one it
    took in config.json, and `--resume` keeps it wherever the run goes on.
    """
    if "amp" not in overrides:
        from agent.precision import native_bf16

        device = overrides.get("device", "cpu")
        overrides["amp"] = "bf16" if isinstance(device, str) and native_bf16(device) else "none"
    return paper(env, **{**CPU_CHANGES, **overrides})


def preset(name: str, env: str, **overrides: Any) -> TrainConfig:
    if name == "paper":
        return paper(env, **overrides)
    if name == "cpu":
        return cpu(env, **overrides)
    raise ValueError(f"unknown preset {name!r}; valid: {', '.join(PRESETS)}")
