"""`protoge train`: its flags, the TrainConfig they make, and the loop's terminal shell.

A new run takes the preset's values with the flags given on top. `--resume` goes on with
the run's own config.json and refuses any flag that would change what it learns: a resumed
run must be the experiment it began as, or its curve means neither. The loop itself is
`agent.train.Trainer`, shared with the lab's jobs and sweeps (which run this command); what
lives here is only what a terminal needs around it: a bar whose rate leaves the warm-up out,
and Ctrl-C or SIGTERM as "save at the end of this batch and stop", so no stop loses a run.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from agent.config import CPU_CHANGES, EXECUTION_FIELDS, PRESETS, RELABEL_STRATEGIES, TrainConfig, preset
from agent.config import paper as paper_preset
from agent.goals import ENVS, canonical_space_name, default_goal, space_names
from app.cli_args import boolean, positive_int, seed

if TYPE_CHECKING:  # torch loads only when a run trains, not for --help
    from agent.train import Trainer

#: What a new run is when its flag is left out.
NEW_RUN: dict[str, Any] = {
    "env": "push",
    "goal": "objgrip",
    "relabel": "futureactual",
    "seed": 0,
    "preset": "cpu",
}
OVERRIDABLE = [f for f in dataclasses.fields(TrainConfig) if f.name not in (*NEW_RUN, "episodes", "extra")]
#: What `--resume` may change: where and how fast the run trains, never what it learns
#: (a changed field would make the continued run neither the old experiment nor a new one,
#: and shape-bearing ones such as n_envs do not fit the saved state at all).
RESUME_OVERRIDABLE = EXECUTION_FIELDS


def field_type(f: dataclasses.Field) -> Callable[[str], Any]:
    """How a command-line string becomes a value of the TrainConfig field `f`."""
    kind = type(f.default) if f.default is not dataclasses.MISSING else str
    return boolean if kind is bool else kind


def add_train(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train an agent (DDPG + HER) in a run directory")
    # Defaults for a new run live in NEW_RUN: `--resume` must tell a flag given from one left out.
    p.add_argument("--env", default=None, help=f"{', '.join(ENVS)} (default {NEW_RUN['env']})")
    p.add_argument(
        "--goal",
        default=None,
        help="training goal space: "
        + "; ".join(f"{env} {', '.join(space_names(env))}" for env in ENVS)
        + f" (default {NEW_RUN['goal']} where the env has it, else its one space)",
    )
    p.add_argument(
        "--relabel", default=None, choices=RELABEL_STRATEGIES, help=f"default {NEW_RUN['relabel']}"
    )
    p.add_argument("--seed", type=seed, default=None, help=f"default {NEW_RUN['seed']}")
    p.add_argument("--preset", default=None, choices=PRESETS, help=f"default {NEW_RUN['preset']}")
    p.add_argument(
        "--episodes",
        type=positive_int,
        default=None,
        help="total training episodes (whole batches of n_envs; default "
        f"{TrainConfig.__dataclass_fields__['episodes'].default})",
    )
    p.add_argument(
        "--out", type=Path, default=None, help="run directory (default runs/ENV-GOAL-RELABEL-sSEED)"
    )
    p.add_argument("--init", type=Path, default=None, help="start from this trained checkpoint (transfer)")
    p.add_argument("--resume", type=Path, default=None, help="continue the stopped run in this directory")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (for background jobs)")
    for f in OVERRIDABLE:
        flag = "--" + f.name.replace("_", "-")
        p.add_argument(flag, type=field_type(f), default=None, help=_override_help(f.name))


#: What a value of an override flag means, where its presets' values do not say.
OVERRIDE_NOTES = {
    "amp": "none (fp32) or bf16",
    "threads": "0: torch's default",
    "device": "cpu, cuda or cuda:N",
    "epsilon": "Slide's paper value is 0.0",
}


def _override_help(name: str) -> str:
    """The flag's help: both presets' values (Push), so a user sees what an override replaces."""
    paper_value = getattr(paper_preset(), name)
    cpu_value = "'bf16' where the CPU has bf16 units, else 'none'" if name == "amp" else None
    if cpu_value is None:
        cpu_value = repr(CPU_CHANGES.get(name, paper_value))
    note = f"; {OVERRIDE_NOTES[name]}" if name in OVERRIDE_NOTES else ""
    return f"override the preset's {name} (paper {paper_value!r}, cpu {cpu_value}{note})"


def train(args: argparse.Namespace) -> int:
    from agent.precision import EMULATED, native_bf16
    from agent.train import Cancelled, Trainer

    if args.resume is not None and args.init is not None:
        raise ValueError("--resume continues a run as it was; --init applies only to a new run")
    overrides = {f.name: getattr(args, f.name) for f in OVERRIDABLE if getattr(args, f.name) is not None}
    cfg, run_dir = _resumed(args, overrides) if args.resume is not None else _new_run(args, overrides)
    trainer = Trainer(cfg, run_dir, init=args.init if args.resume is None else None)
    if args.resume is not None:
        trainer.load_resume()
        # A run ends on a whole batch of n_envs episodes, so it may stand a little past its
        # budget (1,504 of 1,500): only a budget a whole batch short of it is a mistake.
        if args.episodes is not None and trainer.episodes >= args.episodes + cfg.n_envs:
            raise ValueError(
                f"{run_dir} has trained {trainer.episodes} episodes already; "
                f"--episodes {args.episodes} would end it before where it is"
            )
    if trainer.episodes >= cfg.episodes:
        print(
            f"{run_dir} is done: {trainer.episodes} of {cfg.episodes} episodes (raise --episodes to go on)",
            file=sys.stderr,
        )
    elif cfg.episodes % cfg.n_envs:
        whole = -(-cfg.episodes // cfg.n_envs) * cfg.n_envs
        print(
            f"trains {whole} episodes: whole batches of its {cfg.n_envs} envs ({cfg.episodes} asked)",
            file=sys.stderr,
        )
    if cfg.amp == "bf16" and trainer.episodes < cfg.episodes and not native_bf16(cfg.device):
        fix = "a run resumed keeps its precision" if args.resume else "--amp none trains in fp32"
        print(f"note: this run computes in bf16; {EMULATED} ({fix})", file=sys.stderr)
    bar = None if args.no_progress else _TrainingBar(cfg, trainer)

    def cancel(signum: int, frame: object) -> None:
        # A flag: the loop saves at the end of the batch of episodes under way, then stops.
        # The note goes by os.write: a handler may run inside a print to sys.stderr, and
        # the buffered stream refuses to be re-entered.
        if trainer.stop_requested:  # asked twice: stop now, from the last save
            raise Cancelled(f"signal {signum}")
        trainer.stop_requested = True
        os.write(2, b"\nstopping after this batch of episodes, saved for --resume ")
        os.write(2, b"(again: stop at once, from the last save)\n")

    # The lab's Cancel, a sweep's stop, Ctrl-C in a terminal: progress.json says "cancelled".
    previous = {sig: signal.signal(sig, cancel) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        last = trainer.run(bar.update if bar is not None else None)
    except Cancelled as e:
        print(f"cancelled, {e}: {run_dir} (continue it with --resume {run_dir})", file=sys.stderr)
        return 143
    finally:
        for sig, handler in previous.items():  # a signal after the run just ends the process
            signal.signal(sig, handler)
        if bar is not None:
            bar.close()
    print(json.dumps({"run_dir": str(run_dir), **last}))
    return 0


def _resumed(args: argparse.Namespace, overrides: dict[str, Any]) -> tuple[TrainConfig, Path]:
    """The run's own config, with only what `--resume` may change (budget, execution) changed."""
    from agent.runstate import read_config

    cfg = read_config(args.resume)
    _check_resume_flags(args, cfg, overrides)
    changes = dict(overrides)
    if args.episodes is not None:
        changes["episodes"] = args.episodes
    return (dataclasses.replace(cfg, **changes) if changes else cfg), args.resume


