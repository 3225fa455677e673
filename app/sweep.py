"""`protoge sweep SPEC`: a grid of independent training runs, locally or on Ray.

A spec is JSON:

    {"out": "runs/fig3-push",
     "groups": [{"env": "push", "goal": ["obj", "objgrip", "all"],
                 "relabel": ["future", "futureactual"], "seed": [0, 1],
                 "preset": "cpu", "episodes": 1500, "overrides": {"eval_every": 50}}]}

Each value may be a list (the grid's axes) or a single value. Runs start in the
spec's order; a group with an `init` (transfer) starts only when every run before it
has finished, so it may start from a run of an earlier group. Every run is the
ordinary `protoge train` in a child process with its own run directory; a run that
is already done is skipped and a stopped one continues with `--resume`, so running a
sweep again finishes it; raising a spec's `episodes` and running it again grows its
finished runs from where they stopped (runs that outlast a sitting). Both backends
launch the same command: results are the same.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import itertools
import json
import os
import subprocess
import sys
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agent import checkpoint as ckpt
from agent import rundir, runstate
from agent.config import EXECUTION_FIELDS, TrainConfig, type_need
from agent.precision import EMULATED, check_device, native_bf16
from app.paths import REPO
from app.train_process import resume_command, train_command, train_config

AXES = ("env", "goal", "relabel", "seed", "preset", "episodes", "init")


@dataclass(frozen=True)
class RunSpec:
    env: str
    goal: str
    relabel: str
    seed: int
    preset: str
    episodes: int
    out: Path
    init: str | None = None
    overrides: dict[str, Any] = field(default_factory=dict)

    @property
    def name(self) -> str:
        base = rundir.run_name(self.env, self.goal, self.relabel, self.seed)
        return base + (f"-from-{Path(self.init).name}" if self.init else "")

    @property
    def run_dir(self) -> Path:
        return self.out / self.name

    def config(self) -> TrainConfig:
        """Validates names and overrides before anything runs."""
        return train_config(self, self.overrides)

    def command(self, shared: bool = False) -> list[str]:
        """`shared`: other runs of the sweep train at the same time, so none takes the actor
        thread (it is for a run with the cores to itself). Last on the line, so that it
        wins over the spec's overrides for a new run as for a resumed one."""
        d = self.run_dir
        execution = ["--actor-thread", "false"] if shared else []
        if runstate.has_resume(d):
            return [*resume_command(d, self.episodes), *execution]  # a larger budget grows a run
        extra = ["--out", str(d)]
        for k, v in self.overrides.items():
            extra += ["--" + k.replace("_", "-"), str(v)]
        if self.init:
            extra += ["--init", str(self.init)]
        extra += execution
        return train_command(self.env, self.goal, self.relabel, self.seed, self.preset, self.episodes, extra)

    def check_resumable(self) -> None:
        """A run that exists must be the one the spec asks for, up to its budget.

        `--resume` continues with the run's own config.json, so a spec edited in any other
        field (an override, the preset) would silently not apply: refuse it instead. Fields
        that only change how fast it computes (threads, the actor thread) do not count: a
        run from before the preset took them goes on as it was.
        """
        if not runstate.has_resume(self.run_dir):
            return
        differ = config_differences(runstate.read_config(self.run_dir), self.config(), self.precision_free)
        if differ:
            raise ValueError(
                f"{self.run_dir} exists with another config ({'; '.join(differ)}): "
                "move it away, or give the spec another out"
            )

    @property
    def precision_free(self) -> bool:
        """Whether a run of either precision is this one: the spec leaves it to the `cpu`
        preset, which picks it by the machine (`agent.precision.native_bf16`), so a run
        begun in bf16 on an AMX CPU goes on in bf16 on any other, as `--resume` keeps it."""
        return "amp" not in self.overrides

    def done(self) -> bool:
        """Finished at this spec's budget: a run done at fewer episodes goes on by `--resume`.

        A grown run matches one trained straight to the new budget when the old budget
        is a multiple of `eval_every`; otherwise it carries one extra evaluation at the
        old end, which shifts the seeds of the evaluations after it.
        """
        return rundir.read_progress(self.run_dir).finished(self.episodes)


