"""Two agents on the same episodes: the lab's Compare > Evaluate, from the command line.

    python bench/compare_agents.py checkpoints/push-obj-futureactual \
        checkpoints/push-objgrip-futureactual --episodes 100 --seed 123

Episode k starts from `reset(seed=seed + k)` for both agents, so they face the same
start states and goals; prints one JSON object with each agent's coarse success and
interval, and the paired counts with McNemar's two-sided exact p, as the lab's table says them.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from agent.policy import load_policy
from agent.stats import mcnemar_p, paired_counts
from app.compare import evaluate_pair


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("a", type=Path)
    p.add_argument("b", type=Path)
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=123)
    args = p.parse_args()
    ra, rb = evaluate_pair(load_policy(args.a), load_policy(args.b), args.episodes, args.seed, lambda f: None)
    a_only, b_only = paired_counts(ra["successes"], rb["successes"])
    out = {str(d): {k: v for k, v in r.items() if k != "successes"} for d, r in ((args.a, ra), (args.b, rb))}
    p_value = mcnemar_p(a_only, b_only, two_sided=True)
    out["paired"] = {"a_only": a_only, "b_only": b_only, "mcnemar_p": p_value}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