def _new_run(args: argparse.Namespace, overrides: dict[str, Any]) -> tuple[TrainConfig, Path]:
    """The preset's config with the flags on top, in a run dir that holds no run yet."""
    from agent.rundir import run_name
    from agent.runstate import check_fresh, holds_run

    if args.episodes is not None:
        overrides = {**overrides, "episodes": args.episodes}
    extra = {"init": str(args.init)} if args.init else {}
    named = {k: v if getattr(args, k) is None else getattr(args, k) for k, v in NEW_RUN.items()}
    if args.goal is None and named["env"] in ENVS:
        named["goal"] = default_goal(named["env"])
    cfg = preset(
        named["preset"],
        named["env"],
        goal=named["goal"],
        relabel=named["relabel"],
        seed=named["seed"],
        extra=extra,
        **overrides,
    )
    run_dir = args.out or Path("runs") / run_name(cfg.env, cfg.goal, cfg.relabel, cfg.seed)
    if run_dir.exists() and not run_dir.is_dir():
        raise ValueError(f"{run_dir}: a file, not a run directory (--out names one)")
    if holds_run(run_dir):
        raise ValueError(f"{run_dir} already holds a run; use --resume {run_dir} or another --out")
    check_fresh(run_dir)  # a fresh start overwrites config.json and metrics.jsonl
    if named["preset"] == "cpu" and "amp" not in overrides and cfg.amp == "none":
        print(
            f"note: the cpu preset trains in fp32 on {cfg.device}: it has no bf16 units "
            "(the shipped agents are bf16, trained on a CPU with AMX)",
            file=sys.stderr,
        )
    return cfg, run_dir


