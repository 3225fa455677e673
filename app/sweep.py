"""`protoge sweep SPEC`: a grid of independent training runs, locally or on Ray.

A spec is JSON:

    {"out": "runs/fig3-push",
     "groups": [{"env": "push", "goal": ["obj", "objgrip", "all"],
                 "relabel": ["future", "futureactual"], "seed": [0, 1],
                 "preset": "cpu", "episodes": 1500, "overrides": {"eval_every": 50}}]}

Each value may be a list (the grid's axes) or a single value. Groups run in order,
so a later group may `init` from a run of an earlier one (transfer). Every run is the
ordinary `protoge train` in a child process with its own run directory; a run that
is already done is skipped and a stopped one continues with `--resume`, so running a
sweep again finishes it. Both backends launch the same command: results are the same.
"""

from __future__ import annotations

import itertools
import json
import os
import subprocess
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agent.config import TrainConfig, preset
from app.paths import REPO
from app.train_process import resume_command, train_command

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
        base = f"{self.env}-{self.goal}-{self.relabel}-s{self.seed}"
        return base + (f"-from-{Path(self.init).name}" if self.init else "")

    @property
    def run_dir(self) -> Path:
        return self.out / self.name

    def config(self) -> TrainConfig:
        """Validates names and overrides before anything runs."""
        return preset(
            self.preset,
            self.env,
            goal=self.goal,
            relabel=self.relabel,
            seed=self.seed,
            episodes=self.episodes,
            **self.overrides,
        )

    def command(self) -> list[str]:
        d = self.run_dir
        if (d / "resume").exists() or (d / "resume.old").exists():
            return resume_command(d)
        extra = ["--out", str(d)]
        for k, v in self.overrides.items():
            extra += ["--" + k.replace("_", "-"), str(v)]
        if self.init:
            extra += ["--init", str(self.init)]
        return train_command(self.env, self.goal, self.relabel, self.seed, self.preset, self.episodes, extra)

    def done(self) -> bool:
        try:
            return json.loads((self.run_dir / "progress.json").read_text()).get("status") == "done"
        except (OSError, ValueError):
            return False


def load_spec(path: Path) -> list[list[RunSpec]]:
    """Groups of runs, each the cartesian product of its axes."""
    try:
        spec = json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        raise ValueError(f"{path}: cannot read sweep spec ({e})") from None
    if not isinstance(spec, dict) or "groups" not in spec or "out" not in spec:
        raise ValueError(f"{path}: a sweep spec needs 'out' and 'groups'")
    out = Path(spec["out"])
    groups = []
    for gi, group in enumerate(spec["groups"]):
        unknown = set(group) - set(AXES) - {"overrides"}
        if unknown:
            raise ValueError(
                f"{path}: group {gi} has unknown keys {sorted(unknown)}; valid: {AXES + ('overrides',)}"
            )
        axes = {k: (v if isinstance(v, list) else [v]) for k, v in group.items() if k != "overrides"}
        axes.setdefault("init", [None])
        axes.setdefault("preset", ["cpu"])
        missing = [k for k in AXES if k not in axes]
        if missing:
            raise ValueError(f"{path}: group {gi} needs {missing}")
        runs = []
        for values in itertools.product(*(axes[k] for k in AXES)):
            kw = dict(zip(AXES, values, strict=True))
            run = RunSpec(out=out, overrides=dict(group.get("overrides", {})), **kw)
            run.config()
            runs.append(run)
        groups.append(runs)
    return groups


def _run_local(run: RunSpec) -> dict[str, Any]:
    if run.done():
        return {"run": run.name, "status": "done (skipped)"}
    run.run_dir.parent.mkdir(parents=True, exist_ok=True)
    with open(run.run_dir.parent / f"{run.name}.log", "ab") as log:
        env = {**os.environ, "OMP_WAIT_POLICY": "PASSIVE"}
        code = subprocess.call(run.command(), stdout=log, stderr=subprocess.STDOUT, cwd=REPO, env=env)
    return {"run": run.name, "status": "done" if code == 0 else f"failed (exit {code})"}


def run_sweep(
    groups: list[list[RunSpec]],
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
) -> list[dict[str, Any]]:
    workers = workers or max(1, (os.cpu_count() or 1))
    results: list[dict[str, Any]] = []
    if backend == "local":
        with ThreadPoolExecutor(workers) as pool:
            for runs in groups:
                for r in pool.map(_run_local, runs):
                    print(json.dumps(r), flush=True)
                    results.append(r)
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
            for r in ray.get([remote.remote(r) for r in runs]):
                print(json.dumps(r), flush=True)
                results.append(r)
        return results
    raise ValueError(f"unknown backend {backend!r}; valid: local, ray")
