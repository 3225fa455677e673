"""Two agents on the same episodes: the lab's Compare > Evaluate, from the command line.

    python bench/compare_agents.py checkpoints/push-obj-futureactual \
        checkpoints/push-objgrip-futureactual --episodes 100 --seed 123

Episode k starts from `reset(seed=seed + k)` for both agents, so they face the same
start states and goals; prints one JSON object with each agent's coarse success.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from agent.policy import load_policy
from app.compare import evaluate_pair


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("a", type=Path)
    p.add_argument("b", type=Path)
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=123)
    args = p.parse_args()
    ra, rb = evaluate_pair(load_policy(args.a), load_policy(args.b), args.episodes, args.seed, lambda f: None)
    out = {str(args.a): ra, str(args.b): rb}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
