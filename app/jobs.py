"""Background training and transfer jobs: child processes that own a run directory.

The lab only starts, lists and cancels them; everything it shows is read back from
the run directory (`progress.json`, `metrics.jsonl`, `job.log`), so jobs outlive a
browser refresh and a server restart shows past runs.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from threading import Lock

from agent.checkpoint import CheckpointError, atomic_write_json, read_meta, resolve_checkpoint
from agent.config import PRESETS, RELABEL_STRATEGIES
from agent.goals import ENVS, goal_space

MAX_EPISODES = 100_000


@dataclass(frozen=True, kw_only=True)
class JobSpec:
    """What the browser may ask for; validated before anything starts."""

    env: str = "push"
    goal: str = "objgrip"
    relabel: str = "futureactual"
    preset: str = "cpu"
    episodes: int = 1000
    seed: int = 0
    init: str | None = None
    """Agent name (from `Agents`) to start from: a transfer job."""
    extra_args: tuple[str, ...] = field(default=())

    def validate(self) -> None:
        if self.env not in ENVS:
            raise ValueError(f"unknown env {self.env!r}; valid: {', '.join(ENVS)}")
        goal_space(self.env, self.goal)
        if self.relabel not in RELABEL_STRATEGIES:
            raise ValueError(f"unknown relabel strategy {self.relabel!r}")
        if self.preset not in PRESETS:
            raise ValueError(f"unknown preset {self.preset!r}")
        if not isinstance(self.episodes, int) or not 1 <= self.episodes <= MAX_EPISODES:
            raise ValueError(f"episodes must be an integer in [1, {MAX_EPISODES}]")
        if not isinstance(self.seed, int) or not 0 <= self.seed < 2**31:
            raise ValueError("seed must be an integer in [0, 2^31)")


@dataclass
class JobInfo:
    name: str
    path: Path
    status: str  # running, done, failed, cancelled, stopped
    config: dict
    progress: dict
    metrics: list[dict]
    error: str = ""

    @property
    def fraction(self) -> float:
        total = self.progress.get("total_episodes") or self.config.get("episodes") or 1
        return min(1.0, float(self.progress.get("episodes", 0)) / float(total))


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def _read_metrics(path: Path) -> list[dict]:
    out = []
    try:
        for line in path.read_text().splitlines():
            try:
                out.append(json.loads(line))
            except ValueError:
                continue  # a line being written right now
    except OSError:
        pass
    return out


def _tail(path: Path, n: int = 1500) -> str:
    try:
        data = path.read_bytes()[-n:]
    except OSError:
        return ""
    return data.decode("utf-8", "replace")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except (OSError, ValueError):
        return False
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split()[2]
        return state != "Z"
    except OSError:
        return True


def safe_child(root: Path, name: str) -> Path:
    """`root/name` if it stays inside root (no `..`, absolute paths or symlinks out)."""
    root = root.resolve()
    if not name or "/" in name or "\\" in name or name in (".", ".."):
        raise ValueError(f"invalid name {name!r}")
    path = (root / name).resolve()
    if path.parent != root:
        raise ValueError(f"{name!r} resolves outside {root}")
    return path


def train_command(
    env: str, goal: str, relabel: str, seed: int, preset: str, episodes: int, extra: list[str]
) -> list[str]:
    """The `protoge train` child process every job and sweep run is."""
    return [
        sys.executable,
        "-m",
        "app.cli",
        "train",
        "--env",
        env,
        "--goal",
        goal,
        "--relabel",
        relabel,
        "--seed",
        str(seed),
        "--preset",
        preset,
        "--episodes",
        str(episodes),
        "--no-progress",
        *extra,
    ]


def resume_command(run_dir: Path, episodes: int | None = None) -> list[str]:
    """The `protoge train --resume` child that continues a stopped run, optionally to a new budget."""
    budget = [] if episodes is None else ["--episodes", str(episodes)]
    return [sys.executable, "-m", "app.cli", "train", "--resume", str(run_dir), *budget, "--no-progress"]


class Agents:
    """Trained agents the lab can play: `checkpoints/*` and `runs/*/checkpoint`."""

    def __init__(self, runs_dir: Path, checkpoints_dir: Path):
        self.runs_dir = Path(runs_dir)
        self.checkpoints_dir = Path(checkpoints_dir)

    def list(self) -> dict[str, dict]:
        """name -> metadata, for every readable checkpoint (unreadable ones are skipped)."""
        out: dict[str, dict] = {}
        for root, prefix in ((self.checkpoints_dir, ""), (self.runs_dir, "runs/")):
            if not root.is_dir():
                continue
            for d in sorted(root.iterdir()):
                try:
                    meta = read_meta(resolve_checkpoint(safe_child(root, d.name)))
                except (CheckpointError, ValueError, OSError):
                    continue
                out[prefix + d.name] = meta
        return out

    def path(self, name: str) -> Path:
        if name.startswith("runs/"):
            return safe_child(self.runs_dir, name[len("runs/") :])
        return safe_child(self.checkpoints_dir, name)


class JobManager:
    def __init__(self, runs_dir: Path, agents: Agents, max_running: int = 2):
        self.runs_dir = Path(runs_dir)
        self.agents = agents
        self.max_running = max_running
        self.procs: dict[str, subprocess.Popen] = {}
        self.cancelled: set[str] = set()
        self.lock = Lock()

    def running(self) -> list[str]:
        return [j.name for j in self.list() if j.status == "running"]

    def launch(self, spec: JobSpec) -> str:
        spec.validate()
        if len(self.running()) >= self.max_running:
            raise ValueError(f"at most {self.max_running} jobs run at once; cancel one first")
        cmd = train_command(
            spec.env,
            spec.goal,
            spec.relabel,
            spec.seed,
            spec.preset,
            spec.episodes,
            ["--threads", "1", *spec.extra_args],
        )
        kind = "train"
        if spec.init:
            init = self.agents.path(spec.init)
            resolve_checkpoint(init)  # refuse a broken source now, not in the child
            cmd += ["--init", str(init)]
            kind = "transfer"
        stamp = time.strftime("%Y%m%d-%H%M%S")
        try:
            return self._start(spec, cmd, kind, stamp)
        except OSError as e:
            raise ValueError(f"cannot start a job in {self.runs_dir}: {e.strerror or e}") from None

    def _start(self, spec: JobSpec, cmd: list[str], kind: str, stamp: str) -> str:
        with self.lock:
            self.runs_dir.mkdir(parents=True, exist_ok=True)
            base = f"{spec.env}-{spec.goal}-{spec.relabel}-s{spec.seed}-{stamp}"
            name, k = base, 1
            while (self.runs_dir / name).exists():
                name, k = f"{base}-{k}", k + 1
            run = self.runs_dir / name
            run.mkdir()
            atomic_write_json(
                run / "job.json",
                {
                    "kind": kind,
                    "spec": {**spec.__dict__, "extra_args": list(spec.extra_args)},
                    "cmd": cmd,
                    "started": time.time(),
                },
            )
            log = open(run / "job.log", "wb")  # noqa: SIM115 - handed to the child
            env = {**os.environ, "OMP_WAIT_POLICY": "PASSIVE"}
            self.procs[name] = subprocess.Popen(
                [*cmd, "--out", str(run)],
                stdout=log,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                cwd=Path(__file__).resolve().parent.parent,
                env=env,
                start_new_session=True,
            )
            log.close()
        return name

    def cancel(self, name: str) -> None:
        path = safe_child(self.runs_dir, name)
        with self.lock:
            proc = self.procs.get(name)
            pid = proc.pid if proc else _read_json(path / "progress.json").get("pid")
            if not pid or not _pid_alive(int(pid)):
                raise ValueError(f"job {name} is not running")
            self.cancelled.add(name)
            atomic_write_json(path / "cancelled.json", {"at": time.time()})
            try:  # jobs lead their own process group (start_new_session)
                os.killpg(int(pid), signal.SIGTERM)
            except OSError:
                os.kill(int(pid), signal.SIGTERM)
            if proc:
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    proc.kill()

    def _status(self, name: str, path: Path, progress: dict) -> tuple[str, str]:
        proc = self.procs.get(name)
        if proc is not None and proc.poll() is None:
            return "running", ""
        if (
            proc is None
            and progress.get("status") == "running"
            and _pid_alive(int(progress.get("pid", 0) or 0))
        ):
            return "running", ""  # started by an earlier server that has since restarted
        if (path / "cancelled.json").exists():
            return "cancelled", ""
        if progress.get("status") == "done":
            return "done", ""
        code = proc.returncode if proc is not None else None
        log = _tail(path / "job.log")
        if (code not in (None, 0)) or "Traceback" in log or "error:" in log:
            lines = [ln for ln in log.strip().splitlines() if ln.strip()]
            return "failed", "\n".join(lines[-6:])
        return ("stopped" if (path / "progress.json").exists() else "failed"), ""

    def list(self) -> list[JobInfo]:
        if not self.runs_dir.is_dir():
            return []
        jobs = []
        for d in sorted(self.runs_dir.iterdir()):
            if not d.is_dir() or not ((d / "config.json").exists() or (d / "job.json").exists()):
                continue
            progress = _read_json(d / "progress.json")
            status, error = self._status(d.name, d, progress)
            jobs.append(
                JobInfo(
                    d.name,
                    d,
                    status,
                    _read_json(d / "config.json"),
                    progress,
                    _read_metrics(d / "metrics.jsonl"),
                    error,
                )
            )
        return jobs

    def shutdown(self) -> None:
        """Jobs keep running when the server stops; only forget the handles."""
        self.procs.clear()
