"""A preset found by search: Optuna over the `cpu` preset's fields, minimizing wall minutes to 0.9.

    .venv/bin/python bench/search.py --trials 6 --trial-minutes 20     # one core, ~2 hours
    .venv/bin/python bench/search.py --summarize-only                   # table + log into docs/

The method stays the paper's (DDPG + HER, OBJGRIP, futureactual, the preset's precision, one
torch thread); the search moves only the knobs a user of the `cpu` preset would (`RANGES`). Each
trial trains Push on a seed of its own (`SEARCH_SEED_BASE` + trial number; the winner is
then checked with `bench/end_to_end.py` on seeds below 1,000) under end_to_end's rule: a
24-episode evaluation at 0.9, confirmed on 100 fresh episodes, here drawn from a seed range
of the search's own so that the winner's check plays confirmation episodes no trial was
selected on. The value to minimize is the run's own wall minutes at the confirmed hit. A
trial that ends without one (out of `--trial-minutes` or of `--episodes`) is censored:
`censored_minutes` ranks it after every hit within the cap, and near misses before runs that
learned nothing. Trials are pruned by the median rule on their best success at each whole
wall minute, never at an evaluation that reached the target.

The study lives in `runs/search/study.db` (SQLite) and fixes its cap and episode budget when
created, so a search stopped with the sitting continues with the next call: a trial killed
mid-run misses its heartbeat, and the next call marks it failed and retries it with the
same parameters and seed in a fresh run directory (a resumed trial's wall minutes would not
be one run's). Ctrl-C marks a trial failed without a retry. A trial whose training diverges
(`TrainingError`) is marked failed and the search goes on. Trial 0 is the `cpu` preset
itself, so the log holds its baseline measured the same way. Trials run one at a time; packs
are not used, as a pack of 4 trains at 0.3-0.5x separate runs here (RESULTS "Packed runs").
A value is only as fair as the machine was quiet: each trial logs the load average at its
start and end.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from agent.checkpoint import atomic_write_bytes  # noqa: E402
from agent.config import preset  # noqa: E402
from agent.train import TrainingError  # noqa: E402
from bench.end_to_end import train_to_target  # noqa: E402
from bench.results import write_block  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
RUNS = ROOT / "runs" / "search"
LOG = ROOT / "docs" / "preset-search.jsonl"
STUDY = "cpu-preset-push-0.9"
TARGET = 0.9
#: Trial n trains seed SEARCH_SEED_BASE + n: its env resets start at 500,000,000, far from
#: the evaluation seeds (agent.train.EVAL_SEED_BASE) and the winner's check (seeds < 1,000).
SEARCH_SEED_BASE = 50_000
#: The trials' 100-episode confirmations; end_to_end's own start at 2,000,000,011.
SEARCH_CONFIRM_SEED_BASE = 1_500_000_011
#: The precision is the preset's own, by the machine (bf16 only on bf16 units): a trial in
#: emulated bf16 would measure the emulation. It is part of the study's budget (below).
FIXED = dict(env="push", goal="objgrip", relabel="futureactual", threads=1)

#: The searched fields: ("float", low, high, log) or ("choice", options). Each range holds the
#: `cpu` preset's own value, so the preset is a point of the space (trial 0).
RANGES: dict[str, tuple] = {
    "lr_actor": ("float", 2e-4, 4e-3, True),
    "lr_critic": ("float", 2e-4, 4e-3, True),
    "batch_size": ("choice", [256, 512, 1024, 2048]),
    "transitions_per_update": ("choice", [1.0, 2.0, 4.0, 8.0]),
    "hidden": ("choice", [128, 192, 256, 384]),
    "layers": ("choice", [2, 3]),
    "n_envs": ("choice", [2, 4, 8, 12]),
    "target_every": ("choice", [10, 20, 40, 80]),
    "polyak": ("float", 0.01, 0.2, True),
    "noise": ("float", 0.05, 0.3, False),
    "epsilon": ("float", 0.0, 0.4, False),
    "warmup_transitions": ("choice", [500, 1000, 2000, 5000]),
}


def suggest(trial: Any) -> dict[str, Any]:
    out = {}
    for name, spec in RANGES.items():
        if spec[0] == "float":
            out[name] = trial.suggest_float(name, spec[1], spec[2], log=spec[3])
        else:
            out[name] = trial.suggest_categorical(name, spec[1])
    return out


def baseline_params() -> dict[str, Any]:
    """The `cpu` preset's values of the searched fields (enqueued as trial 0)."""
    cfg = preset("cpu", "push")
    return {name: getattr(cfg, name) for name in RANGES}


