"""A preset found by search: Optuna over the `cpu` preset's fields, minimizing wall minutes to 0.9.

    .venv/bin/python bench/search.py --trials 6 --trial-minutes 15     # one core, ~90 minutes
    .venv/bin/python bench/search.py --summarize-only                   # table + log into docs/

The method stays the paper's (DDPG + HER, OBJGRIP, futureactual, bf16 learner, one torch
thread); the search moves only the knobs a user of the `cpu` preset would: learning rates,
batch, update ratio, width and depth, parallel envs, target updates, exploration and
warm-up. Each trial trains Push on a seed of its own (`SEARCH_SEED_BASE` + trial number, far
from the seeds that check the winner) under `bench/end_to_end.py`'s rule: a 24-episode
evaluation at 0.9, confirmed on 100 fresh episodes. The value to minimize is the run's own
wall minutes at the confirmed hit; a trial that runs out of `--trial-minutes` is censored at
`censored_minutes` (the cap, plus the cap again scaled by how far its best evaluation fell
short), so a near miss still ranks above a run that learned nothing. Trials are pruned by
the median rule on their best success at each whole wall minute.

The study lives in `runs/search/study.db` (SQLite), so a search stopped with the sitting
continues with the next call: a trial killed mid-run misses its heartbeat, is marked failed
and is retried from scratch with the same parameters (a resumed trial's wall minutes would
not be one run's). Trial 0 is the `cpu` preset itself, so the log holds its baseline measured
the same way. Trials run one at a time, in separate processes' time slots on a shared
machine: packs are not used, as a pack of 4 trains at 0.3-0.5x separate runs here (RESULTS
"Packed runs"), and the value is only as fair as the machine was quiet (the log says what
else ran).
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from agent.config import preset  # noqa: E402
from bench.end_to_end import train_to_target  # noqa: E402
from bench.results import write_block  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
RUNS = ROOT / "runs" / "search"
LOG = ROOT / "docs" / "preset-search.jsonl"
STUDY = "cpu-preset-push-0.9"
TARGET = 0.9
#: Trial seeds: trial n trains seed SEARCH_SEED_BASE + n. The winner is checked on seeds
#: below 1,000 (bench/end_to_end.py), which no trial uses.
SEARCH_SEED_BASE = 50_000
FIXED = dict(env="push", goal="objgrip", relabel="futureactual", amp="bf16", threads=1)


def suggest(trial: Any) -> dict[str, Any]:
    """The searched fields and their ranges; each range holds the `cpu` preset's own value."""
    return dict(
        lr_actor=trial.suggest_float("lr_actor", 2e-4, 4e-3, log=True),
        lr_critic=trial.suggest_float("lr_critic", 2e-4, 4e-3, log=True),
        batch_size=trial.suggest_categorical("batch_size", [256, 512, 1024, 2048]),
        transitions_per_update=trial.suggest_categorical("transitions_per_update", [1.0, 2.0, 4.0, 8.0]),
        hidden=trial.suggest_categorical("hidden", [128, 192, 256, 384]),
        layers=trial.suggest_int("layers", 2, 3),
        n_envs=trial.suggest_categorical("n_envs", [2, 4, 8, 12]),
        target_every=trial.suggest_categorical("target_every", [10, 20, 40, 80]),
        polyak=trial.suggest_float("polyak", 0.01, 0.2, log=True),
        noise=trial.suggest_float("noise", 0.05, 0.3),
        epsilon=trial.suggest_float("epsilon", 0.0, 0.4),
        warmup_transitions=trial.suggest_categorical("warmup_transitions", [500, 1000, 2000, 5000]),
    )


SEARCHED = (
    "lr_actor",
    "lr_critic",
    "batch_size",
    "transitions_per_update",
    "hidden",
    "layers",
    "n_envs",
    "target_every",
    "polyak",
    "noise",
    "epsilon",
    "warmup_transitions",
)


def baseline_params() -> dict[str, Any]:
    """The `cpu` preset's values of the searched fields (enqueued as trial 0)."""
    cfg = preset("cpu", "push")
    return {name: getattr(cfg, name) for name in SEARCHED}


def censored_minutes(hit_minutes: float | None, best_success: float, cap_minutes: float) -> float:
    """The value of a trial: its minutes to the confirmed target, else the cap plus its shortfall.

    A censored trial is always worse than any that hit within the cap, and among censored
    trials the one whose best evaluation came closer ranks first.
    """
    if hit_minutes is not None:
        return hit_minutes
    shortfall = max(0.0, TARGET - best_success) / TARGET
    return cap_minutes * (1.0 + shortfall)


