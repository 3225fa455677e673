"""Background training and transfer jobs: child processes that own a run directory.

The lab only starts, lists and cancels them; everything it shows is read back from
the run directory (`agent.rundir`), so jobs outlive a browser refresh and a server
restart shows past runs. The runs directory is untrusted input: only regular files
are read, with size caps and without blocking; a run whose files are odd is listed
as "unreadable (why)" and never breaks the list for the others. One index, shared by
every tab, rereads a run only when one of its files changed.

Cancel signals only a process this lab started (its own child handle) or one whose
pid *and* start time match what the trainer recorded, so a stale `progress.json`
whose pid was reused can never make the lab signal a stranger.
"""

from __future__ import annotations

import contextlib
import os
import signal
import stat
import subprocess
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from threading import Lock

from agent import rundir
from agent.checkpoint import atomic_write_json
from agent.goals import goal_space
from agent.runstate import read_transfer_source
from app.agents import Agents, safe_child
from app.paths import REPO
from app.train_process import train_command, train_config

MAX_EPISODES = 100_000
#: SIGTERM, then SIGKILL if the trainer has not exited by then. It saves at the end of the
#: batch of episodes under way first: a paper-preset batch (12 envs, 300 gradient steps) on a
#: core shared with other jobs, then a replay buffer of up to 1M transitions to write.
CANCEL_GRACE_S = 300.0
INDEX_TTL_S = 0.5  # tabs asking within this share one scan
#: Envs a transfer job may continue a Push agent on: the paper's transfer (Figure 4). Other
#: continuations are `protoge train --init`, for users who know what they are asking.
TRANSFER_ENVS = ("pushandreach",)
LOG_TAIL_BYTES = 1500
GONE = "its run directory is gone"  # what a live child's row says when its files were deleted


@dataclass(frozen=True, kw_only=True)
class JobSpec:
    """What the browser may ask for; `validate` defers to `TrainConfig`'s own checks."""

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
        if not isinstance(self.episodes, int) or not 1 <= self.episodes <= MAX_EPISODES:
            raise ValueError(f"episodes must be an integer in [1, {MAX_EPISODES}]")
        if not isinstance(self.seed, int) or not 0 <= self.seed < 2**31:
            raise ValueError("seed must be an integer in [0, 2^31)")
        if self.init is not None and self.env not in TRANSFER_ENVS:
            raise ValueError(
                f"a transfer job continues a Push agent on {', '.join(TRANSFER_ENVS)} (the paper's "
                f"transfer), not on {self.env!r}: train {self.env!r} from scratch instead"
            )
        train_config(self)


@dataclass
class JobInfo:
    name: str
    path: Path
    status: str  # running, done, failed, cancelled, stopped, "unreadable (why)"
    config: dict
    progress: dict
    metrics: list[dict]
    error: str = ""  # why it failed, or, while running, what is wrong with its files
    asked: int | None = None  # the episodes job.json asked for: a count before the trainer's first record

    @property
    def counts(self) -> tuple[int, int | None]:
        """(episodes done, episodes to train): the trainer's record, else (before its first
        record) the job's own request; None where neither says a count."""
        progress = rundir.Progress(self.progress)
        if progress.total is not None:
            return progress.episodes, progress.total
        asked = self.config.get("episodes", self.asked)
        return progress.episodes, asked if isinstance(asked, int) and not isinstance(asked, bool) else None

    @property
    def fraction(self) -> float:
        done, total = self.counts
        return min(1.0, max(0.0, done / total)) if total and total > 0 else 0.0