def censored_minutes(hit_minutes: float | None, best_success: float, cap_minutes: float) -> float:
    """The value of a trial: its minutes to the confirmed target, else the cap plus its shortfall.

    A trial without a hit within the cap ranks after every trial with one, and among those
    the one whose best evaluation came closer ranks first. A hit confirmed at the first
    evaluation past the cap counts as censored with no shortfall.
    """
    if hit_minutes is not None and hit_minutes <= cap_minutes:
        return hit_minutes
    shortfall = 0.0 if hit_minutes is not None else max(0.0, TARGET - best_success) / TARGET
    return cap_minutes * (1.0 + shortfall)


def trial_seed(trial: Any) -> int:
    """A retried trial keeps the seed of the trial it reruns (the retry copies its user attrs)."""
    return trial.user_attrs.get("seed", SEARCH_SEED_BASE + trial.number)


def objective(trial: Any, runs: Path, cap_minutes: float, episodes: int) -> float:
    import optuna

    params = suggest(trial)
    seed = trial_seed(trial)
    cfg = preset("cpu", seed=seed, episodes=episodes, **FIXED, **params)
    run = runs / f"trial-{trial.number:04d}"
    shutil.rmtree(run, ignore_errors=True)  # a study made anew over old trial directories
    trial.set_user_attr("seed", seed)
    trial.set_user_attr("load_at_start", round(os.getloadavg()[0], 2))
    best = 0.0
    reported = -1

    def on_eval(line: dict) -> None:
        nonlocal best, reported
        best = max(best, line["test_success"])
        trial.set_user_attr("wall_minutes", line["wall_s"] / 60)
        minute = int(line["wall_s"] // 60)
        for m in range(reported + 1, minute + 1):  # every minute has a value to compare at
            trial.report(-best, m)
        reported = max(reported, minute)
        if line["test_success"] < TARGET and trial.should_prune():  # a hit goes on to its confirmation
            raise optuna.TrialPruned(f"best {best:.2f} by minute {minute}")

    try:
        hit = train_to_target(cfg, run, TARGET, cap_minutes, on_eval, SEARCH_CONFIRM_SEED_BASE)
    finally:  # pruned or done, the log says how far it got and under what load
        trial.set_user_attr("best_success", best)
        trial.set_user_attr("load_at_end", round(os.getloadavg()[0], 2))
    trial.set_user_attr("hit_episodes", hit["episodes"] if hit else None)
    return censored_minutes(hit["wall_s"] / 60 if hit else None, best, cap_minutes)


def study(storage_path: Path, budget: dict[str, Any] | None, sampler_seed: int = 0):
    """The study at `storage_path`: created with this budget, or reopened if it was made with it.

    `budget` None reopens the study whatever its budget (to summarize it).
    """
    import optuna

    storage_path.parent.mkdir(parents=True, exist_ok=True)
    storage = optuna.storages.RDBStorage(
        f"sqlite:///{storage_path}",
        heartbeat_interval=60,
        grace_period=180,
        heartbeat_stale_trial_callback=optuna.storages.RetryHeartbeatStaleTrialCallback(max_retry=1),
    )
    exists = STUDY in optuna.get_all_study_names(storage)
    if budget is None and not exists:
        raise SystemExit(f"{storage_path}: no study to summarize (run some trials first)")
    s = optuna.create_study(
        storage=storage,
        study_name=STUDY,
        direction="minimize",
        load_if_exists=True,
        pruner=optuna.pruners.MedianPruner(n_startup_trials=4, n_warmup_steps=4),
    )
    # Seeded per call, so a continued search draws new points rather than the last call's.
    s.sampler = optuna.samplers.TPESampler(seed=sampler_seed + len(s.trials), n_startup_trials=6)
    if budget is not None:
        # Studies made before the precision joined the budget (sessions 8-9) were all bf16.
        made = {k: s.user_attrs.get(k, "bf16" if k == "amp" else None) for k in budget}
        if not s.user_attrs:
            for k, v in budget.items():
                s.set_user_attr(k, v)
        elif made != budget:
            raise SystemExit(
                f"{storage_path}: the study was made with {json.dumps(made)}; this call asks "
                f"{json.dumps(budget)}: values under two budgets do not compare"
            )
        s.enqueue_trial(baseline_params(), skip_if_exists=True)  # trial 0: the preset as it is
    return s


def log_rows(s) -> list[dict[str, Any]]:
    """One JSON line per trial that ended: what was tried and what came of it."""
    base = baseline_params()
    keys = ("seed", "best_success", "hit_episodes", "wall_minutes", "load_at_start", "load_at_end")
    return [
        {
            "trial": t.number,
            "state": t.state.name,
            # A pruned trial's stored value is its last report (minus its best success), not minutes.
            "value": t.value if t.state.name == "COMPLETE" else None,
            **{k: t.user_attrs.get(k) for k in keys},
            "changed": {k: v for k, v in t.params.items() if v != base[k]},
            "params": t.params,
        }
        for t in s.trials
        if t.state.name in ("COMPLETE", "PRUNED", "FAIL")
    ]


def summarize(s) -> None:
    rows = log_rows(s)
    atomic_write_bytes(LOG, "".join(json.dumps(r) + "\n" for r in rows).encode("utf-8"))
    cap = s.user_attrs["trial_minutes"]
    done = sorted((r for r in rows if r["value"] is not None), key=lambda r: r["value"])
    table = [
        "| trial | state | value (minutes) | hit at episodes | best 24-ep success | load start/end "
        "| changed from cpu |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in done + [r for r in rows if r["value"] is None]:
        value = "-" if r["value"] is None else f"{r['value']:.1f}"
        if r["value"] is not None and r["hit_episodes"] is None:
            value += " (censored)"
        changed = ", ".join(f"{k}={_short(v)}" for k, v in sorted(r["changed"].items())) or "(the preset)"
        best = "-" if r["best_success"] is None else f"{r['best_success']:.2f}"
        load = f"{r['load_at_start']}/{r['load_at_end']}"
        hit = r["hit_episodes"] or "-"
        table.append(f"| {r['trial']} | {r['state']} | {value} | {hit} | {best} | {load} | {changed} |")
    lines = [
        f"Command: `.venv/bin/python bench/search.py --trials N --trial-minutes {cap:g} --episodes "
        f"{s.user_attrs['episodes']}` (resumes the study in runs/search/study.db), then "
        f"`--summarize-only` ({time.strftime('%Y-%m-%d')}, {platform.processor() or platform.machine()}). "
        f"Log: [{LOG.name}]({LOG.name}). A value is wall minutes to a 24-episode 0.9 confirmed on 100 "
        f"episodes; a censored one is the {cap:g}-minute cap times 1 + the best success's shortfall "
        "from 0.9 (relative).",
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
    ap.add_argument("--trial-minutes", type=float, default=20.0, help="wall-clock cap per trial")
    ap.add_argument("--episodes", type=int, default=3000, help="episode cap per trial")
    ap.add_argument(
        "--storage", type=Path, default=RUNS / "study.db", help="the study; trial runs go beside it"
    )
    ap.add_argument("--sampler-seed", type=int, default=0)
    ap.add_argument("--summarize-only", action="store_true")
    ap.add_argument("--no-write", action="store_true", help="print the log; leave RESULTS.md and docs/")
    args = ap.parse_args()
    # Minutes in bf16 on an AMX CPU and in fp32 elsewhere do not compare: the precision is budget.
    amp = preset("cpu", "push").amp
    budget = (
        None
        if args.summarize_only
        else {"trial_minutes": args.trial_minutes, "episodes": args.episodes, "amp": amp}
    )
    s = study(args.storage, budget, args.sampler_seed)
    if not args.summarize_only:
        runs = args.storage.parent
        s.optimize(
            lambda t: objective(t, runs, args.trial_minutes, args.episodes),
            n_trials=args.trials,
            catch=(TrainingError,),
        )
    if args.no_write:
        for r in log_rows(s):
            print(json.dumps(r))
    else:
        summarize(s)


if __name__ == "__main__":
    main()
