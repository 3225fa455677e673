"""A sweep spec: the JSON grid `protoge sweep` trains, read and checked before anything runs.

A spec is JSON:

    {"out": "runs/fig3-push",
     "groups": [{"env": "push", "goal": ["obj", "objgrip", "all"],
                 "relabel": ["future", "futureactual"], "seed": [0, 1],
                 "preset": "cpu", "episodes": 1500, "overrides": {"eval_every": 50}}]}

Each value may be a list (the grid's axes) or a single value; each run of the product is
a `RunSpec`, which knows its run directory, its `protoge train` command and whether it is
done. Every spec of a queue is read and checked here before any run starts (a typo in the
last one would otherwise surface hours in), and an error names the file and, where it lies
in one, the group and the key.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agent import checkpoint as ckpt
from agent import rundir, runstate
from agent.config import EXECUTION_FIELDS, TrainConfig, type_need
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

    def command(self, cores: int | None = None) -> list[str]:
        """`cores`: how many cores are this run's while the sweep's other runs train beside it
        (None: the machine is its own; `core_share`). Sharing, it takes no actor thread (that
        is for a run with the cores to itself), and a run that the spec leaves on torch's
        default threads (`threads=0`, as the `paper` preset does or an override says; torch
        takes one per core of the machine) takes `cores` instead: two of them on two workers
        would each spread over every core (on 2 cores that costs nothing measurable under the
        sweep's passive OpenMP wait, RESULTS "Threads of a sweep's `paper`-preset runs"; on
        16 it puts 32 threads on them). A resumed one is told its count every time, the
        default included, since its config.json keeps the share of the sweep that ran it
        last. A thread count the spec sets stays. The flags go last on the line, so that they
        win over the spec's overrides for a new run as for a resumed one."""
        d = self.run_dir
        resumed = runstate.has_resume(d)
        execution = [] if cores is None else ["--actor-thread", "false"]
        if self.config().threads == 0 and (cores is not None or resumed):
            execution += ["--threads", str(cores or 0)]
        if resumed:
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
