"""`protoge sweep SPEC`: a grid of independent training runs, locally or on Ray.

The spec's format is `app.sweep_spec`'s. Runs start in the spec's order, those with saved
state before fresh ones (locally); a group with an `init` (transfer) starts only when every
run before it has finished, so it may start from a run of an earlier group. Every run is
the ordinary `protoge train` in a child process with its own run directory; a run that is
already done is skipped and a stopped one continues with `--resume`, so running a sweep
again finishes it; raising a spec's `episodes` and running it again grows its finished
runs from where they stopped (runs that outlast a sitting). Both backends launch the same
command: results are the same.
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import subprocess
import sys
from concurrent.futures import Future, ThreadPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from agent import checkpoint as ckpt
from agent import rundir, runstate
from agent.precision import EMULATED, check_device, native_bf16
from app.paths import REPO
from app.sweep_bar import SweepBar
from app.sweep_spec import RunSpec, kept_curve, kept_done


def run_status(run: RunSpec, kept: Path | None = None) -> dict[str, Any]:
    """Where one run of a sweep stands, read from its files only (nothing starts).

    A sweep outlasts a sitting: a session's stop cancels its runs, and a killed one still
    says "running", so "stopped" covers both; rerunning the sweep continues them. "done" is
    done at this spec's budget: a run finished at a smaller one is "stopped" too. "done
    (kept)": its run dir is gone, its finished curve is kept (`kept_done`).
    """
    d = run.run_dir
    if kept_done(run, kept):
        d = kept_curve(run, kept)
    progress = rundir.read_progress(d)
    if d != run.run_dir:
        state = "done (kept)"
    elif progress.finished(run.episodes):
        state = "done"
    elif not runstate.has_resume(d) and not progress.record:
        state = "not started"
    elif progress.status == rundir.RUNNING and rundir.owner_alive(progress.record, d):
        state = "running"
    elif progress.status == rundir.FAILED:
        state = "failed"
    else:
        state = "stopped"
    lines = rundir.read_metrics(d / rundir.METRICS) if d.is_dir() else []
    return {
        "run": run.name,
        "state": state,
        "episodes": progress.episodes,
        "of": run.episodes,
        "test_success": lines[-1]["test_success"] if lines else None,
        "pace": rundir.pace(lines, progress.record),  # episodes a second while it trains; None: unmeasured
        "time_left": "-" if state.startswith("done") else progress.time_left(lines, run.episodes),
    }


def status_lines(groups: list[list[RunSpec]], kept: Path | None = None) -> list[str]:
    """A table of every run's `run_status`, then how many are done, how many episodes remain,
    and roughly how long they take: a sweep that outlasts sittings is planned in hours."""
    runs = [r for g in groups for r in g]
    rows = [run_status(r, kept) for r in runs]
    if len({r.out for r in runs}) > 1:  # a queue of specs: name each run with its spec's output dir
        for row, run in zip(rows, runs, strict=True):
            row["run"] = f"{run.out.name}/{row['run']}"
    width = max(len(r["run"]) for r in rows)
    out = [f"{'run':<{width}}  {'state':<11}  {'episodes':>15}  last test  time left"]
    for r in rows:
        test = "-" if r["test_success"] is None else f"{r['test_success']:.2f}"
        out.append(
            f"{r['run']:<{width}}  {r['state']:<11}  {r['episodes']:>6,} of {r['of']:>6,}  {test:>9}  "
            f"{r['time_left']}"
        )
    done = sum(r["state"].startswith("done") for r in rows)
    left = sum(max(r["of"] - r["episodes"], 0) for r in rows if not r["state"].startswith("done"))
    out.append(f"{done} of {len(rows)} runs done; {left:,} episodes to go{sweep_eta(rows, left)}")
    return out


def sweep_eta(rows: list[dict[str, Any]], left: int) -> str:
    """ ", about 9.7 h at ..." for the episodes left, or "" when no run has a measured pace.

    Running runs together are the sweep's present throughput (its workers share the
    machine), so their summed pace prices the rest; but the sweep lasts at least as long as
    its slowest running run, whose worker cannot share its episodes (the tail of a queue).
    With none running, one run at a time at the mean measured pace is what rerunning the
    sweep with one worker costs.
    """
    measured = [r["pace"] for r in rows if r["pace"]]
    if left <= 0 or not measured:
        return ""
    mean = sum(measured) / len(measured)  # a run too new to have a pace goes at the others'
    running = [(r, r["pace"] or mean) for r in rows if r["state"] == "running"]
    if running:
        rate = sum(pace for _, pace in running)
        seconds = max(left / rate, *(max(r["of"] - r["episodes"], 0) / pace for r, pace in running))
        how = f"the pace of the {len(running)} running run{'s' if len(running) > 1 else ''}"
    else:
        rate, how, seconds = mean, "one run at a time at the runs' mean pace", left / mean
    return f", about {rundir.duration(seconds)} at {how} ({60 * rate:.0f} episodes/min)"


def _run_local(run: RunSpec, cores: int | None = None, kept: Path | None = None) -> dict[str, Any]:
    if run.done():
        return {"run": run.name, "status": "done (skipped)"}
    if kept_done(run, kept):
        return {"run": run.name, "status": f"done (skipped: curve kept in {kept_curve(run, kept)})"}
    if runstate.has_resume(run.run_dir):
        saved = runstate.read_config(run.run_dir)
        if saved.amp == "bf16" and not native_bf16(saved.device):
            print(f"note: {run.name} goes on in bf16 as it began; {EMULATED}", file=sys.stderr, flush=True)
    run.run_dir.parent.mkdir(parents=True, exist_ok=True)
    log_path = run.run_dir.parent / f"{run.name}.log"
    fresh = not run.run_dir.exists()
    with open(log_path, "ab") as log:
        env = {**os.environ, "OMP_WAIT_POLICY": "PASSIVE"}
        with subprocess.Popen(
            run.command(cores), stdout=log, stderr=subprocess.STDOUT, cwd=REPO, env=env
        ) as child:
            try:
                code = child.wait()
            except BaseException:  # as subprocess.call does: no child left training unwatched
                child.kill()
                raise
    # 143: the run was sent SIGTERM (a session's stop), saved and stopped; a rerun goes on with it
    if code == 0:
        return {"run": run.name, "status": "done"}
    if code == 143:
        return {"run": run.name, "status": "cancelled (saved; rerun the sweep to continue)"}
    if fresh and code > 0:  # a signal (a negative code) is a stop, not a failure
        _record_early_failure(run, child.pid, code, log_path)
    return {"run": run.name, "status": f"failed (exit {code}; see {log_path})"}


def _record_early_failure(run: RunSpec, pid: int, code: int, log_path: Path) -> None:
    """A new run whose child exited with an error before its trainer wrote a record (a
    refused flag, a failed import) leaves none; write one, so `--status` says "failed" rather
    than "not started". Only for a run dir that did not exist before the launch and holds no
    progress file now: never over a record, a damaged one included, nor into a directory
    the child refused as someone else's."""
    if (run.run_dir / rundir.PROGRESS).exists() or run.run_dir.is_symlink():
        return
    with contextlib.suppress(OSError):
        run.run_dir.mkdir(parents=True, exist_ok=True)
        error = f"exited {code} before training began; see {log_path}"
        record = rundir.progress_record(
            rundir.FAILED, pid, episodes=0, total_episodes=run.episodes, error=error
        )
        ckpt.atomic_write_json(run.run_dir / rundir.PROGRESS, record)