def config_differences(saved: TrainConfig, wanted: TrainConfig, precision_free: bool = False) -> list[str]:
    """What a run's config has that the spec's does not, up to its budget and how it computes
    (and its precision, when the spec leaves that to the machine: `RunSpec.precision_free`)."""
    skip = ("episodes", "extra", *EXECUTION_FIELDS, *(("amp",) if precision_free else ()))
    return [
        f"{f.name}: run has {getattr(saved, f.name)!r}, spec {getattr(wanted, f.name)!r}"
        for f in dataclasses.fields(TrainConfig)
        if f.name not in skip and getattr(saved, f.name) != getattr(wanted, f.name)
    ]


def kept_curve(run: RunSpec, kept: Path) -> Path:
    """Where `bench/figures.py` keeps the run's curve: KEPT/<the spec's out dir name>/<run name>."""
    return kept / run.out.name / run.name


def kept_done(run: RunSpec, kept: Path | None) -> bool:
    """Done by its kept curve: finished at the spec's budget and config, its own dir empty.

    Why: a machine may come back without the gitignored runs/ (session 15's did), and a
    finished run costs hours to train again when its figure needs only the curve. A run
    dir that holds anything wins (it may be growing), and a kept curve of another config
    (a spec edited since) is not this run.
    """
    if kept is None or runstate.has_resume(run.run_dir) or rundir.read_progress(run.run_dir).record:
        return False
    curve = kept_curve(run, kept)
    if not rundir.read_progress(curve).finished(run.episodes):
        return False
    try:
        return not config_differences(runstate.read_config(curve), run.config(), run.precision_free)
    except ckpt.CheckpointError:  # a damaged kept config.json: train it again
        return False


#: Each axis value's type, and what an error says it must be.
AXIS_TYPES: dict[str, tuple[type, str]] = {
    "env": (str, "a string"),
    "goal": (str, "a string"),
    "relabel": (str, "a string"),
    "seed": (int, "an integer in [0, 2**32)"),
    "preset": (str, "a string"),
    "episodes": (int, "an integer >= 1"),
    "init": (str, "a run or checkpoint path (string) or null"),
}
#: TrainConfig fields a group may set in "overrides" (the ones `protoge train` has flags for).
OVERRIDES = {f.name: f for f in dataclasses.fields(TrainConfig) if f.name not in (*AXES, "extra")}
SPEC_KEYS = ("out", "groups")


def _axis_value_ok(key: str, v: Any) -> bool:
    kind, _ = AXIS_TYPES[key]
    if key == "init" and v is None:
        return True  # no transfer
    if not isinstance(v, kind) or isinstance(v, bool):
        return False
    if key == "seed":
        return 0 <= v < 2**32
    if key == "episodes":
        return v >= 1
    return v != ""


def _override_ok(name: str, v: Any) -> str | None:
    """None when `v` suits TrainConfig field `name`, else what it must be."""
    return type_need(OVERRIDES[name], v)


def _group_axes(group: dict[str, Any], where: str) -> dict[str, list[Any]]:
    """The group's axes as non-empty lists of well-typed values."""
    unknown = sorted(set(group) - set(AXES) - {"overrides"})
    if unknown:
        raise ValueError(f"{where} has unknown keys {unknown}; valid: {', '.join(AXES + ('overrides',))}")
    axes: dict[str, list[Any]] = {}
    for key in AXES:
        if key not in group:
            continue
        values = group[key] if isinstance(group[key], list) else [group[key]]
        if not values:
            raise ValueError(f"{where}: {key!r} is an empty list (give at least one value)")
        for v in values:
            if not _axis_value_ok(key, v):
                raise ValueError(
                    f"{where}: {key!r} must be {AXIS_TYPES[key][1]} or a list of them, got {v!r}"
                )
        axes[key] = values
    axes.setdefault("init", [None])
    axes.setdefault("preset", ["cpu"])
    missing = [k for k in AXES if k not in axes]
    if missing:
        raise ValueError(f"{where} needs {missing}")
    return axes


