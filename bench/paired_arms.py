"""Two arms of a sweep, seed by seed: does A beat B, or do the seeds not separate them?

    python bench/paired_arms.py --key slide-epsilon --episodes 100 --seed 123 \
        --a runs/fig3-slide-long/slide-obj-0.03-futureactual-s{0,1,2,3,4} \
        --b runs/fig3-slide-long/slide-obj-futureactual-s{0,1,2,3,4}

Each run's final checkpoint plays the same fresh episodes of the unmodified env (episode k
from `reset(seed + k)`), so the A and B runs of one training seed pair episode by episode,
and the training seeds pair the runs. Two tests, because they answer different questions:

- the paper's claim is about the method (train it again, and A comes out ahead), so its
  unit is the training seed: an exact sign-flip test of the mean per-seed difference,
  one-sided (A > B). With 5 seeds its smallest p is 1/32, reached only when A is ahead on
  every seed; that is what "separates" means here (p <= 0.05);
- McNemar's exact test on the pooled episodes asks only whether these trained agents differ
  on these episodes, which many episodes can show even when a new seed might reverse it.

The curve column is the mean 24-episode test success over each run's last 1,000 training
episodes: other episodes than the fresh ones, from the training log.
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from agent import rundir  # noqa: E402
from agent.evaluate import evaluate_policy  # noqa: E402
from agent.policy import load_policy  # noqa: E402
from app.plot import run_label  # noqa: E402
from bench.results import publish  # noqa: E402

LATE = 1000  # the curve column's window: the last this many training episodes
SEPARATES_AT = 0.05


def sign_flip_p(diffs: list[float]) -> float:
    """One-sided exact p of mean(diffs) under "A and B are exchangeable within a seed"."""
    d = np.asarray(diffs, dtype=np.float64)
    if d.size > 20:
        raise ValueError("exact enumeration of sign flips is for at most 20 pairs")
    observed = d.mean()
    flips = np.array(list(itertools.product((1.0, -1.0), repeat=d.size)))
    return float(np.mean((flips * d).mean(axis=1) >= observed - 1e-12))


def mcnemar_p(a_only: int, b_only: int) -> float:
    """One-sided exact p of `a_only` or more wins for A among the discordant episode pairs."""
    n = a_only + b_only
    return sum(math.comb(n, k) for k in range(a_only, n + 1)) / 2**n if n else 1.0


def late_mean(run: Path, window: int = LATE) -> float:
    lines = rundir.read_metrics(run / rundir.METRICS)
    end = lines[-1]["episodes"]
    return float(np.mean([m["test_success"] for m in lines if m["episodes"] > end - window]))


def _finished(run: Path) -> dict:
    """The run's config; a run still growing is refused (its agent is not the arm's)."""
    progress = rundir.read_json_object(run / rundir.PROGRESS)
    if progress.get("status") != rundir.DONE:
        raise SystemExit(
            f"{run}: not finished ({progress.get('episodes')} episodes, {progress.get('status')})"
        )
    return rundir.read_json_object(run / rundir.CONFIG)


def by_seed(runs: list[Path]) -> tuple[str, dict[int, Path]]:
    configs = {run: _finished(run) for run in runs}
    labels = {run_label(c) for c in configs.values()}
    if len(labels) != 1:
        raise SystemExit(f"an arm's runs must share one configuration, got {sorted(labels)}")
    return labels.pop(), {int(c["seed"]): run for run, c in configs.items()}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--a", type=Path, nargs="+", required=True, help="arm A's runs, one per seed")
    p.add_argument("--b", type=Path, nargs="+", required=True, help="arm B's runs, the same seeds")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=123)
    p.add_argument("--key", required=True, help="the RESULTS.md block to write (bench:KEY)")
    p.add_argument("--no-write", action="store_true")
    args = p.parse_args()
    (label_a, a), (label_b, b) = by_seed(args.a), by_seed(args.b)
    if sorted(a) != sorted(b):
        raise SystemExit(f"the arms have different seeds: {sorted(a)} and {sorted(b)}")
    rows, diffs, late_diffs, a_only, b_only = [], [], [], 0, 0
    for s in sorted(a):
        ra, rb = (
            evaluate_policy(load_policy(r[s]), args.episodes, args.seed, per_episode=True) for r in (a, b)
        )
        sa, sb = np.array(ra["successes"]), np.array(rb["successes"])
        a_only, b_only = a_only + int(np.sum(sa & ~sb)), b_only + int(np.sum(sb & ~sa))
        la, lb = late_mean(a[s]), late_mean(b[s])
        diffs.append(sa.mean() - sb.mean())
        late_diffs.append(la - lb)
        fresh = f"{sa.mean():.2f} | {sb.mean():.2f} | {diffs[-1]:+.2f}"
        rows.append(f"| {s} | {fresh} | {la:.2f} | {lb:.2f} | {late_diffs[-1]:+.2f} |")
        print(rows[-1], flush=True)
    p_seeds, p_late, p_episodes = sign_flip_p(diffs), sign_flip_p(late_diffs), mcnemar_p(a_only, b_only)
    n = len(diffs)
    verdict = (
        f"**A separates from B** (p = {p_seeds:.3f} over {n} seeds)"
        if p_seeds <= SEPARATES_AT
        else f"**the seeds do not separate A from B** (p = {p_seeds:.3f} over {n} seeds; A ahead on "
        f"{sum(d > 0 for d in diffs)} of {n})"
    )
    lines = [
        f"Command: `python bench/paired_arms.py --key {args.key} --episodes {args.episodes} "
        f"--seed {args.seed} --a {' '.join(map(str, args.a))} --b {' '.join(map(str, args.b))}`. "
        f"A = {label_a}, B = {label_b}; each final agent on {args.episodes} fresh episodes of the "
        f"unmodified env (the same episodes for A and B); curve = mean 24-episode test success "
        f"over the last {LATE:,} training episodes.",
        "",
        "| seed | A fresh | B fresh | A - B | A curve | B curve | A - B (curve) |",
        "|---|---|---|---|---|---|---|",
        *rows,
        "",
        f"- Fresh episodes: mean A - B {np.mean(diffs):+.3f}; one-sided sign-flip p over seeds "
        f"{p_seeds:.3f}. Pooled episodes: A alone succeeded on {a_only}, B alone on {b_only} "
        f"(McNemar one-sided p {p_episodes:.3g}: these trained agents, not the method).",
        f"- Curve: mean A - B {np.mean(late_diffs):+.3f}; sign-flip p over seeds {p_late:.3f}.",
        f"- Verdict (A separates when the seed test gives p <= {SEPARATES_AT}): {verdict}.",
    ]
    publish(args.key, f"Paired arms: {label_a} vs {label_b}", lines, not args.no_write)


if __name__ == "__main__":
    main()