class JobManager:
    def __init__(self, runs_dir: Path, agents: Agents, max_running: int = 2):
        self.runs_dir = Path(runs_dir)
        self.agents = agents
        self.max_running = max_running
        self.procs: dict[str, subprocess.Popen] = {}
        # Jobs this server cancelled: a child killed before its SIGTERM handler was set
        # (while still importing) could not record "cancelled" itself.
        self.cancelled: set[str] = set()
        self.lock = Lock()  # launches and cancels, one at a time
        self._index_lock = Lock()
        self._index: dict[str, tuple[tuple, JobInfo]] = {}
        self._index_at = -1.0
        self._jobs: list[JobInfo] = []

    # -- starting and stopping -------------------------------------------------
    def launch(self, spec: JobSpec, owner: object = None) -> str:
        """Start a job, or refuse with the reason; the job limit holds under any concurrency."""
        spec.validate()
        # One thread each: a lab's jobs share the machine with the server, a browser and each
        # other, where one thread keeps its speed and two fall over (RESULTS, contention).
        extra = ["--threads", "1", "--actor-thread", "false", *spec.extra_args]
        kind = "train"
        if spec.init:
            init = self.agents.path(spec.init)
            # A broken source, or one whose dims do not fit, is refused now, not in the child.
            read_transfer_source(init, goal_space(spec.env, spec.goal))
            extra += ["--init", str(init)]
            kind = "transfer"
        cmd = train_command(spec.env, spec.goal, spec.relabel, spec.seed, spec.preset, spec.episodes, extra)
        with self.lock:
            running = [j.name for j in self.list(fresh=True) if j.status == "running"]
            if len(running) >= self.max_running:
                raise ValueError(
                    f"at most {self.max_running} jobs run at once ({', '.join(running)}); "
                    "cancel one or wait for it to finish"
                )
            try:
                name = self._start(spec, cmd, kind, None if owner is None else str(owner))
            except OSError as e:
                raise ValueError(f"cannot start a job in {self.runs_dir}: {e.strerror or e}") from None
        self._index_at = -1.0  # show it at once
        return name

    def _start(self, spec: JobSpec, cmd: list[str], kind: str, owner: str | None) -> str:
        self.runs_dir.mkdir(parents=True, exist_ok=True)
        stamp = time.strftime("%Y%m%d-%H%M%S")
        base = f"{rundir.run_name(spec.env, spec.goal, spec.relabel, spec.seed)}-{stamp}"
        name, k = base, 1
        while (self.runs_dir / name).exists():
            name, k = f"{base}-{k}", k + 1
        run = (self.runs_dir / name).resolve()  # the child runs in REPO: give it the full path
        run.mkdir()
        atomic_write_json(
            run / rundir.JOB,
            {
                "kind": kind,
                "spec": {**asdict(spec), "extra_args": list(spec.extra_args)},
                "cmd": cmd,
                "owner": owner,
                "started": time.time(),
            },
        )
        with open(run / rundir.LOG, "wb") as log:
            self.procs[name] = subprocess.Popen(
                [*cmd, "--out", str(run)],
                stdout=log,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                cwd=REPO,
                env={**os.environ, "OMP_WAIT_POLICY": "PASSIVE"},
                start_new_session=True,
            )
        return name

    def cancel(self, name: str) -> None:
        """SIGTERM to the job; the trainer then records "cancelled" and exits."""
        path = safe_child(self.runs_dir, name)
        with self.lock:
            proc = self.procs.get(name)
            if proc is not None and proc.poll() is None:
                if name in self.cancelled:  # a second SIGTERM would stop it before its save
                    raise ValueError(f"job {name} is already stopping (it saves at the end of its batch)")
                self.cancelled.add(name)
                os.killpg(proc.pid, signal.SIGTERM)  # our child leads its own process group
            else:
                progress = rundir.read_progress(path).record
                if not rundir.owner_alive(progress, path):
                    raise ValueError(f"job {name} is not running (its process is gone)")
                self.cancelled.add(name)
                os.kill(int(progress["pid"]), signal.SIGTERM)  # that process only, not a group
        if proc is not None:  # outside the lock: launches need not wait for this
            try:  # time to record "cancelled" itself, even on a machine this loaded
                code = proc.wait(timeout=CANCEL_GRACE_S)
            except subprocess.TimeoutExpired:
                proc.kill()
                code = proc.wait()
            if code in (-signal.SIGTERM, -signal.SIGKILL):  # killed by our signal, not failed on its own
                _record_early_cancel(path, proc.pid)
        self._index_at = -1.0

    def shutdown(self) -> None:
        """Jobs keep running when the server stops; only forget the handles."""
        self.procs.clear()

    # -- the shared index --------------------------------------------------------
    def running(self) -> list[str]:
        return [j.name for j in self.list() if j.status == "running"]

    def list(self, fresh: bool = False) -> list[JobInfo]:
        """Every run, oldest first; at most one scan per INDEX_TTL_S for all callers."""
        with self._index_lock:
            now = time.monotonic()
            if fresh or now - self._index_at >= INDEX_TTL_S:
                self._jobs = self._scan()
                self._index_at = now
            return list(self._jobs)

    def _scan(self) -> list[JobInfo]:
        try:
            entries = sorted(os.scandir(self.runs_dir), key=lambda e: e.name)
        except OSError:
            return []
        jobs, seen = [], set()
        for entry in entries:
            if not entry.is_dir(follow_symlinks=False):
                continue  # symlinked run dirs may point anywhere: not listed
            path = Path(entry.path)
            key = _files_key(path)
            if not (key[0] or key[1]):  # neither config.json nor job.json: not a run
                continue
            seen.add(entry.name)
            cached = self._index.get(entry.name)
            info = cached[1] if cached and cached[0] == key else _read_job(entry.name, path)
            self._index[entry.name] = (key, info)
            jobs.append(self._with_status(info))
        for gone in set(self._index) - seen:
            del self._index[gone]
        # A child whose run directory was deleted under it still runs (until its next save
        # fails): listed, so it counts toward the limit and can be cancelled.
        for name, proc in self.procs.items():
            if name not in seen and proc.poll() is None:
                jobs.append(JobInfo(name, self.runs_dir / name, "running", {}, {}, [], GONE))
        return sorted(jobs, key=lambda j: j.name)  # oldest first, as the names' stamps say

    def _with_status(self, info: JobInfo) -> JobInfo:
        """Status from the files plus whether the recorded process still runs."""
        proc = self.procs.get(info.name)
        alive = proc is not None and proc.poll() is None  # a child of this lab, still running
        if info.status.startswith("unreadable"):
            # Its files say nothing trustworthy, but a child of ours that still runs is running:
            # it counts toward the limit and can be cancelled.
            return _replace(info, "running", info.status) if alive else info
        recorded = info.progress.get("status")
        if alive or (
            proc is None and recorded == rundir.RUNNING and rundir.owner_alive(info.progress, info.path)
        ):
            return _replace(info, "running")
        if recorded in (rundir.DONE, rundir.CANCELLED):
            return _replace(info, recorded)
        if info.name in self.cancelled:
            return _replace(info, rundir.CANCELLED)
        if recorded == rundir.FAILED:
            return _replace(info, "failed", str(info.progress.get("error", "")) or _tail(info.path))
        code = proc.returncode if proc is not None else None
        if code is not None and code > 0:  # it exited with an error before recording one
            return _replace(info, "failed", _tail(info.path))
        # Killed (SIGKILL, power loss) before it could say so, or never started.
        return _replace(
            info, "stopped" if info.progress else "failed", "" if info.progress else _tail(info.path)
        )