def _group_overrides(group: dict[str, Any], where: str) -> dict[str, Any]:
    overrides = group.get("overrides", {})
    if not isinstance(overrides, dict):
        raise ValueError(f"{where}: 'overrides' must be an object, got {type(overrides).__name__}")
    for name, v in overrides.items():
        if name in AXES:
            raise ValueError(f"{where}: {name!r} is an axis of the group, not an override; move it up")
        if name not in OVERRIDES:
            raise ValueError(f"{where}: unknown override {name!r}; valid: {', '.join(OVERRIDES)}")
        need = _override_ok(name, v)
        if need:
            raise ValueError(f"{where}: override {name!r} must be {need}, got {v!r}")
    return dict(overrides)


def _transfer_source(init: str, earlier: set[Path]) -> str:
    """A new run's `init`, checked before any run starts so a typo does not surface hours in.

    It must be a run of an earlier group or a checkpoint that exists now. It comes back
    relative to REPO, the children's directory, when it lies under it (else absolute), so
    the child finds it wherever the sweep was started, and its config.json then names
    `checkpoints/...` rather than one machine's absolute path.
    """
    path = Path(init).absolute()
    if path not in earlier:
        try:
            ckpt.resolve_checkpoint(path)
        except ckpt.CheckpointError as e:
            raise ValueError(
                f"'init' {init!r} is not a checkpoint ({e}); if it is a run of another spec, "
                "queue that spec first: protoge sweep THAT.json THIS.json"
            ) from None
    return str(path.relative_to(REPO)) if path.is_relative_to(REPO) else str(path)


def _read_spec(path: Path) -> dict[str, Any]:
    try:
        text = Path(path).read_text()
    except OSError as e:
        raise ValueError(f"{path}: cannot read sweep spec ({e.strerror or e})") from None
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a JSON sweep spec (not UTF-8 text)") from None
    try:
        spec = json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not a JSON sweep spec ({e})") from None
    except RecursionError:
        raise ValueError(f"{path}: not a usable sweep spec (nested too deeply)") from None
    if not isinstance(spec, dict):
        raise ValueError(
            f"{path}: a sweep spec is a JSON object with 'out' and 'groups', not a {type(spec).__name__}"
        )
    unknown = sorted(set(spec) - set(SPEC_KEYS))
    if unknown:
        raise ValueError(f"{path}: unknown keys {unknown}; a sweep spec has only 'out' and 'groups'")
    for key in SPEC_KEYS:
        if key not in spec:
            raise ValueError(f"{path}: a sweep spec needs {key!r} (see experiments/*.json)")
    if not isinstance(spec["out"], str) or not spec["out"]:
        raise ValueError(
            f"{path}: 'out' must be the sweep's output directory as a string, got {spec['out']!r}"
        )
    groups = spec["groups"]
    if not isinstance(groups, list) or not groups:
        raise ValueError(f"{path}: 'groups' must be a non-empty list of objects, got {groups!r:.60}")
    return spec


def _one_spelling(run: RunSpec) -> RunSpec:
    """`run` with its goal space named as TrainConfig names it (`OBJGRIP`, `obj-0.05` ->
    `objgrip`, `obj`), so two spellings are one run dir. A run dir that an earlier version
    named after the spec's own spelling is pointed out, never silently trained anew."""
    named = dataclasses.replace(run, goal=run.config().goal)
    if named.run_dir != run.run_dir and runstate.holds_run(run.run_dir) and not named.run_dir.exists():
        raise ValueError(
            f"{run.run_dir} holds this run under the goal spelling {run.goal!r}; goal spaces now have "
            f"one spelling: rename it to continue it (mv {run.run_dir} {named.run_dir})"
        )
    return named


def load_specs(paths: list[Path], sources: bool = True) -> list[list[RunSpec]]:
    """Several specs as one queue, in order: the groups of each, one after another.

    A queue of panels on one pool keeps every worker busy across a spec's end (run one
    spec after another and the last runs of each leave a core idle), and all specs are
    checked before anything starts, so a typo in the last one costs nothing. A later
    spec may transfer from an earlier one's runs; no run may appear twice. `sources=False`
    leaves transfer sources unchecked, for `--status`, which starts nothing: a panel whose
    sources are not trained yet is "not started", not an error.
    """
    seen: set[Path] = set()
    return [group for path in paths for group in load_spec(path, seen, sources)]


