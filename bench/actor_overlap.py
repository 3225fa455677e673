"""What the actor thread buys in the training loop, measured interleaved in one process.

    .venv/bin/python bench/actor_overlap.py --rounds 4 --batches 3     # ~8 minutes; prints a table

`bench/contention.py` times whole `protoge train` processes one after another, so on a
shared machine a neighbour's burst lands on one row and not the next: on one 2-core box the
same arrangement read anywhere from 23 to 30 gradient steps/s within two hours. Here the
arrangements alternate round by round in one process: the `cpu` preset on FetchPush, one
torch thread with the actor thread off and on, and two torch threads, in ABC CBA order (so a
drift over the run falls on all). Each round builds a fresh trainer, runs it past the warm-up, then times
`--batches` batches of episodes (their gradient steps, physics and acting; no evaluations).
Reported: every round, the best per arrangement, and the median of the rounds' paired
ratios, which is what interleaving is for.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from agent.config import cpu  # noqa: E402
from agent.train import Trainer  # noqa: E402

#: name -> (torch threads, actor thread)
ARRANGEMENTS = {"1 thread": (1, False), "1 thread + actor thread": (1, True), "2 threads": (2, False)}


def loop_rate(threads: int, actor_thread: bool, batches: int) -> float:
    """Gradient steps per second of a fresh cpu-preset trainer over `batches` batches."""
    with tempfile.TemporaryDirectory() as d:
        trainer = Trainer(cpu("push", threads=threads, actor_thread=actor_thread), Path(d) / "run")
        acc: list = []
        while trainer.agent.updates == 0:  # the warm-up takes no gradient steps
            trainer.collect_episodes(acc)
        start, t0 = trainer.agent.updates, time.perf_counter()
        for _ in range(batches):
            trainer.collect_episodes(acc)
        return (trainer.agent.updates - start) / (time.perf_counter() - t0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--batches", type=int, default=3, help="timed batches of episodes per round")
    args = p.parse_args()
    rates: dict[str, list[float]] = {name: [] for name in ARRANGEMENTS}
    names = list(ARRANGEMENTS)
    for r in range(args.rounds):
        for name in names if r % 2 == 0 else names[::-1]:
            rates[name].append(loop_rate(*ARRANGEMENTS[name], args.batches))
            print(f"{name}: {rates[name][-1]:.1f} gradient steps/s", flush=True)
    base = rates[names[0]]
    print(f"\n`python bench/actor_overlap.py --rounds {args.rounds} --batches {args.batches}`\n")
    print("| arrangement | gradient steps/s, every round | best round | median paired ratio to 1 thread |")
    print("|---|---|---|---|")
    for name, r in rates.items():
        every = ", ".join(f"{v:.1f}" for v in r)
        ratio = statistics.median(v / b for v, b in zip(r, base, strict=True))
        print(f"| {name} | {every} | {max(r):.1f} | {ratio:.2f}x |")


if __name__ == "__main__":
    main()