_WATCHED = (rundir.CONFIG, rundir.JOB, rundir.PROGRESS, rundir.METRICS, rundir.LOG)


def _files_key(path: Path) -> tuple:
    """(inode, mtime, ctime, size, type) of each watched file; a change in any means "read again".

    The inode catches an atomic replace (temp file + rename) that kept size and mtime."""
    key = []
    for name in _WATCHED:
        try:
            st = os.lstat(path / name)
            key.append((st.st_ino, st.st_mtime_ns, st.st_ctime_ns, st.st_size, stat.S_IFMT(st.st_mode)))
        except OSError:
            key.append(None)
    return tuple(key)


def _record_early_cancel(path: Path, pid: int) -> None:
    """A job cancelled before its trainer set its SIGTERM handler (still importing) dies
    without a word; its files must still say "cancelled" to the next server, which cannot
    know this one cancelled it and would call a job with no record "failed"."""
    if rundir.read_progress(path).record:
        return  # the trainer recorded how it ended
    with contextlib.suppress(OSError, rundir.UnreadableFile):
        spec = rundir.read_json_object(path / rundir.JOB).get("spec")
        total = spec.get("episodes") if isinstance(spec, dict) else None
        atomic_write_json(
            path / rundir.PROGRESS,
            rundir.progress_record(rundir.CANCELLED, pid, episodes=0, total_episodes=total),
        )


def _read_job(name: str, path: Path) -> JobInfo:
    try:
        config = rundir.read_json_object(path / rundir.CONFIG)
        job = rundir.read_json_object(path / rundir.JOB)  # its owner and command are for people
        progress = rundir.read_json_object(path / rundir.PROGRESS)
        metrics = rundir.read_metrics(path / rundir.METRICS)
    except rundir.UnreadableFile as e:
        return JobInfo(name, path, f"unreadable ({e})", {}, {}, [])
    spec = job.get("spec")
    asked = spec.get("episodes") if isinstance(spec, dict) else None  # counts() checks its type
    return JobInfo(name, path, "", config, progress, metrics, asked=asked)


def _replace(info: JobInfo, status: str, error: str = "") -> JobInfo:
    return JobInfo(info.name, info.path, status, info.config, info.progress, info.metrics, error, info.asked)


def _tail(path: Path) -> str:
    try:
        data = rundir.read_regular(path / rundir.LOG, LOG_TAIL_BYTES, tail=True)
    except (OSError, rundir.UnreadableFile):
        return ""
    lines = [ln for ln in data.decode("utf-8", "replace").strip().splitlines() if ln.strip()]
    return "\n".join(lines[-6:])