def _report(futures: list[Future], bar: SweepBar) -> list[dict[str, Any]]:
    """Each run's result, a line as each finishes, returned in the spec's order. A launch
    that raises is raised as soon as it does, whatever its place in the spec, so the
    caller starts nothing more; waiting in the spec's order would let the free workers
    start the runs before it first."""
    for f in as_completed(futures):
        bar.write(json.dumps(f.result()))
    return [f.result() for f in futures]


def _segments(groups: list[list[RunSpec]]) -> list[list[RunSpec]]:
    """The runs between transfer barriers: a group with an `init` (perhaps an earlier
    group's run) begins a new segment, started only when the one before it has finished."""
    out: list[list[RunSpec]] = [[]]
    for runs in groups:
        if any(r.init is not None for r in runs) and out[-1]:
            out.append([])
        out[-1] += runs
    return out


def _fresh(run: RunSpec) -> bool:
    """Sort key: runs with saved state (cut off by a stop or a crash, or grown by a larger
    budget) start before fresh ones, so the hours already in them finish first, before a
    machine that loses `runs/` can lose them, and reordering a queue's specs never leaves
    a run half done (stable: otherwise the spec's order)."""
    return not runstate.has_resume(run.run_dir)


def will_train(run: RunSpec, kept: Path | None) -> bool:
    """Whether a sweep trains `run` (not done here, nor by a kept curve): the runs that the
    device check and the bar count."""
    return not (run.done() or kept_done(run, kept))