def load_spec(path: Path, seen: set[Path] | None = None, sources: bool = True) -> list[list[RunSpec]]:
    """Groups of runs, each the cartesian product of its axes.

    Anything wrong with the spec is a ValueError naming the file, the group and the key,
    raised before any run starts. `seen` holds the run directories of the specs queued
    before this one (and gains this one's).
    """
    spec = _read_spec(path)
    # Relative paths mean the caller's directory, for this process and for each child,
    # which runs in REPO (and under Ray wherever its worker starts).
    out = Path(spec["out"]).absolute()
    groups: list[list[RunSpec]] = []
    seen = set() if seen is None else seen
    for gi, group in enumerate(spec["groups"]):
        where = f"{path}: group {gi}"
        if not isinstance(group, dict):
            raise ValueError(f"{where} must be an object of axes, got {type(group).__name__}")
        axes, overrides = _group_axes(group, where), _group_overrides(group, where)
        runs = []
        for values in itertools.product(*(axes[k] for k in AXES)):
            run = RunSpec(out=out, overrides=dict(overrides), **dict(zip(AXES, values, strict=True)))
            try:
                run = _one_spelling(run)
                new_run = not runstate.has_resume(run.run_dir)
                if sources and run.init is not None and new_run:  # only a new run reads its source
                    run = dataclasses.replace(run, init=_transfer_source(run.init, seen))
                run.config()
                run.check_resumable()
            except ValueError as e:
                raise ValueError(f"{where} ({run.name}): {e}") from None
            if run.run_dir in seen:
                raise ValueError(f"{where}: run {run.name} appears twice in the queue (same run directory)")
            seen.add(run.run_dir)
            runs.append(run)
        groups.append(runs)
    return groups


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


def _run_local(run: RunSpec, shared: bool = False, kept: Path | None = None) -> dict[str, Any]:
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
            run.command(shared), stdout=log, stderr=subprocess.STDOUT, cwd=REPO, env=env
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


def _report(futures: list[Future]) -> list[dict[str, Any]]:
    """Each run's result, printed in the spec's order as they finish."""
    out = []
    for f in futures:
        out.append(f.result())
        print(json.dumps(out[-1]), flush=True)
    return out


def check_devices(groups: list[list[RunSpec]], kept: Path | None = None) -> None:
    """Refuse a local sweep whose runs would train on a device this machine lacks, before any
    starts: otherwise each run fails on its own, minutes apart. Only runs that will train
    count, each on the device it will use (a resumed run keeps its config.json's). A Ray
    cluster's nodes may have a device this one lacks, so its sweeps are not checked here."""
    for runs in groups:
        for run in runs:
            if run.done() or kept_done(run, kept):
                continue
            try:
                resumed = runstate.has_resume(run.run_dir)
                check_device(runstate.read_config(run.run_dir).device if resumed else run.config().device)
            except (ValueError, ckpt.CheckpointError) as e:
                raise ValueError(f"{run.name}: {e}") from None


def run_sweep(
    groups: list[list[RunSpec]],
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    kept: Path | None = None,
) -> list[dict[str, Any]]:
    """Every run of `groups`; `kept`: where finished curves are kept (`kept_done`), or None."""
    workers = workers or max(1, (os.cpu_count() or 1))
    results: list[dict[str, Any]] = []
    # More than one run at a time (Ray may put several on one node): none takes the actor thread.
    shared = sum(map(len, groups)) > 1 and (workers > 1 or backend == "ray")
    if backend == "local":
        # A worker that finishes goes on to the next group's runs, so groups of 3 seeds on 2
        # workers leave no core idle; only a group that starts from a checkpoint (`init`,
        # perhaps an earlier group's run) waits for every run before it.
        run = functools.partial(_run_local, shared=shared, kept=kept)
        with ThreadPoolExecutor(workers) as pool:
            try:
                pending: list[Future] = []
                for runs in groups:
                    if any(r.init is not None for r in runs):
                        results += _report(pending)
                        pending = []
                    pending += [pool.submit(run, r) for r in runs]
                results += _report(pending)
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
            for r in ray.get([remote.remote(r, shared=shared, kept=kept) for r in runs]):
                print(json.dumps(r), flush=True)
                results.append(r)
        return results
    raise ValueError(f"unknown backend {backend!r}; valid: local, ray")
