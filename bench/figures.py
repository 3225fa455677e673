"""Plot the reduced Figure 3 / Figure 4 sweeps and write their tables into docs/RESULTS.md.

    .venv/bin/protoge sweep experiments/fig3-push-reduced.json --workers 2
    .venv/bin/protoge sweep experiments/fig3-pickandplace-reduced.json --workers 2
    .venv/bin/protoge sweep experiments/fig3-slide-reduced.json --workers 2
    .venv/bin/protoge sweep experiments/fig3-push-reduced.json \
        experiments/fig4-pushandreach-reduced.json --workers 2     # its sources first
    .venv/bin/protoge sweep experiments/fig4-objgrip.json --workers 2      # 5 seeds, shipped Push source
    .venv/bin/protoge sweep experiments/fig4-all.json --workers 2          # 5 seeds, shipped Push ALL source
    .venv/bin/protoge sweep experiments/fig3-push-long.json --workers 2    # 15 runs; ALL-fa is all-push
    .venv/bin/protoge sweep experiments/fig3-slide-long.json --workers 2   # 16 runs, fa seeds first
    .venv/bin/protoge sweep experiments/fig3-pickandplace-long.json --workers 2  # 18 runs, fa arms first
    .venv/bin/protoge sweep experiments/all-push.json --workers 2          # ALL after the criteria change
    .venv/bin/protoge sweep experiments/all-pickandplace.json --workers 1
    .venv/bin/python bench/figures.py                 # every panel; or name some: ... figures.py fig4-objgrip

Only finished runs are plotted and tabled: a panel that is still growing would otherwise
draw each configuration's mean only as far as its newest seed, and give that seed's
"final" success at whatever episode it had reached. The runs still going are listed under
the table with how far they are.

Each finished run's curve (its config.json, metrics.jsonl and progress.json, a few KB) is
first kept under `docs/curves/<sweep dir>/<run>/`, committed, and the panels are drawn from
there. Run directories live in the gitignored runs/ of one machine, and session 15's machine
came back without them: hours of finished runs then survived only as figures nobody could
redraw. A kept curve is never removed by a later call, so rerunning this script after such a
loss draws the same panels, plus whatever has finished since.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from agent import rundir  # noqa: E402
from agent.checkpoint import atomic_write_bytes  # noqa: E402
from agent.config import EXECUTION_FIELDS  # noqa: E402
from app.plot import expand_runs, plot  # noqa: E402
from bench.results import write_block  # noqa: E402

FIGURES = [
    (
        "fig3",
        ("runs/fig3-push",),
        "docs/fig3-push.png",
        "Figure 3 (reduced): FetchPush, cpu preset",
        "experiments/fig3-push-reduced.json",
    ),
    (
        "fig3-pickandplace",
        ("runs/fig3-pickandplace",),
        "docs/fig3-pickandplace.png",
        "Figure 3 (reduced): FetchPickAndPlace, cpu preset",
        "experiments/fig3-pickandplace-reduced.json",
    ),
    (
        "fig3-slide",
        ("runs/fig3-slide",),
        "docs/fig3-slide-reduced.png",
        "Figure 3 (reduced): FetchSlide, cpu preset",
        "experiments/fig3-slide-reduced.json",
    ),
    (
        "fig4",
        ("runs/fig4-pushandreach",),
        "docs/fig4-pushandreach.png",
        "Figure 4 (reduced): PushAndReach, scratch vs transfer from Push",
        # its transfer sources are fig3-push-reduced's runs: the queue trains those first
        "experiments/fig3-push-reduced.json experiments/fig4-pushandreach-reduced.json",
    ),
    (
        "fig4-objgrip",
        ("runs/fig4-objgrip",),
        "docs/fig4-objgrip.png",
        "Figure 4: PushAndReach OBJGRIP-fa, scratch vs transfer from Push (5 seeds)",
        "experiments/fig4-objgrip.json",
    ),
    (
        "fig4-all",
        ("runs/fig4-all",),
        "docs/fig4-all.png",
        "Figure 4: PushAndReach ALL-fa, scratch vs transfer from Push ALL (5 seeds)",
        "experiments/fig4-all.json",
    ),
    (
        "fig3-push-long",
        ("runs/fig3-push-long", "runs/all-push"),  # ALL-fa's three seeds are all-push.json's runs
        "docs/fig3-push-long.png",
        "Figure 3 at length: FetchPush, 3 seeds, 5,000 episodes",
        "experiments/fig3-push-long.json",
    ),
    (
        "fig3-slide-long",
        ("runs/fig3-slide-long",),
        "docs/fig3-slide-long.png",
        "Figure 3 at length: FetchSlide, OBJ-0.03 vs OBJ-0.05 (fa: 5 seeds, f: 3), 4,000 episodes",
        "experiments/fig3-slide-long.json",
    ),
    (
        "fig3-pickandplace-long",
        ("runs/fig3-pickandplace-long",),
        "docs/fig3-pickandplace-long.png",
        "Figure 3 at length: FetchPickAndPlace, 3 seeds, 5,000 episodes",
        "experiments/fig3-pickandplace-long.json",
    ),
    (
        "all-push",
        ("runs/all-push",),
        "docs/all-push.png",
        "ALL (state-goal) after the criteria change: FetchPush, cpu preset",
        "experiments/all-push.json",
    ),
    (
        "all-pickandplace",
        ("runs/all-pickandplace",),
        "docs/all-pickandplace.png",
        "ALL (state-goal) after the criteria change: FetchPickAndPlace, cpu preset",
        "experiments/all-pickandplace.json",
    ),
]


def fmt(values: list) -> str:
    return ", ".join("-" if v is None else str(v) for v in values)


def growth(run: Path) -> tuple[bool, str]:
    """(finished, how far: "1,704 of 4,000 episodes"), from the run's progress.json.

    A run stopped with its session still says "running" (its process is gone): it is
    unfinished all the same, and its sweep continues it, as it does a cancelled one (a
    session's stop cancels its runs). One that failed says so: it needs a look first.
    """
    progress = rundir.read_progress(run)
    far = progress.how_far()
    if progress.status == rundir.FAILED:
        far = f"failed at {far}"
    return progress.finished(), far


CURVES = ROOT / "docs" / "curves"
CURVE_FILES = (rundir.CONFIG, rundir.METRICS, rundir.PROGRESS)


#: Config fields a kept curve may differ in from the run that replaces it: a grown run has a
#: larger budget, and a resumed one may have computed on other threads.
REPLACEABLE = ("episodes", *EXECUTION_FIELDS)


def keep_curve(run: Path, dest: Path) -> str:
    """Keep a finished run's curve in `dest`: "kept", "same" (already kept), "unfinished", or
    "another config" (a kept curve of another configuration under this name stays).

    All files are read before any is written, through the run-dir reader (regular files
    only: a run dir is anyone's, and docs/ is committed). "Finished" is judged on the
    progress.json read here, and it must read the same after the other files: a sweep may
    resume the run at any moment. A kept curve is replaced only by its own run grown further:
    its old progress.json goes first and the new one comes last, so a crash between never
    leaves a curve that reads finished with another run's files.
    """
    progress = rundir.read_progress(run)
    if not progress.finished():  # a run not started has no metrics.jsonl yet
        return "unfinished"
    files = {name: rundir.read_regular(run / name, rundir.MAX_METRICS_BYTES) for name in CURVE_FILES}
    if rundir.json_object(files[rundir.PROGRESS], rundir.PROGRESS) != progress.record:
        return "unfinished"  # resumed while we read
    if all((dest / name).is_file() and (dest / name).read_bytes() == data for name, data in files.items()):
        return "same"
    if (dest / rundir.CONFIG).is_file():
        old = rundir.json_object((dest / rundir.CONFIG).read_bytes(), rundir.CONFIG)
        new = rundir.json_object(files[rundir.CONFIG], rundir.CONFIG)
        if {k: v for k, v in old.items() if k not in REPLACEABLE} != {
            k: v for k, v in new.items() if k not in REPLACEABLE
        }:
            return "another config"
    (dest / rundir.PROGRESS).unlink(missing_ok=True)
    for name, data in files.items():  # progress.json last
        atomic_write_bytes(dest / name, data)
    return "kept"


def kept_runs(
    sources: tuple[str, ...], curves: Path = CURVES, root: Path = ROOT
) -> tuple[list[Path], list[Path]]:
    """(the kept curves of a panel's runs, its unfinished runs that have none yet).

    Every finished run under `sources` (sweep output dirs relative to `root`, kept under
    their last name, as `protoge sweep --kept` looks for them) is kept first; a run being
    trained again under a name that already has a kept curve (a rerun after a lost machine)
    stays drawn from its kept curve until the rerun finishes.
    """
    unfinished = []
    for source in dict.fromkeys(sources):
        for run in expand_runs([root / source]):
            dest = curves / Path(source).name / run.name
            outcome = keep_curve(run, dest)
            if outcome == "another config":
                print(f"warning: {run} is not the run kept in {dest} (another config); the kept one stays")
            elif outcome == "unfinished" and not (dest / rundir.CONFIG).is_file():
                unfinished.append(run)
    kept = expand_runs(list(dict.fromkeys(curves / Path(s).name for s in sources)))
    return [d for d in kept if growth(d)[0]], unfinished


def precisions(runs: list[Path]) -> dict[str, list[str]]:
    """The runs by the precision they computed in ("bf16", "fp32"): the `cpu` preset's depends
    on the machine (bf16 where the CPU has bf16 units), and sessions ran on several."""
    by: dict[str, list[str]] = {}
    for d in runs:
        amp = rundir.read_json_object(d / rundir.CONFIG).get("amp")
        by.setdefault("bf16" if amp == "bf16" else "fp32", []).append(d.name)
    return dict(sorted(by.items()))


def precision_free(spec: str) -> bool:
    """Whether the panel's spec leaves the precision to the machine (no group sets `amp`):
    then its bf16 and fp32 runs are seeds of one configuration, as its sweep counts them."""
    groups = json.loads((ROOT / spec).read_text())["groups"]
    return not any("amp" in g.get("overrides", {}) for g in groups)


def precision_line(runs: list[Path], pooled: bool) -> str:
    """What the table says of the runs' arithmetic: one precision, or which run had which."""
    by = precisions(runs)
    if len(by) == 1:
        return f"The runs computed in {next(iter(by))}"
    fewer = min(by, key=lambda k: len(by[k]))
    how = (
        "the spec leaves the precision to the machine, so they are seeds of one configuration"
        if pooled
        else "drawn apart"
    )
    return f"The runs computed in {' and '.join(by)} ({fewer}: {', '.join(by[fewer])}; {how})"


def trained(runs: list[Path]) -> str:
    """How many episodes the finished runs trained ("5,000 episodes each", "4,000 to 5,000
    episodes"): a run kept at a smaller budget than its spec's counts as finished until its
    sweep grows it, and the table must not pass it off as one of the title's length."""
    counts = sorted({rundir.read_progress(d).episodes for d in runs})
    if len(counts) == 1:
        return f"{counts[0]:,} episodes each"
    return f"{counts[0]:,} to {counts[-1]:,} episodes"


def block(runs: tuple[str, ...], png: str, title: str, spec: str) -> list[str] | None:
    finished, growing_dirs = kept_runs(runs)
    if not finished:
        return None
    pooled = precision_free(spec)
    summary = plot(finished, ROOT / png, title, pooled)
    lines = [
        f"![{title}]({Path(png).name})",
        "",
        f"Runs: `protoge sweep {spec} --workers 2`; plot and table: `python bench/figures.py`.",
        f"{precision_line(finished, pooled)} and trained {trained(finished)}.",
        "Episodes until the 24-episode coarse test success first reached 0.5 / 0.9, per seed",
        "('-': not within the episodes run).",
        "",
        "| configuration | seeds | episodes to 0.5 | episodes to 0.9 "
        "| best test success | final test success |",
        "|---|---|---|---|---|---|",
    ]
    for label, s in sorted(summary.items()):
        best, final = (", ".join(f"{v:.2f}" for v in s[k]) for k in ("best", "final"))
        to5, to9 = fmt(s["episodes_to_0.5"]), fmt(s["episodes_to_0.9"])
        lines.append(f"| {label} | {s['seeds']} | {to5} | {to9} | {best} | {final} |")
    growing = [f"{d.name} ({growth(d)[1]})" for d in growing_dirs]
    if growing:
        lines += ["", "Not finished, so not in the plot or the table: " + "; ".join(growing) + "."]
    return lines


def main() -> None:
    only = set(sys.argv[1:])  # panel keys to redraw (default: all), e.g. fig4-objgrip
    for key, runs, png, title, spec in FIGURES:
        if only and key not in only:
            continue
        lines = block(runs, png, title, spec)
        if lines is None:
            print(f"{key}: no finished runs under {', '.join(runs)}")
            continue
        write_block(key, title, lines, kind="figures")
        print(f"{key}: wrote {png}")


if __name__ == "__main__":
    main()
