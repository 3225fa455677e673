"""Two arms of a sweep, seed by seed: does A beat B, or do the seeds not separate them?

    python bench/paired_arms.py --key slide-epsilon --episodes 100 --seed 123 \
        --a runs/fig3-slide-long/slide-obj-0.03-futureactual-s{0,1,2,3,4} \
        --b runs/fig3-slide-long/slide-obj-futureactual-s{0,1,2,3,4}

The training seeds pair the runs. The i-th pair's two final checkpoints play the same
`episodes` fresh episodes of the unmodified env (episode k from `reset(seed + i * episodes
+ k)`), so they also pair episode by episode, and each pair has episodes of its own (a
hard episode shared by all pairs would count once per pair in the pooled test). Two
tests, because they answer different questions:

- the paper's claim is about the method (train it again, and A comes out ahead), so its
  unit is the training seed: an exact sign-flip test of the mean per-seed difference,
  one-sided (A > B). With n seeds its smallest p is 2**-n, reached only when A is ahead on
  every seed: 5 seeds are the fewest that can separate at p <= 0.05 (what "separates"
  means here);
- McNemar's exact test on the pooled episodes asks only whether these trained agents differ
  on these episodes, which many episodes can show even when a new seed might reverse it.

The curve column is the mean test success (the runs' own evaluations during training) over
each run's last 1,000 training episodes: other episodes than the fresh ones.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from agent import rundir  # noqa: E402
from agent.config import EXECUTION_FIELDS  # noqa: E402
from agent.evaluate import evaluate_policy  # noqa: E402
from agent.policy import load_policy  # noqa: E402
from agent.stats import mcnemar_p, paired_counts, sign_flip_p  # noqa: E402
from app.plot import run_label  # noqa: E402
from bench.results import publish  # noqa: E402

LATE = 1000  # the curve column's window: the last this many training episodes
SEPARATES_AT = 0.05
#: What may differ between the runs of one arm: the seed is the pairing, the rest is how
#: fast a run computed, or notes.
PER_RUN = ("seed", "extra", *EXECUTION_FIELDS)


def late_mean(run: Path, window: int = LATE) -> float:
    """The level a run had settled at, from its training log: one final agent on 100
    episodes is one draw, the last evaluations are several more."""
    lines = rundir.read_metrics(run / rundir.METRICS)
    end = lines[-1]["episodes"]
    return float(np.mean([m["test_success"] for m in lines if m["episodes"] > end - window]))


def by_seed(runs: list[Path]) -> tuple[dict[str, Any], dict[int, Path]]:
    """(the arm's shared config, seed -> run). An arm is one configuration, finished, once per
    seed, or it is refused: a run still growing is not the arm's agent yet."""
    configs: dict[int, dict[str, Any]] = {}
    seeds: dict[int, Path] = {}
    for run in runs:
        progress = rundir.read_progress(run)
        if not progress.finished():
            raise ValueError(f"{run}: not finished ({progress.status or 'no record'}, {progress.how_far()})")
        config = rundir.read_json_object(run / rundir.CONFIG)
        seed = config.get("seed")
        if not isinstance(seed, int):
            raise ValueError(f"{run}: config.json has no integer seed")
        if seed in seeds:
            raise ValueError(f"{run} and {seeds[seed]} are both seed {seed} of one arm")
        configs[seed], seeds[seed] = {k: v for k, v in config.items() if k not in PER_RUN}, run
    first = next(iter(configs.values()))
    for seed, c in configs.items():
        differ = sorted(k for k in c.keys() | first.keys() if c.get(k) != first.get(k))
        if differ:
            raise ValueError(f"{seeds[seed]} differs from {runs[0]} in {', '.join(differ)}: not one arm")
    return first, seeds


def pair(a: dict[str, Any], b: dict[str, Any]) -> None:
    """Two arms pair when their runs share the seeds and the env (so the same episodes)."""
    if a["env"] != b["env"]:
        raise ValueError(f"the arms train different envs ({a['env']}, {b['env']}): no common episodes")


def main() -> None:
    """Evaluate each pair, print its row as it comes, then the tests and the verdict."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--a", type=Path, nargs="+", required=True, help="arm A's runs, one per seed")
    p.add_argument("--b", type=Path, nargs="+", required=True, help="arm B's runs, the same seeds")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=123)
    p.add_argument("--key", required=True, help="the RESULTS.md block to write (bench:KEY)")
    p.add_argument("--no-write", action="store_true")
    args = p.parse_args()
    try:
        (config_a, a), (config_b, b) = by_seed(args.a), by_seed(args.b)
        pair(config_a, config_b)
        if sorted(a) != sorted(b):
            raise ValueError(f"the arms have different seeds: {sorted(a)} and {sorted(b)}")
    except ValueError as e:
        raise SystemExit(f"error: {e}") from None
    label_a, label_b = run_label(config_a), run_label(config_b)
    if config_a.get("amp") != config_b.get("amp"):  # as a figure names them: a bf16 arm against fp32
        label_a, label_b = (
            f"{label} [amp={c.get('amp', 'none')}]" for label, c in ((label_a, config_a), (label_b, config_b))
        )
    rows, diffs, late_diffs, a_only, b_only = [], [], [], 0, 0
    for i, s in enumerate(sorted(a)):
        first = args.seed + i * args.episodes  # this pair's own episodes, the same for A and B
        ra, rb = (evaluate_policy(load_policy(r[s]), args.episodes, first, per_episode=True) for r in (a, b))
        sa, sb = np.array(ra["successes"]), np.array(rb["successes"])
        only = paired_counts(sa, sb)
        a_only, b_only = a_only + only[0], b_only + only[1]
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
        else f"**the seeds do not separate A from B** (p = {p_seeds:.3f} over {n} seeds, where the "
        f"smallest possible is {2.0**-n:.3f}; A ahead on {sum(d > 0 for d in diffs)} of {n})"
    )
    tests = "/".join(sorted({str(c.get("eval_episodes")) for c in (config_a, config_b)}))
    lines = [
        f"Command: `python bench/paired_arms.py --key {args.key} --episodes {args.episodes} "
        f"--seed {args.seed} --a {' '.join(map(str, args.a))} --b {' '.join(map(str, args.b))}`. "
        f"A = {label_a}, B = {label_b}; each final agent on {args.episodes} fresh episodes of the "
        f"unmodified env (the pair of the i-th seed on episodes from {args.seed} + i * {args.episodes}, "
        f"the same for A and B); curve = mean {tests}-episode test success over the last {LATE:,} "
        "training episodes.",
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
