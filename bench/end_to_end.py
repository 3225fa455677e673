"""Wall-clock minutes to 0.9 coarse test success on FetchPush (OBJGRIP, futureactual), or `--env`.

    .venv/bin/python bench/end_to_end.py --preset cpu --seeds 0 1     # ~25 minutes here
    .venv/bin/python bench/end_to_end.py --preset cpu --seeds 0 --overlap --threads 1
    .venv/bin/python bench/end_to_end.py --preset paper --seeds 0 --minutes 45
    .venv/bin/python bench/end_to_end.py --set batch_size=2048 --set transitions_per_update=4 --no-write
    .venv/bin/python bench/end_to_end.py --env pickandplace --seeds 20 --minutes 45 --no-write
    .venv/bin/python bench/end_to_end.py --summarize-only             # table + plot from runs/e2e

Each seed trains alone (run it on an otherwise idle machine) into
`runs/e2e/<preset>-s<seed>` (`<env>-<preset>-s<seed>` outside Push). A 24-episode
evaluation at or above the target passes an agent of 0.8 about one time in nine, so each
such hit is confirmed by a 100-episode evaluation on seeds of its own (`confirm.jsonl`);
the run stops at the first confirmed hit, or at the first evaluation past `--minutes` of
its own wall time. Minutes are the run's own `wall_s` at that evaluation: collection,
learning and the 24-episode evaluations, not process start-up or the confirmations
(measurement, not training). A Stable-Baselines3 baseline from `bench/sb3_baseline.py`
(its own venv) is added to the table and plot when its `runs/e2e/sb3-s*/metrics.jsonl`
exist. `--set` tries another configuration (its runs are named after the overrides);
`--no-write` prints the table of every run under `runs/e2e` instead of rewriting
docs/RESULTS.md's block and plot.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from agent.config import TrainConfig, preset  # noqa: E402
from agent.train import Trainer  # noqa: E402
from app.cli_train import OVERRIDABLE, field_type  # noqa: E402
from app.plot import save_figure  # noqa: E402
from bench.results import write_block  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
RUNS = ROOT / "runs" / "e2e"
PNG = ROOT / "docs" / "end-to-end-push-confirmed.png"


ENVS = ("push", "pickandplace", "slide", "pushandreach")  # the tasks with an OBJGRIP space
CONFIRM = "confirm.jsonl"
CONFIRM_EPISODES = 100
# Far from the training evaluations' seeds (agent.train.EVAL_SEED_BASE + 24 per evaluation)
# and the training envs' first resets (seed * 10_000 + env) for any seed below 200,000.
CONFIRM_SEED_BASE = 2_000_000_011


class Reached(Exception):
    """The target success was reached and confirmed: stop (the checkpoint is already saved)."""


def train_to_target(
    cfg: TrainConfig,
    run: Path,
    target: float,
    minutes: float,
    on_eval: Callable[[dict], None] | None = None,
    confirm_seed_base: int = CONFIRM_SEED_BASE,
) -> dict | None:
    """Train until a 24-episode hit at `target` holds on 100 fresh episodes, or `minutes` of wall.

    Returns the metrics line of the 24-episode evaluation whose hit the 100 episodes
    confirmed, or None. `on_eval` sees each new evaluation line first (the preset search
    reports to Optuna there, and may raise to prune); the search confirms on seeds of its
    own, so the check of its winner here plays episodes no trial was selected on.
    """
    run.mkdir(parents=True, exist_ok=True)
    (run / CONFIRM).touch()  # present from the start: "no line" means "no hit confirmed yet"
    seen = 0
    hit: dict | None = None

    def stop(t: Trainer, last: dict) -> None:
        nonlocal seen, hit
        if not last or last["episodes"] <= seen:
            return
        seen = last["episodes"]
        if on_eval is not None:
            on_eval(last)
        if last["test_success"] >= target:
            ev = t.evaluate(CONFIRM_EPISODES, confirm_seed_base + CONFIRM_EPISODES * t.evals)
            line = {"episodes": last["episodes"], "wall_s": last["wall_s"], "success": ev["success_rate"]}
            with open(run / CONFIRM, "a") as f:
                f.write(json.dumps(line) + "\n")
            print(f"{run.name}: {last['episodes']} episodes, confirmed {ev['success_rate']:.2f}", flush=True)
            if ev["success_rate"] >= target:
                hit = last
                raise Reached
        if last["wall_s"] >= minutes * 60:
            raise Reached

    try:
        Trainer(cfg, run).run(progress=stop)
    except Reached:
        pass
    return hit


def train(
    preset_name: str, env: str, seed: int, episodes: int, target: float, minutes: float, overrides: dict
) -> None:
    cfg = preset(
        preset_name, env, goal="objgrip", relabel="futureactual", seed=seed, episodes=episodes, **overrides
    )
    tag = "".join(f"-{k}{'' if v is True else v}" for k, v in sorted(overrides.items()))
    where = "" if env == "push" else f"{env}-"  # Push runs keep the names they had before --env
    run = RUNS / f"{where}{preset_name}{tag}-s{seed}"
    if (run / "metrics.jsonl").exists():
        print(f"{run}: exists, skipped (delete it to rerun)")
        return
    train_to_target(cfg, run, target, minutes)
    print(f"{run}: done", flush=True)


def curves() -> dict[str, list[dict]]:
    out = {}
    for f in sorted(RUNS.glob("*/metrics.jsonl")):
        out[f.parent.name] = [json.loads(x) for x in f.read_text().splitlines() if x.strip()]
    return out


def confirmations(name: str) -> list[dict] | None:
    """The run's 100-episode confirmations, or None for a run made before they existed."""
    f = RUNS / name / CONFIRM
    return [json.loads(x) for x in f.read_text().splitlines() if x.strip()] if f.exists() else None