def objective(trial: Any, runs: Path, cap_minutes: float, episodes: int) -> float:
    import optuna

    params = suggest(trial)
    seed = SEARCH_SEED_BASE + trial.number
    cfg = preset("cpu", seed=seed, episodes=episodes, **FIXED, **params)
    run = runs / f"trial-{trial.number:04d}"
    shutil.rmtree(run, ignore_errors=True)  # a retried trial starts from scratch
    trial.set_user_attr("seed", seed)
    best = 0.0
    reported = -1

    def on_eval(line: dict) -> None:
        nonlocal best, reported
        best = max(best, line["test_success"])
        trial.set_user_attr("wall_minutes", line["wall_s"] / 60)
        minute = int(line["wall_s"] // 60)
        if minute > reported:
            reported = minute
            trial.report(-best, minute)
            if trial.should_prune():
                trial.set_user_attr("best_success", best)
                raise optuna.TrialPruned(f"best {best:.2f} by minute {minute}")

    t0 = time.time()
    hit = train_to_target(cfg, run, TARGET, cap_minutes, on_eval=on_eval)
    hit_minutes = hit["wall_s"] / 60 if hit else None
    trial.set_user_attr("best_success", best)
    trial.set_user_attr("hit_episodes", hit["episodes"] if hit else None)
    trial.set_user_attr("process_minutes", (time.time() - t0) / 60)
    return censored_minutes(hit_minutes, best, cap_minutes)


def study(storage_path: Path, seed: int):
    import optuna

    storage_path.parent.mkdir(parents=True, exist_ok=True)
    storage = optuna.storages.RDBStorage(
        f"sqlite:///{storage_path}",
        heartbeat_interval=60,
        grace_period=180,
        heartbeat_stale_trial_callback=optuna.storages.RetryFailedTrialCallback(max_retry=1),
    )
    s = optuna.create_study(
        storage=storage,
        study_name=STUDY,
        direction="minimize",
        load_if_exists=True,
        sampler=optuna.samplers.TPESampler(seed=seed, n_startup_trials=6),
        pruner=optuna.pruners.MedianPruner(n_startup_trials=4, n_warmup_steps=4),
    )
    if not s.trials:
        s.enqueue_trial(baseline_params())  # trial 0: the preset as it is
    return s


def log_rows(s) -> list[dict[str, Any]]:
    """One JSON line per finished trial: what was tried and what came of it."""
    base = baseline_params()
    rows = []
    for t in s.trials:
        if t.state.name == "RUNNING":
            continue
        rows.append(
            {
                "trial": t.number,
                "state": t.state.name,
                "value": t.value,
                **{k: t.user_attrs.get(k) for k in ("seed", "best_success", "hit_episodes", "wall_minutes")},
                "changed": {k: v for k, v in t.params.items() if v != base[k]},
                "params": t.params,
            }
        )
    return rows


def summarize(s, cap_minutes: float) -> None:
    rows = log_rows(s)
    LOG.write_text("".join(json.dumps(r) + "\n" for r in rows))
    done = sorted((r for r in rows if r["value"] is not None), key=lambda r: r["value"])
    table = [
        "| trial | state | value (minutes) | hit at episodes | best 24-ep success | changed from cpu |",
        "|---|---|---|---|---|---|",
    ]
    for r in done + [r for r in rows if r["value"] is None]:
        value = "-" if r["value"] is None else f"{r['value']:.1f}"
        if r["value"] is not None and r["hit_episodes"] is None:
            value += " (censored)"
        changed = ", ".join(f"{k}={_short(v)}" for k, v in sorted(r["changed"].items())) or "(the preset)"
        best = "-" if r["best_success"] is None else f"{r['best_success']:.2f}"
        table.append(
            f"| {r['trial']} | {r['state']} | {value} | {r['hit_episodes'] or '-'} | {best} | {changed} |"
        )
    lines = [
        f"Command: `.venv/bin/python bench/search.py --trials N --trial-minutes {cap_minutes:g}` "
        "(resumes the study in runs/search/study.db), then `--summarize-only` "
        f"({time.strftime('%Y-%m-%d')}, {platform.processor() or platform.machine()}). Log: "
        f"[{LOG.name}]({LOG.name}). A value is wall minutes to a 24-episode 0.9 confirmed on 100 "
        f"episodes; a censored one is the {cap_minutes:g}-minute cap times 1 + the best success's "
        "shortfall from 0.9.",
        "",
        *table,
    ]
    write_block("preset-search", "A preset found by search (cpu, Push to 0.9)", lines)
    print("\n".join(table))


def _short(v: Any) -> str:
    return f"{v:.3g}" if isinstance(v, float) else str(v)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=1, help="trials to run in this call")
    ap.add_argument("--trial-minutes", type=float, default=15.0, help="wall-clock cap per trial")
    ap.add_argument("--episodes", type=int, default=3000, help="episode cap per trial")
    ap.add_argument(
        "--storage", type=Path, default=RUNS / "study.db", help="the study; trial runs go beside it"
    )
    ap.add_argument("--sampler-seed", type=int, default=0)
    ap.add_argument("--summarize-only", action="store_true")
    ap.add_argument("--no-write", action="store_true", help="run trials; leave RESULTS.md and the log")
    args = ap.parse_args()
    s = study(args.storage, args.sampler_seed)
    if not args.summarize_only:
        s.optimize(
            lambda t: objective(t, args.storage.parent, args.trial_minutes, args.episodes),
            n_trials=args.trials,
        )
    if args.no_write:
        for r in log_rows(s):
            print(json.dumps(r))
    else:
        summarize(s, args.trial_minutes)


if __name__ == "__main__":
    main()
