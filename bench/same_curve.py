"""Did a rerun reproduce a run? Compare two runs' metrics.jsonl evaluation by evaluation.

    .venv/bin/python bench/same_curve.py runs/fig3-slide/slide-obj-0.03-futureactual-s0 RERUN_DIR

Training is deterministic for a given config and seed on one machine (`tests/test_agent.py`
checks resume against an uninterrupted run), so a rerun should match to the last digit in
everything but the clock. Wall-clock fields (`wall_s`, rates, `eval_s`) are left out; every
other field of every evaluation both runs reached is compared exactly. Exit status 0 when
all match, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

CLOCK = {"wall_s", "eval_s", "updates_per_s", "transitions_per_s"}


def evaluations(run: Path) -> dict[int, dict]:
    path = run / "metrics.jsonl"
    try:
        lines = path.read_text().splitlines()
    except OSError as e:
        raise SystemExit(f"{run}: cannot read metrics ({e})") from None
    out = {}
    for line in lines:
        if line.strip():
            m = json.loads(line)
            out[m["episodes"]] = {k: v for k, v in m.items() if k not in CLOCK}
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path)
    args = ap.parse_args()
    a, b = evaluations(args.a), evaluations(args.b)
    common = sorted(set(a) & set(b))
    if not common:
        print("no evaluation at the same episode count in both runs")
        return 1
    identical = 0
    for ep in common:
        fields = sorted(k for k in a[ep].keys() | b[ep].keys() if a[ep].get(k) != b[ep].get(k))
        identical += not fields
        print(f"episodes {ep}: " + ("identical" if not fields else "differ in " + ", ".join(fields)))
    print(f"{identical} of {len(common)} common evaluations identical")
    return 0 if identical == len(common) else 1


if __name__ == "__main__":
    sys.exit(main())
