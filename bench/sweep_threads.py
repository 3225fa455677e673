"""Two `paper`-preset runs side by side, as `protoge sweep --workers 2` trains them: each on
torch's default threads (one per core of the machine), or on its share of the cores.

    .venv/bin/python bench/sweep_threads.py --seconds 30 --rounds 2     # writes docs/RESULTS.md

The `paper` preset leaves the thread count to torch (`threads=0`), so before session 27 a
sweep of two workers put two such runs on a 2-core machine at two OpenMP threads each: four
threads on two cores. `RunSpec.command` now gives such a run its share of the cores
(`app.sweep.core_share`: the machine's cores over the runs training at once). Both
arrangements run the sweep's own command
(`RunSpec.command`, with `OMP_WAIT_POLICY=PASSIVE` as `app.sweep` sets it); the "torch's
default" one is that command less the `--threads` it adds. Rounds alternate the order
(ABBA...), since on a shared machine a neighbour's burst lands on one row and not the next;
the ratio is taken per round. Run it on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from app.sweep import core_share, machine_cores  # noqa: E402
from app.sweep_spec import RunSpec  # noqa: E402
from bench.contention import rates_between, wait_progress  # noqa: E402
from bench.results import publish  # noqa: E402

WORKERS = 2
DEFAULT, SHARE = "torch's default threads", "its share of the cores"
EVAL_NEVER = {"eval_every": 100_000}  # the counters time training, not testing


def _commands(out: Path, share: int, arrangement: str) -> list[list[str]]:
    """The sweep's command for each of the two runs (seeds 0 and 1) in `arrangement`."""
    commands = []
    for seed in range(WORKERS):
        spec = RunSpec("push", "objgrip", "futureactual", seed, "paper", 100_000, out, None, EVAL_NEVER)
        command = spec.command(share)
        if arrangement == DEFAULT:
            at = command.index("--threads")
            command = command[:at] + command[at + 2 :]
        commands.append(command)
    return commands


def side_by_side(seconds: float, arrangement: str) -> list[dict[str, float]]:
    """Start both runs, let them train `seconds` once both have begun updating, read each
    one's counters from its progress.json."""
    share = _share()
    env = {**os.environ, "OMP_WAIT_POLICY": "PASSIVE"}
    with tempfile.TemporaryDirectory() as d:
        commands = _commands(Path(d), share, arrangement)
        runs = [Path(c[c.index("--out") + 1]) for c in commands]
        children = [
            subprocess.Popen(c, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
            for c in commands
        ]
        try:
            starts = [
                wait_progress(r / "progress.json", lambda p: p.get("updates", 0) > 0, 600) for r in runs
            ]
            time.sleep(seconds)
            ends = [
                wait_progress(r / "progress.json", lambda p, s=s: p["updates"] > s["updates"], 600)
                for r, s in zip(runs, starts, strict=True)
            ]
        finally:
            for child in children:  # SIGKILL: a stopped run would save its whole state first
                child.kill()
                child.wait(30)
    return [rates_between(start, end) for start, end in zip(starts, ends, strict=True)]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--no-write", action="store_true")
    args = p.parse_args()
    rows: list[tuple[int, str, list[dict[str, float]]]] = []
    for r in range(args.rounds):
        order = (DEFAULT, SHARE) if r % 2 == 0 else (SHARE, DEFAULT)
        for arrangement in order:
            rows.append((r, arrangement, side_by_side(args.seconds, arrangement)))
            print(rows[-1], flush=True)
    total = {(r, a): sum(x["updates_per_s"] for x in rates) for r, a, rates in rows}
    ratios = [total[(r, SHARE)] / total[(r, DEFAULT)] for r in range(args.rounds)]
    cores = machine_cores()
    share = _share()
    lines = [
        f"`python bench/sweep_threads.py --seconds {args.seconds:g} --rounds {args.rounds}` on {cores} "
        f"cores (two `paper`-preset FetchPush OBJGRIP-fa runs side by side, the sweep's command "
        f"for {WORKERS} workers, `OMP_WAIT_POLICY=PASSIVE`; torch's default here is "
        f"{_torch_default()} threads; progress.json counters once both update):",
        "",
        "| round | arrangement | gradient steps/s (run 1, run 2) | both | transitions/s, both |",
        "|---|---|---|---|---|",
    ]
    for r, arrangement, rates in rows:
        each = ", ".join(f"{x['updates_per_s']:.2f}" for x in rates)
        steps = sum(x["transitions_per_s"] for x in rates)
        lines.append(f"| {r + 1} | {arrangement} | {each} | {total[(r, arrangement)]:.2f} | {steps:.0f} |")
    lines += [
        "",
        f"Both runs' gradient steps/s on their share of the cores ({_threads(share)} each) over "
        f"torch's default, per round: "
        f"{', '.join(f'{x:.2f}' for x in ratios)} (median {statistics.median(ratios):.2f}).",
    ]
    publish("sweep-threads", "Threads of a sweep's `paper`-preset runs", lines, write=not args.no_write)


def _share() -> int:
    """The threads the sweep gives each of its two runs here (two at once: never None)."""
    return core_share(machine_cores(), WORKERS, WORKERS) or 1


def _threads(n: int) -> str:
    return f"{n} thread{'s' if n != 1 else ''}"


def _torch_default() -> int:
    """The thread count a child process that sets none gets (what `threads=0` leaves)."""
    code = "import torch; print(torch.get_num_threads())"
    return int(
        subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    )


if __name__ == "__main__":
    main()