class _TrainingBar:
    """The terminal bar of a run, with its last test and train success and its update rate.

    The warm-up's episodes take no gradient steps and run several times faster: a rate
    (and time left) that counted them would promise far too much, so the warm-up has a bar
    of its own, which gives way to the real one at the first gradient step.
    """

    def __init__(self, cfg: TrainConfig, trainer: Trainer):
        self.total, self.desc = cfg.episodes, f"{cfg.env}/{cfg.goal}/{cfg.relabel}"
        self.warming_up = trainer.agent.updates == 0
        self.bar = self._new(trainer.episodes)

    def _new(self, initial: int) -> Any:
        from tqdm import tqdm

        return tqdm(
            total=self.total,
            initial=initial,
            unit="ep",
            dynamic_ncols=True,
            desc=f"{self.desc} (warm-up)" if self.warming_up else self.desc,
            leave=not self.warming_up,
        )

    def update(self, t: Trainer, last: dict) -> None:
        """`Trainer.run`'s progress callback: after each batch of episodes."""
        if self.warming_up and t.agent.updates > 0:
            self.warming_up = False
            self.bar.close()
            self.bar = self._new(t.episodes)
        self.bar.update(t.episodes - self.bar.n)
        if last:
            self.bar.set_postfix(
                test=f"{last['test_success']:.2f}",
                train=f"{last['train_success']:.2f}",
                upd_s=f"{last['updates_per_s']:.1f}",
                steps=t.env_steps,
            )

    def close(self) -> None:
        self.bar.close()


def _check_resume_flags(args: argparse.Namespace, saved: TrainConfig, overrides: dict[str, Any]) -> None:
    """`--resume` goes on with the run's own config.json: a flag that would change it is refused."""
    if args.out is not None and args.out.absolute() != args.resume.absolute():
        raise ValueError(f"--resume continues the run in {args.resume}; --out applies only to a new run")
    for name in NEW_RUN:
        given = getattr(args, name)
        if name == "goal" and given is not None:
            given = canonical_space_name(saved.env, given)
        if given is not None and given != getattr(saved, name):
            # --init carries the networks over, so it serves only where their shapes stay.
            hint = f" (--init {args.resume} starts one from it)" if name in ("seed", "relabel") else ""
            raise ValueError(
                f"--resume {args.resume} continues a run of {name} {getattr(saved, name)!r}; "
                f"--{name} {given!r} would need a new run{hint}"
            )
    changed = [k for k, v in overrides.items() if k not in RESUME_OVERRIDABLE and v != getattr(saved, k)]
    if changed:
        flags = ", ".join("--" + k.replace("_", "-") for k in changed)
        may = ", ".join("--" + k.replace("_", "-") for k in ("episodes", *RESUME_OVERRIDABLE))
        raise ValueError(
            f"--resume {args.resume} continues the run as its config.json says; {flags} would change "
            f"what it learns (only {may} may change): start a new run with --init instead"
        )
