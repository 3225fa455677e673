"""`protoge`: train, eval and the lab from the command line."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import signal
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from agent.config import CPU_CHANGES, EXECUTION_FIELDS, PRESETS, RELABEL_STRATEGIES, TrainConfig, preset
from agent.config import paper as paper_preset
from agent.goals import ENVS, canonical_space_name, default_goal, space_names
from app.paths import CHECKPOINTS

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


class _Parser(argparse.ArgumentParser):
    """argparse, but a bad command line is one line too: `error: ...`, exit 2."""

    def error(self, message: str):  # type: ignore[override]
        print(f"error: {self.prog}: {message} (see {self.prog} --help)", file=sys.stderr)
        raise SystemExit(2)


def _bool(text: str) -> bool:
    """`--overlap true|false`: argparse's `type=bool` would read "false" as True."""
    if text.lower() in ("1", "true", "yes", "on"):
        return True
    if text.lower() in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def _whole(text: str, low: int, high: int | None = None) -> int:
    """An integer flag in [low, high], with an error in the user's words (argparse's own
    names the Python function that parsed it)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < low or (high is not None and value > high):
        span = f"at least {low}" if high is None else f"in [{low}, {high}]"
        raise argparse.ArgumentTypeError(f"must be {span}, got {value}")
    return value


def _positive_int(text: str) -> int:
    """A success rate over no episodes is NaN, which is not even JSON: refuse it up front."""
    return _whole(text, 1)


def _seed(text: str) -> int:
    """gymnasium refuses a negative seed deep inside a reset: refuse it here, not in a traceback."""
    return _whole(text, 0)


def _port(text: str) -> int:
    return _whole(text, 0, 65535)


def _existing_dir(text: str) -> Path:
    """A mistyped --kept would quietly retrain every finished run: refuse a path that is no directory."""
    if not Path(text).is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is not a directory")
    return Path(text)


def field_type(f: dataclasses.Field) -> Callable[[str], Any]:
    """How a command-line string becomes a value of the TrainConfig field `f`."""
    kind = type(f.default) if f.default is not dataclasses.MISSING else str
    return _bool if kind is bool else kind


def _add_train(sub: argparse._SubParsersAction) -> None:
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
    p.add_argument("--seed", type=_seed, default=None, help=f"default {NEW_RUN['seed']}")
    p.add_argument("--preset", default=None, choices=PRESETS, help=f"default {NEW_RUN['preset']}")
    p.add_argument(
        "--episodes",
        type=_positive_int,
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


def _train(args: argparse.Namespace) -> int:
    from agent.precision import EMULATED, native_bf16
    from agent.rundir import run_name
    from agent.runstate import check_fresh, holds_run, read_config
    from agent.train import Cancelled, Trainer

    if args.resume is not None and args.init is not None:
        raise ValueError("--resume continues a run as it was; --init applies only to a new run")

    overrides = {f.name: getattr(args, f.name) for f in OVERRIDABLE if getattr(args, f.name) is not None}
    if args.resume is not None:
        cfg = read_config(args.resume)
        _check_resume_flags(args, cfg, overrides)
        changes = dict(overrides)
        if args.episodes is not None:
            changes["episodes"] = args.episodes
        if changes:
            cfg = dataclasses.replace(cfg, **changes)
        run_dir = args.resume
    else:
        if args.episodes is not None:
            overrides["episodes"] = args.episodes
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
            print(
                f"error: {run_dir} already holds a run; use --resume {run_dir} or another --out",
                file=sys.stderr,
            )
            return 2
        check_fresh(run_dir)  # a fresh start overwrites config.json and metrics.jsonl
        if named["preset"] == "cpu" and "amp" not in overrides and cfg.amp == "none":
            print(
                f"note: the cpu preset trains in fp32 on {cfg.device}: it has no bf16 units "
                "(the shipped agents are bf16, trained on a CPU with AMX)",
                file=sys.stderr,
            )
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
    desc = f"{cfg.env}/{cfg.goal}/{cfg.relabel}"
    warming_up = trainer.agent.updates == 0

    def new_bar(initial: int, warm_up: bool) -> Any:
        from tqdm import tqdm

        return tqdm(
            total=cfg.episodes,
            initial=initial,
            unit="ep",
            dynamic_ncols=True,
            desc=f"{desc} (warm-up)" if warm_up else desc,
            leave=not warm_up,
        )

    bar = None if args.no_progress else new_bar(trainer.episodes, warming_up)

    def progress(t: Trainer, last: dict) -> None:
        nonlocal bar, warming_up
        if warming_up and t.agent.updates > 0:
            # The warm-up's episodes take no gradient steps and run several times faster:
            # a rate (and time left) that counted them would promise far too much.
            warming_up = False
            if bar is not None:
                bar.close()
                bar = new_bar(t.episodes, warm_up=False)
        if bar is not None:
            bar.update(t.episodes - bar.n)
            if last:
                bar.set_postfix(
                    test=f"{last['test_success']:.2f}",
                    train=f"{last['train_success']:.2f}",
                    upd_s=f"{last['updates_per_s']:.1f}",
                    steps=t.env_steps,
                )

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
        last = trainer.run(progress)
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


@contextlib.contextmanager
def _episode_bar(total: int) -> Iterator[Callable[[int], None]]:
    """A terminal bar for an evaluation (`progress(done)`); silent when stderr is not a terminal."""
    from tqdm import tqdm

    with tqdm(total=total, unit="ep", desc="eval", dynamic_ncols=True, disable=None) as bar:
        yield lambda done: bar.update(done - bar.n)


def _eval(args: argparse.Namespace) -> int:
    from agent.evaluate import evaluate_policy
    from agent.policy import load_policy

    policy = load_policy(args.path)
    with _episode_bar(args.episodes) as progress:
        result = evaluate_policy(policy, args.episodes, args.seed, progress=progress)
    print(json.dumps(result), flush=True)  # first: a long evaluation is not lost to a bad --out
    if args.out is not None:  # the lab's agent card reads it: never a half-written file
        from agent.checkpoint import atomic_write_json

        atomic_write_json(args.out, result)
    return 0


def _ship(args: argparse.Namespace) -> int:
    from agent.ship import ship

    with _episode_bar(args.episodes) as progress:
        result = ship(
            args.run,
            args.into,
            name=args.name,
            episodes=args.episodes,
            seed=args.seed,
            replace=args.replace,
            progress=progress,
        )
    if not result["curve_points"]:
        print(
            f"warning: {args.run} has no evaluations up to its checkpoint in metrics.jsonl: "
            "the agent ships without a curve",
            file=sys.stderr,
        )
    print(json.dumps(result))
    return 0


def _plot(args: argparse.Namespace) -> int:
    from app.plot import plot

    summary = plot(args.runs, args.out, args.title)
    print(json.dumps({"out": str(args.out), "curves": summary}))
    return 0


def _sweep(args: argparse.Namespace) -> int:
    from app.sweep import check_devices, run_sweep, status_lines
    from app.sweep_spec import load_specs

    groups = load_specs(args.spec, sources=not args.status)
    if args.status:
        print("\n".join(status_lines(groups, args.kept)))
        return 0
    if args.backend == "local":
        check_devices(groups, args.kept)
    n = sum(len(g) for g in groups)
    names = " ".join(str(s) for s in args.spec)
    runs, in_groups = f"{n} run{'s' * (n != 1)}", f"{len(groups)} group{'s' * (len(groups) != 1)}"
    print(f"sweep {names}: {runs} in {in_groups}, backend {args.backend}", file=sys.stderr)
    results = run_sweep(groups, args.backend, args.workers, args.address, args.kept)
    return 0 if all(r["status"].startswith("done") for r in results) else 1


def _lab(args: argparse.Namespace) -> int:
    import time

    from app.access import LOOPBACK_HOSTS, TOKEN_ENV
    from app.agents import DEFAULT_AGENT
    from app.server import Lab

    if args.no_token and args.token:
        raise ValueError("--token and --no-token contradict each other: give one")
    if args.runs.exists() and not args.runs.is_dir():
        raise ValueError(f"{args.runs}: a file, not a directory (--runs names where runs live)")
    if args.host not in LOOPBACK_HOSTS:
        print(
            f"warning: binding {args.host}: anyone who can reach this address and has the URL's token "
            "can run jobs on this machine",
            file=sys.stderr,
        )
    if args.no_token:
        print(
            "WARNING: --no-token: every local user and program can drive this lab "
            "(other websites still cannot: Origin and Host are checked)",
            file=sys.stderr,
        )
    token = args.token or os.environ.get(TOKEN_ENV) or None
    lab = Lab(
        host=args.host,
        port=args.port,
        runs_dir=args.runs,
        token=token,
        no_token=args.no_token,
        read_only=args.read_only,
    )
    if args.port and lab.server.get_port() != args.port:
        print(f"port {args.port} is in use: the lab took {lab.server.get_port()}", file=sys.stderr)
    agents = lab.agents.list()
    default = DEFAULT_AGENT
    if args.read_only:
        print("read-only: no tab can start or stop jobs; start them with `protoge train`", file=sys.stderr)
    print(
        f"ProtoGE Lab at {lab.url}  (agents: {len(agents)}; default: "
        f"{default if default in agents else 'none found'}; Ctrl+C stops)",
        flush=True,
    )
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        lab.stop()
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = _Parser(prog="protoge", description=__doc__)
    sub = parser.add_subparsers(dest="cmd", required=True, parser_class=_Parser)
    _add_train(sub)
    p = sub.add_parser("eval", help="coarse-space success of a checkpoint on the unmodified env")
    p.add_argument("path", type=Path, help="run directory or checkpoint directory")
    p.add_argument(
        "--episodes",
        type=_positive_int,
        default=100,
        help="test episodes (default 100: a standard error of 0.05 at 0.7)",
    )
    p.add_argument(
        "--seed",
        type=_seed,
        default=123,
        help="episode k resets with seed + k (default 123): one seed, the same episodes for every agent",
    )
    p.add_argument("--out", type=Path, default=None, help="also write the result here (e.g. DIR/eval.json)")
    p = sub.add_parser(
        "ship", help="make a run's checkpoint a shipped agent (checkpoints/NAME) with its own eval.json"
    )
    p.add_argument("run", type=Path, help="run directory or checkpoint directory")
    p.add_argument(
        "--name", default=None, help="agent name (default ENV-GOAL-RELABEL, e.g. push-objgrip-futureactual)"
    )
    p.add_argument(
        "--into",
        type=Path,
        default=CHECKPOINTS,
        help=f"agents directory (default {CHECKPOINTS}, where the lab finds them)",
    )
    p.add_argument("--episodes", type=_positive_int, default=200, help="evaluation episodes (default 200)")
    p.add_argument("--seed", type=_seed, default=123)
    p.add_argument("--replace", action="store_true", help="replace the agent already shipped under that name")
    p = sub.add_parser("plot", help="learning curves (coarse test success vs episodes) of run directories")
    p.add_argument(
        "runs", type=Path, nargs="+", help="run directories, or directories holding them (a sweep's out)"
    )
    p.add_argument("--out", type=Path, required=True, help="figure file: .png, .svg or .pdf")
    p.add_argument("--title", default=None, help="title above the axes (wrapped to fit)")
    p = sub.add_parser("sweep", help="run a grid of training runs (local process pool or Ray)")
    p.add_argument(
        "spec",
        type=Path,
        nargs="+",
        help="JSON sweep spec(s) (see experiments/); several run as one queue, in order, on one pool",
    )
    p.add_argument("--backend", choices=["local", "ray"], default="local")
    p.add_argument("--workers", type=_positive_int, default=None, help="runs at once (default: CPU count)")
    p.add_argument("--address", default=None, help="Ray cluster address (default: start a local Ray)")
    p.add_argument("--status", action="store_true", help="print where each run stands; start nothing")
    p.add_argument(
        "--kept",
        type=_existing_dir,
        default=None,
        metavar="DIR",
        help="where bench/figures.py keeps finished curves (docs/curves): a run whose run dir is gone "
        "and whose finished curve, of the spec's config, is kept there counts as done (a later "
        "group's init still needs its source's run dir)",
    )
    p = sub.add_parser("lab", help="start the browser lab (viser server)")
    p.add_argument(
        "--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)"
    )
    p.add_argument("--port", type=_port, default=8080, help="default 8080; the next free one if it is taken")
    p.add_argument("--runs", type=Path, default=Path("runs"), help="run directory for jobs and agents")
    p.add_argument(
        "--token", default=None, help="access token (default: $PROTOGE_LAB_TOKEN, else a random one)"
    )
    p.add_argument(
        "--no-token", action="store_true", help="no token (loopback only; any local user can drive it)"
    )
    p.add_argument(
        "--read-only",
        action="store_true",
        help="tabs may inspect and play but not launch or cancel jobs (a classroom's shared URL)",
    )
    args, unknown = parser.parse_known_args(argv)
    if unknown:  # name the subcommand whose --help lists the right flags
        sub.choices[args.cmd].error(f"unrecognized arguments: {' '.join(unknown)}")
    from agent.checkpoint import CheckpointError
    from agent.runstate import RunBusy
    from agent.train import TrainingError

    try:
        return {"train": _train, "eval": _eval, "ship": _ship, "plot": _plot, "sweep": _sweep, "lab": _lab}[
            args.cmd
        ](args)
    except (CheckpointError, ValueError, TrainingError, RunBusy) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # disk full, read-only or missing directories
        where = f" ({e.filename})" if getattr(e, "filename", None) else ""
        print(f"error: {e.strerror or e}{where}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
