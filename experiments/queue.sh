#!/usr/bin/env bash
# The long Figure 3 queue (RESULTS "Panels still growing"): every spec on one pool of two
# workers, curves already kept in docs/curves counted as done, runs a stop cut off first.
# PickAndPlace comes before Push's last arms (OBJ-fa, ALL-fa): those were measured once
# before session 15 lost their runs, PickAndPlace at length never. Rerun to continue; start
# it detached so it outlives the shell:  nohup experiments/queue.sh >/dev/null 2>&1 &
set -euo pipefail
cd "$(dirname "$0")/.."
mkdir -p runs
exec .venv/bin/protoge sweep experiments/fig3-pickandplace-long.json experiments/fig3-push-long.json \
    experiments/all-push.json --workers 2 --kept docs/curves >> runs/fig3-long-queue.log 2>&1
