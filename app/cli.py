"""`protoge`: train, eval and the lab from the command line."""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

from app.cli_args import existing_dir, port, positive_int, seed
from app.cli_train import add_train, train
from app.paths import CHECKPOINTS


class _Parser(argparse.ArgumentParser):
    """argparse, but a bad command line is one line too: `error: ...`, exit 2."""

    def error(self, message: str):  # type: ignore[override]
        print(f"error: {self.prog}: {message} (see {self.prog} --help)", file=sys.stderr)
        raise SystemExit(2)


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

    summary = plot(args.runs, args.out, args.title, args.pool_precision)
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
    add_train(sub)
    p = sub.add_parser("eval", help="coarse-space success of a checkpoint on the unmodified env")
    p.add_argument("path", type=Path, help="run directory or checkpoint directory")
    p.add_argument(
        "--episodes",
        type=positive_int,
        default=100,
        help="test episodes (default 100: a standard error of 0.05 at 0.7)",
    )
    p.add_argument(
        "--seed",
        type=seed,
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
    p.add_argument("--episodes", type=positive_int, default=200, help="evaluation episodes (default 200)")
    p.add_argument("--seed", type=seed, default=123)
    p.add_argument("--replace", action="store_true", help="replace the agent already shipped under that name")
    p = sub.add_parser("plot", help="learning curves (coarse test success vs episodes) of run directories")
    p.add_argument(
        "runs", type=Path, nargs="+", help="run directories, or directories holding them (a sweep's out)"
    )
    p.add_argument("--out", type=Path, required=True, help="figure file: .png, .svg or .pdf")
    p.add_argument("--title", default=None, help="title above the axes (wrapped to fit)")
    p.add_argument(
        "--pool-precision",
        action="store_true",
        help="bf16 and fp32 runs of one configuration are seeds of one curve (default: two curves, "
        "[amp=bf16] and [amp=none]; the cpu preset picks its precision by the machine)",
    )
    p = sub.add_parser("sweep", help="run a grid of training runs (local process pool or Ray)")
    p.add_argument(
        "spec",
        type=Path,
        nargs="+",
        help="JSON sweep spec(s) (see experiments/); several run as one queue, in order, on one pool",
    )
    p.add_argument("--backend", choices=["local", "ray"], default="local")
    p.add_argument(
        "--workers", type=positive_int, default=None, help="runs at once (default: the cores it may use)"
    )
    p.add_argument("--address", default=None, help="Ray cluster address (default: start a local Ray)")
    p.add_argument("--status", action="store_true", help="print where each run stands; start nothing")
    p.add_argument(
        "--kept",
        type=existing_dir,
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
    p.add_argument("--port", type=port, default=8080, help="default 8080; the next free one if it is taken")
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
        return {"train": train, "eval": _eval, "ship": _ship, "plot": _plot, "sweep": _sweep, "lab": _lab}[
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
