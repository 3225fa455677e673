"""The `cpu` preset's training speed with 1 and 2 torch threads, alone and beside a busy core.

    .venv/bin/python bench/contention.py --seconds 60      # writes docs/RESULTS.md

Two OpenMP threads wait for each other at every parallel region; when another process
takes part of one core, the thread that lost its core holds the other back. This runs
the real training loop (`protoge train --preset cpu`, FetchPush, OBJGRIP-fa) for a fixed
wall time in each arrangement and reads the transitions and gradient steps it managed
from its `progress.json`. The competitor is a pure-Python busy loop (one core).
Run it on an otherwise idle 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.results import publish  # noqa: E402

BUSY = "while True: pass"


#: (label, torch threads, overlap, extra environment): the arrangements compared.
ARRANGEMENTS = (
    ("1 thread", 1, False, {}),
    ("2 threads", 2, False, {}),
    ("2 threads, OMP_WAIT_POLICY=PASSIVE", 2, False, {"OMP_WAIT_POLICY": "PASSIVE"}),
    ("1 thread + collector thread (--overlap true)", 1, True, {}),
)


def train_for(seconds: float, threads: int, overlap: bool, env: dict, busy: bool) -> dict[str, float]:
    """Start a cpu-preset run, let it train `seconds` past its warm-up, read its counters."""
    with tempfile.TemporaryDirectory() as d:
        run = Path(d) / "run"
        cmd = [sys.executable, "-m", "app.cli", "train", "--env", "push", "--goal", "objgrip",
               "--preset", "cpu", "--episodes", "100000", "--eval-every", "100000",
               "--threads", str(threads), "--overlap", str(overlap).lower(),
               "--no-progress", "--out", str(run)]  # fmt: skip
        competitor = subprocess.Popen([sys.executable, "-c", BUSY]) if busy else None
        child = subprocess.Popen(
            cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env={**os.environ, **env}
        )
        try:
            start = _wait_progress(run / "progress.json", lambda p: p.get("updates", 0) > 0, 300)
            time.sleep(seconds)
            end = _read(run / "progress.json")
        finally:
            child.terminate()
            child.wait(30)
            if competitor is not None:
                competitor.kill()
        span = max(end["wall_s"] - start["wall_s"], 1e-9)
        return {
            "updates_per_s": (end["updates"] - start["updates"]) / span,
            "transitions_per_s": (end["env_steps"] - start["env_steps"]) / span,
        }


def _read(path: Path) -> dict:
    return json.loads(path.read_text())


def _wait_progress(path: Path, ok, timeout: float) -> dict:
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


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--no-write", action="store_true")
    args = p.parse_args()
    rows = {}
    for label, threads, overlap, env in ARRANGEMENTS:
        for busy in (False, True):
            rows[(label, busy)] = train_for(args.seconds, threads, overlap, env, busy)
            print(label, busy, rows[(label, busy)], flush=True)
    lines = [
        f"`python bench/contention.py --seconds {args.seconds:g}` on {os.cpu_count()} cores "
        "(the cpu preset on FetchPush, OBJGRIP-fa, progress.json counters after warm-up):",
        "",
        "| arrangement | competitor | gradient steps/s | transitions/s | vs. alone | vs. best alone |",
        "|---|---|---|---|---|---|",
    ]
    best = max(r["updates_per_s"] for (_, busy), r in rows.items() if not busy)
    for (label, busy), r in rows.items():
        ratio = r["updates_per_s"] / rows[(label, False)]["updates_per_s"]
        lines.append(
            f"| {label} | {'one busy core' if busy else 'none'} | {r['updates_per_s']:.1f} | "
            f"{r['transitions_per_s']:.0f} | {ratio:.2f} | {r['updates_per_s'] / best:.2f} |"
        )
    publish("contention", "Threads under contention (cpu preset)", lines, write=not args.no_write)


if __name__ == "__main__":
    main()
