"""Many browser tabs on one lab: each sets random goals and plays rollouts, for minutes.

    .venv/bin/python bench/soak.py --clients 10 --minutes 10     # writes docs/RESULTS.md

Starts `protoge lab` as its own process (so its memory is measured alone), opens
`--clients` tabs in headless Chromium (Debian's /usr/bin/chromium) and cycles every
tab through Random goal -> Play -> wait for "Final:". Every tab must show its own
goal and never an error. The lab's resident memory is sampled every 15 s; "flat"
means the last third of the samples is within 10 % of the first sample after warm-up.
The harness is `app.headless`; tests/test_load.py runs one cycle of it with 10 tabs.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from app.headless import CHROMIUM, browser, cycle, free_port, open_tabs  # noqa: E402
from bench.results import write_block  # noqa: E402


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f"no VmRSS for pid {pid}")


def soak(clients: int, minutes: float) -> dict:
    port = free_port()
    runs = Path(tempfile.mkdtemp(prefix="soak-runs-"))
    lab = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "lab", "--port", str(port), "--runs", str(runs)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        assert lab.stdout is not None
        seen = []
        while not any("ProtoGE Lab at" in ln for ln in seen):  # viser prints its banner first
            line = lab.stdout.readline()
            if not line or len(seen) > 50:
                raise RuntimeError("lab did not start:\n" + "".join(seen))
            seen.append(line)
        threading.Thread(target=lab.stdout.read, daemon=True).start()  # keep the pipe drained
        url = f"http://127.0.0.1:{port}"
        samples: list[tuple[float, float]] = []
        rollouts, errors, crosstalk = 0, 0, 0
        with browser() as ctx:
            pages = open_tabs(ctx, url, clients)
            t0 = last_sample = time.monotonic()
            samples.append((0.0, rss_mb(lab.pid)))
            while time.monotonic() - t0 < minutes * 60:
                shown = cycle(pages)
                rollouts += len(shown)
                errors += sum(s["error"] for s in shown)
                goals = [s["goal"] for s in shown]
                crosstalk += len(goals) - len(set(goals))  # two tabs showing one goal
                if time.monotonic() - last_sample >= 15:
                    last_sample = time.monotonic()
                    samples.append((last_sample - t0, rss_mb(lab.pid)))
                    print(
                        f"{samples[-1][0]:6.0f} s  rollouts {rollouts}  rss {samples[-1][1]:.0f} MB",
                        flush=True,
                    )
            samples.append((time.monotonic() - t0, rss_mb(lab.pid)))
        if lab.poll() is not None:
            raise RuntimeError("the lab died during the soak")
    finally:
        lab.terminate()
        lab.wait(timeout=30)
        shutil.rmtree(runs, ignore_errors=True)
    warm = [m for t, m in samples if t >= 60] or [samples[-1][1]]
    tail = warm[-max(1, len(warm) // 3) :]
    return {
        "clients": clients,
        "minutes": minutes,
        "rollouts": rollouts,
        "errors": errors,
        "crosstalk": crosstalk,
        "rss_first": samples[0][1],
        "rss_after_warmup": warm[0],
        "rss_max_tail": max(tail),
        "rss_last": samples[-1][1],
        "flat": max(tail) <= 1.10 * warm[0],
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--clients", type=int, default=10)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    if not Path(CHROMIUM).exists():
        sys.exit("chromium not installed (apt-get install -y chromium)")
    r = soak(args.clients, args.minutes)
    print(r)
    lines = [
        f"Command: `.venv/bin/python bench/soak.py --clients {args.clients} --minutes {args.minutes:g}` "
        f"({time.strftime('%Y-%m-%d')}, {os.cpu_count()} cores; lab and Chromium on the same machine).",
        "",
        "| tabs | minutes | rollouts played | errors shown | tabs sharing a goal "
        "| lab RSS start / after 1 min / max of last third / end (MB) | memory flat (<= +10 %) |",
        "|---|---|---|---|---|---|---|",
        f"| {r['clients']} | {r['minutes']:g} | {r['rollouts']} | {r['errors']} | {r['crosstalk']} | "
        f"{r['rss_first']:.0f} / {r['rss_after_warmup']:.0f} / {r['rss_max_tail']:.0f} / "
        f"{r['rss_last']:.0f} | "
        f"{'yes' if r['flat'] else 'no'} |",
    ]
    if not args.no_write:
        write_block("soak", "Load: browser tabs on one lab (soak)", lines)


if __name__ == "__main__":
    main()