def first_reach(lines: list[dict], target: float, confirmed: list[dict] | None) -> dict | None:
    """The first evaluation at the target whose 100-episode confirmation held too."""
    if confirmed is None:
        return None
    ok = {c["episodes"] for c in confirmed if c["success"] >= target}
    return next((m for m in lines if m["episodes"] in ok), None)


def summarize(target: float, write: bool = True) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    others = tuple(f"{e}-" for e in ENVS if e != "push")
    runs = {n: lines for n, lines in curves().items() if not (write and n.startswith(others))}
    if not runs:
        print(f"no runs under {RUNS}")
        return
    fig, (ax, ax_ep) = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    rows = []
    for name, lines in runs.items():
        label = name + (" (SB3 DDPG+HER, coarse goal)" if name.startswith("sb3") else " (OBJGRIP-fa)")
        ax.plot(
            [m["wall_s"] / 60 for m in lines], [m["test_success"] for m in lines], marker=".", label=label
        )
        ax_ep.plot(
            [m["episodes"] for m in lines], [m["test_success"] for m in lines], marker=".", label=label
        )
        confirmed = confirmations(name)
        hit = first_reach(lines, target, confirmed)
        last = lines[-1]
        tried = ", ".join(f"{c['success']:.2f}@{c['episodes']}" for c in confirmed or [])
        if hit:
            minutes = hit["wall_s"] / 60
            rows.append(f"| {name} | {minutes:.1f} | {hit['episodes']} | {hit['env_steps']} | {tried} |")
        elif confirmed is None:  # SB3's baseline, or a run made before confirmations
            old = next((m for m in lines if m["test_success"] >= target), None)
            seen = f"{old['wall_s'] / 60:.1f} min (24 episodes only)" if old else "not reached"
            rows.append(f"| {name} | unconfirmed: {seen} | - | - | not confirmed by this bench |")
        else:
            rows.append(
                f"| {name} | not confirmed in {last['wall_s'] / 60:.1f} (best 24-episode "
                f"{max(m['test_success'] for m in lines):.2f}) | - ({last['episodes']} run) | - | {tried} |"
            )
    for a in (ax, ax_ep):
        a.axhline(target, color="grey", lw=0.8, ls="--")
    ax.set_xlabel("wall-clock minutes (this machine)")
    ax_ep.set_xlabel("training episodes")
    ax.set_ylabel("coarse test success (24 episodes)")
    ax_ep.legend(fontsize=8)
    fig.suptitle("FetchPush: success against wall-clock time and episodes")
    fig.tight_layout()
    table = [
        f"| run | minutes to {target} (confirmed on {CONFIRM_EPISODES} episodes) | episodes | env steps "
        f"| confirmations (success@episodes) |",
        "|---|---|---|---|---|",
        *rows,
    ]
    if not write:
        plt.close(fig)
        print("\n".join(table))
        return
    save_figure(fig, PNG, dpi=110)
    lines = [
        "Commands: `.venv/bin/python bench/end_to_end.py --preset cpu --seeds 10 11 12 --episodes 3000`, "
        "then `.venv/bin/python bench/end_to_end.py --summarize-only` "
        f"({time.strftime('%Y-%m-%d')}, {platform.processor() or platform.machine()}; what else ran "
        "on the machine is said below). Every row's hit is confirmed on 100 fresh episodes.",
        "",
        f"![success against wall-clock]({PNG.name})",
        "",
        *table,
    ]
    write_block("end-to-end-confirmed", "End to end, confirmed: minutes to 0.9 on FetchPush", lines)


def parse_set(item: str) -> tuple[str, object]:
    """`FIELD=VALUE`, typed and checked as `protoge train --FIELD VALUE` would be."""
    name, sep, value = item.partition("=")
    fields = {f.name: f for f in OVERRIDABLE}
    if not sep or name not in fields:
        raise SystemExit(f"--set {item!r}: expected FIELD=VALUE with FIELD one of {sorted(fields)}")
    try:
        return name, field_type(fields[name])(value)
    except (ValueError, argparse.ArgumentTypeError):
        raise SystemExit(f"--set {item!r}: {value!r} is not a valid {fields[name].type}") from None


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", default="cpu")
    ap.add_argument(
        "--env",
        choices=ENVS,
        default="push",
        help="the task; a run outside Push is named after it and needs --no-write (the block is Push's)",
    )
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--episodes", type=int, default=2000, help="budget per seed if the target is not reached")
    ap.add_argument("--target", type=float, default=0.9)
    ap.add_argument("--minutes", type=float, default=float("inf"), help="wall-clock budget per seed")
    ap.add_argument("--overlap", action="store_true", help="collector thread beside the learner")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: the preset's)")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a TrainConfig field of the preset (repeatable), e.g. --set batch_size=2048",
    )
    ap.add_argument("--summarize-only", action="store_true")
    ap.add_argument("--no-write", action="store_true", help="print the table; leave RESULTS.md and the PNG")
    args = ap.parse_args()
    if args.env != "push" and not (args.no_write or args.summarize_only):
        ap.error(f"--env {args.env} needs --no-write: RESULTS.md's block and plot are FetchPush's")
    overrides: dict = dict(parse_set(item) for item in args.set)
    if args.overlap:
        overrides["overlap"] = True
    if args.threads is not None:
        overrides["threads"] = args.threads
    if not args.summarize_only:
        for seed in args.seeds:
            train(args.preset, args.env, seed, args.episodes, args.target, args.minutes, overrides)
    summarize(args.target, write=not args.no_write)


if __name__ == "__main__":
    main()