def check_devices(groups: list[list[RunSpec]], kept: Path | None = None) -> None:
    """Refuse a local sweep whose runs would train on a device this machine lacks, before any
    starts: otherwise each run fails on its own, minutes apart. Only runs that will train
    count, each on the device it will use (a resumed run keeps its config.json's). A Ray
    cluster's nodes may have a device this one lacks, so its sweeps are not checked here."""
    for runs in groups:
        for run in runs:
            if not will_train(run, kept):
                continue
            try:
                resumed = runstate.has_resume(run.run_dir)
                check_device(runstate.read_config(run.run_dir).device if resumed else run.config().device)
            except (ValueError, ckpt.CheckpointError) as e:
                raise ValueError(f"{run.name}: {e}") from None


def machine_cores() -> int:
    """The cores this process may run on: its affinity (taskset, a container's cpuset), as
    torch counts them for its default threads, not every core of the host."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # no affinity call outside Linux
        return os.cpu_count() or 1


def core_share(machine: int, workers: int, runs: int, backend: str = "local") -> int | None:
    """How many cores each run counts on while the sweep's other runs train beside it
    (`RunSpec.command`), or None where one run trains at a time. The local pool trains
    min(workers, runs) at once, so 2 runs on 16 cores get 8 each, not 16 // workers. Ray
    books one CPU a run (and sets OMP_NUM_THREADS to it in its workers, which the flag makes
    the run's config.json say too)."""
    if backend == "ray":
        return 1 if runs > 1 else None
    at_once = min(workers, runs)
    return max(1, machine // at_once) if at_once > 1 else None


def run_sweep(
    groups: list[list[RunSpec]],
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    kept: Path | None = None,
) -> list[dict[str, Any]]:
    """Every run of `groups`; `kept`: where finished curves are kept (`kept_done`), or None."""
    machine = machine_cores()
    workers = workers or machine
    results: list[dict[str, Any]] = []
    to_train = [r for g in groups for r in g if will_train(r, kept)]
    cores = core_share(machine, workers, len(to_train), backend)
    if backend == "local":
        # A worker that finishes goes on to the next group's runs, so groups of 3 seeds on 2
        # workers leave no core idle; only a group that starts from a checkpoint (`init`,
        # perhaps an earlier group's run) waits for every run before it.
        run = functools.partial(_run_local, cores=cores, kept=kept)
        with ThreadPoolExecutor(workers) as pool, SweepBar(to_train) as bar:
            try:
                for segment in _segments(groups):
                    futures = {id(r): pool.submit(run, r) for r in sorted(segment, key=_fresh)}
                    results += _report([futures[id(r)] for r in segment], bar)
            except BaseException:  # Ctrl-C or a failed launch: start nothing more
                pool.shutdown(wait=False, cancel_futures=True)
                raise
        return results
    if backend == "ray":
        try:
            import ray
        except ImportError:
            raise ValueError("the ray backend needs Ray: pip install -e '.[ray]'") from None
        ray.init(
            address=address,
            include_dashboard=False,
            ignore_reinit_error=True,
            **({} if address else {"num_cpus": workers}),
        )
        remote = ray.remote(num_cpus=1)(_run_local)
        for runs in groups:
            for r in ray.get([remote.remote(r, cores=cores, kept=kept) for r in runs]):
                print(json.dumps(r), flush=True)
                results.append(r)
        return results
    raise ValueError(f"unknown backend {backend!r}; valid: local, ray")
