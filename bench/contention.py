"""The `cpu` preset's training speed with 1 and 2 torch threads, alone and beside a busy core.

    .venv/bin/python bench/contention.py --seconds 60      # writes docs/RESULTS.md

Two OpenMP threads wait for each other at every parallel region; when another process
takes part of one core, the thread that lost its core holds the other back. This runs
the real training loop (`protoge train --preset cpu`, FetchPush, OBJGRIP-fa) for a fixed
wall time in each arrangement and reads the transitions and gradient steps it managed
from its `progress.json`. The competitor is a pure-Python busy loop (one core), and
with `--second-run` also a second cpu-preset run on one thread (what a sweep of two
workers puts beside each run). Run it on an otherwise idle 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.results import publish  # noqa: E402

BUSY = "while True: pass"


#: (label, torch threads, extra train flags, extra environment): the arrangements compared.
OFF = ("--actor-thread", "false")  # named, so that a preset's default cannot change a row
ARRANGEMENTS = (
    ("1 thread", 1, OFF, {}),
    ("2 threads", 2, OFF, {}),
    ("2 threads, OMP_WAIT_POLICY=PASSIVE", 2, OFF, {"OMP_WAIT_POLICY": "PASSIVE"}),
    # libgomp (torch's OpenMP here) spins 300,000 times at a barrier before it sleeps; a
    # shorter spin covers the gaps between back-to-back kernels alone but yields the core
    # soon when the other thread has been descheduled.
    ("2 threads, GOMP_SPINCOUNT=10000", 2, OFF, {"GOMP_SPINCOUNT": "10000"}),
    ("2 threads, GOMP_SPINCOUNT=1000", 2, OFF, {"GOMP_SPINCOUNT": "1000"}),
    ("1 thread + collector thread (--overlap true)", 1, ("--overlap", "true", *OFF), {}),
    # Each actor step on a second thread beside the next critic step: one hand-over per update.
    ("1 thread + actor thread (--actor-thread true)", 1, ("--actor-thread", "true"), {}),
    # The same, with glibc keeping freed memory instead of unmapping it: two threads that
    # allocate and free activations each map and fault in fresh pages otherwise.
    (
        "1 thread + actor thread, glibc keeps freed memory",
        1,
        ("--actor-thread", "true"),
        {"MALLOC_MMAP_THRESHOLD_": "33554432", "MALLOC_TRIM_THRESHOLD_": "17179869184"},
    ),
)


#: What runs beside the measured run. A second run is what a sweep of two workers, or a lab
#: job beside a terminal run, puts there: it learns, collects and evaluates, not just spins.
COMPETITORS = ("none", "one busy core", "a second run (1 thread)", "the lab with a browser tab")


def _train_cmd(run: Path, threads: int, flags: tuple[str, ...] = ()) -> list[str]:
    return [sys.executable, "-m", "app.cli", "train", "--env", "push", "--goal", "objgrip",
            "--preset", "cpu", "--episodes", "100000", "--eval-every", "100000",
            "--threads", str(threads), *flags, "--no-progress", "--out", str(run)]  # fmt: skip


def train_for(seconds: float, threads: int, flags: tuple[str, ...], env: dict, competitor: str) -> dict:
    """Start a cpu-preset run, let it train `seconds` past its warm-up, read its counters."""
    with tempfile.TemporaryDirectory() as d:
        run = Path(d) / "run"
        cmd = _train_cmd(run, threads, flags)
        rival = {
            "none": None,
            "one busy core": [sys.executable, "-c", BUSY],
            "a second run (1 thread)": _train_cmd(Path(d) / "rival", 1, ("--seed", "1", *OFF)),
            "the lab with a browser tab": [sys.executable, str(ROOT / "bench" / "lab_tab.py")],
        }[competitor]
        # Its own process group: the lab's Chromium and its helpers go with it.
        competitor_proc = (
            subprocess.Popen(
                rival, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, start_new_session=True
            )
            if rival
            else None
        )
        if competitor == "the lab with a browser tab":  # measure once the tab plays, not while it loads
            assert competitor_proc is not None and competitor_proc.stdout is not None
            competitor_proc.stdout.readline()
        child = subprocess.Popen(
            cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env={**os.environ, **env}
        )
        try:
            start = wait_progress(run / "progress.json", lambda p: p.get("updates", 0) > 0, 300)
            time.sleep(seconds)
            # progress.json is written once a batch of episodes (200 updates here): a run slower
            # than a batch per `seconds` would show none, so wait for the next write.
            end = wait_progress(run / "progress.json", lambda p: p["updates"] > start["updates"], 600)
        finally:
            # SIGKILL, not SIGTERM: a stopped run saves its whole state first, which beside a
            # competitor can take minutes, and this one is thrown away.
            child.kill()
            child.wait(30)
            if competitor_proc is not None:
                os.killpg(competitor_proc.pid, signal.SIGKILL)
                competitor_proc.wait(30)
        return rates_between(start, end)


def rates_between(start: dict, end: dict) -> dict[str, float]:
    """Gradient steps and transitions a second between two progress.json records of one run,
    by its own `wall_s` (training time, not the bench's clock)."""
    span = max(end["wall_s"] - start["wall_s"], 1e-9)
    return {
        "updates_per_s": (end["updates"] - start["updates"]) / span,
        "transitions_per_s": (end["env_steps"] - start["env_steps"]) / span,
    }


def _read(path: Path) -> dict:
    return json.loads(path.read_text())


def wait_progress(path: Path, ok, timeout: float) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            p = _read(path)
            if ok(p):
                return p
        except (OSError, ValueError):
            pass
        time.sleep(0.5)
    raise TimeoutError(f"{path} did not show training within {timeout} s")


def thread_arithmetic(updates: int = 5) -> list[str]:
    """Whether the thread count changes the numbers: the same cpu-preset updates on 1 and 2 threads.

    If it does, a thread count picked from the machine's load would make a run depend on
    what else ran, and a resumed run would not continue bit for bit.
    """
    import numpy as np
    import torch

    from agent.config import cpu
    from agent.packed_ddpg import fresh_member
    from agent.relabel import Batch

    losses = {}
    for threads in (1, 2):
        torch.set_num_threads(threads)
        m = fresh_member(cpu("push", seed=0), 25, 6, 4)
        rng = np.random.default_rng(0)
        m.obs_norm.update(rng.standard_normal((100, 25)))
        m.goal_norm.update(rng.standard_normal((100, 6)))
        f, n = np.float32, 1024
        losses[threads] = [
            m.update(
                Batch(
                    *(rng.standard_normal((n, d)).astype(f) for d in (25, 6)),
                    rng.uniform(-1, 1, (n, 4)).astype(f),
                    -(rng.random(n) < 0.7).astype(f),
                    rng.standard_normal((n, 25)).astype(f),
                )
            )["critic_loss"].item()
            for _ in range(updates)
        ]
    one, two = (", ".join(f"{v:.6f}" for v in losses[t]) for t in (1, 2))
    verdict = "bit-identical" if losses[1] == losses[2] else "they differ"
    return [f"Critic losses of {updates} identical updates, 1 thread: {one}; 2 threads: {two} ({verdict})."]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--no-write", action="store_true")
    p.add_argument("--arithmetic-only", action="store_true", help="only the 1-vs-2-thread numbers check")
    p.add_argument(
        "--second-run", action="store_true", help="also measure beside a second training run (1 thread)"
    )
    p.add_argument(
        "--lab-tab",
        action="store_true",
        help="also measure beside the lab with a browser tab playing rollouts",
    )
    p.add_argument(
        "--only", action="append", default=[], metavar="LABEL", help="only this arrangement (repeatable)"
    )
    args = p.parse_args()
    if args.arithmetic_only:
        print("\n".join(thread_arithmetic()))
        return
    rows = {}
    labels = [a[0] for a in ARRANGEMENTS]
    unknown = [t for t in args.only if t not in labels]
    if unknown:
        p.error(f"--only {unknown[0]!r}: no such arrangement; known: {'; '.join(labels)}")
    if args.only and not args.no_write:
        p.error("--only measures part of the table: add --no-write (RESULTS keeps the full one)")
    chosen = [a for a in ARRANGEMENTS if not args.only or a[0] in args.only]
    competitors = [
        c
        for c in COMPETITORS
        if c in COMPETITORS[:2]
        or (c == COMPETITORS[2] and args.second_run)
        or (c == COMPETITORS[3] and args.lab_tab)
    ]
    for label, threads, flags, env in chosen:
        for competitor in competitors:
            rows[(label, competitor)] = train_for(args.seconds, threads, flags, env, competitor)
            print(label, competitor, rows[(label, competitor)], flush=True)
    lines = [
        f"`python bench/contention.py --seconds {args.seconds:g}"
        + (" --second-run" if args.second_run else "")
        + (" --lab-tab" if args.lab_tab else "")
        + "".join(f" --only '{t}'" for t in args.only)
        + f"` on {os.cpu_count()} cores "
        "(the cpu preset on FetchPush, OBJGRIP-fa, progress.json counters after warm-up):",
        "",
        "| arrangement | competitor | gradient steps/s | transitions/s | vs. alone | vs. best alone |",
        "|---|---|---|---|---|---|",
    ]
    best = max(r["updates_per_s"] for (_, competitor), r in rows.items() if competitor == "none")
    for (label, competitor), r in rows.items():
        ratio = r["updates_per_s"] / rows[(label, "none")]["updates_per_s"]
        lines.append(
            f"| {label} | {competitor} | {r['updates_per_s']:.1f} | "
            f"{r['transitions_per_s']:.0f} | {ratio:.2f} | {r['updates_per_s'] / best:.2f} |"
        )
    lines += ["", *thread_arithmetic()]
    publish("contention", "Threads under contention (cpu preset)", lines, write=not args.no_write)


if __name__ == "__main__":
    main()
