"""A run directory's small files: their names, the progress record, and reading them safely.

The trainer writes `progress.json` (status, counters, its pid and that process's start
time); anything that shows runs (the lab, `protoge sweep`) reads it back. A run
directory is input that anyone with access to the runs dir may have written, so
readers take only regular files, read at most a few MB without blocking (a FIFO named
`progress.json` must not freeze a reader) and report what is wrong instead of raising.
"""

from __future__ import annotations

import errno
import json
import os
import stat
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

CONFIG = "config.json"
METRICS = "metrics.jsonl"
PROGRESS = "progress.json"
CHECKPOINT = "checkpoint"
RESUME = "resume"
JOB = "job.json"
LOG = "job.log"
LOCK = ".train.lock"

#: Terminal statuses the trainer records itself.
DONE, FAILED, CANCELLED, RUNNING = "done", "failed", "cancelled", "running"
MAX_JSON_BYTES = 1 << 20
MAX_METRICS_BYTES = 8 << 20


def run_name(env: str, goal: str, relabel: str, seed: int) -> str:
    """A run's directory name, e.g. `push-objgrip-futureactual-s0` (CLI, sweeps and lab jobs)."""
    return f"{env}-{goal}-{relabel}-s{seed}"


class UnreadableFile(ValueError):
    """A run file that is not a regular file, too big, or not what it should be."""


def process_start_ticks(pid: int) -> int | None:
    """When process `pid` started (clock ticks since boot), or None if there is none.

    A pid alone names a process only while it lives; once reused it names another.
    The pair (pid, start time) names one process for good, so a stale record can
    never make a reader signal a stranger.
    """
    try:
        text = Path(f"/proc/{int(pid)}/stat").read_text()
    except (OSError, ValueError):
        return None
    fields = text[text.rfind(")") + 2 :].split()  # the name in (...) may hold spaces
    if fields[0] == "Z":
        return None  # a zombie has finished
    return int(fields[19])


def read_regular(path: Path, limit: int, tail: bool = False) -> bytes:
    """The bytes of a regular file (the last `limit` with `tail`), never blocking.

    Raises FileNotFoundError when absent and UnreadableFile for anything else odd.
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOFOLLOW)
    except OSError as e:
        if e.errno == errno.ENOENT:
            raise FileNotFoundError(path) from None
        if e.errno == errno.ELOOP:  # O_NOFOLLOW: a run dir is anyone's, its links may point anywhere
            raise UnreadableFile(f"{path.name}: a symbolic link (not followed)") from None
        raise UnreadableFile(f"{path.name}: {e.strerror}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise UnreadableFile(f"{path.name}: not a regular file")
        if st.st_size > limit and not tail:
            raise UnreadableFile(f"{path.name}: {st.st_size} bytes, more than {limit}")
        if tail and st.st_size > limit:
            os.lseek(fd, st.st_size - limit, os.SEEK_SET)
        chunks, left = [], limit
        while left > 0:
            b = os.read(fd, min(left, 1 << 16))
            if not b:
                break
            chunks.append(b)
            left -= len(b)
        return b"".join(chunks)
    finally:
        os.close(fd)


def read_json_object(path: Path) -> dict[str, Any]:
    """A JSON object file; {} when absent, UnreadableFile when it is anything else."""
    try:
        data = read_regular(path, MAX_JSON_BYTES)
    except FileNotFoundError:
        return {}
    return json_object(data, path.name)


def json_object(data: bytes, name: str) -> dict[str, Any]:
    """The JSON object in `data` (file `name`, for the error), or UnreadableFile."""
    try:
        value = json.loads(data)
    except (ValueError, UnicodeDecodeError, RecursionError):
        raise UnreadableFile(f"{name}: not JSON (being written, or damaged)") from None
    if not isinstance(value, dict):
        raise UnreadableFile(f"{name}: a JSON {type(value).__name__}, not an object")
    return value


def read_metrics(path: Path) -> list[dict[str, Any]]:
    """Evaluation lines (objects with numeric `episodes` and `test_success`); others skipped."""
    try:
        data = read_regular(path, MAX_METRICS_BYTES, tail=True)
    except FileNotFoundError:
        return []
    out = []
    for line in data.decode("utf-8", "replace").splitlines():
        try:
            m = json.loads(line)
        except (ValueError, RecursionError):
            continue  # the line being written right now, or the cut first line of a tail
        if (
            isinstance(m, dict)
            and isinstance(m.get("episodes"), int | float)
            and isinstance(m.get("test_success"), int | float)
        ):
            out.append(m)
    return out


@dataclass(frozen=True)
class Progress:
    """How far a run is, as its `progress.json` says.

    Sweeps, figures and benches all ask "finished, and how far?" of runs that may be
    mid-write, damaged or never started; one reader answers them all, so they agree.
    A missing or unreadable record reads as nothing (no status, 0 episodes).
    """

    record: dict[str, Any] = field(default_factory=dict)

    @property
    def status(self) -> str | None:
        status = self.record.get("status")
        return status if isinstance(status, str) else None

    @property
    def episodes(self) -> int:
        return _count(self.record.get("episodes")) or 0

    @property
    def total(self) -> int | None:
        return _count(self.record.get("total_episodes"))

    def finished(self, at_least: int = 0) -> bool:
        """Done, with at least `at_least` episodes: a run done at a smaller budget grows by `--resume`."""
        return self.status == DONE and self.episodes >= at_least

    def time_left(self, metrics: list[dict[str, Any]], total: int | None = None) -> str:
        """Roughly how long the episodes up to `total` (default: the record's) take at the
        run's own pace ("12 min"), or "-" with nothing left or no pace to go by."""
        budget = self.total if total is None else total
        speed = pace(metrics, self.record)
        if budget is None or speed is None or budget <= self.episodes:
            return "-"
        return duration((budget - self.episodes) / speed)

    def how_far(self) -> str:
        """E.g. "1,704 of 4,000 episodes", or "not started" when the record says no total."""
        if self.total is None or _count(self.record.get("episodes")) is None:
            return "not started"
        return f"{self.episodes:,} of {self.total:,} episodes"


def pace(metrics: list[dict[str, Any]], now: dict[str, Any] | None = None, points: int = 5) -> float | None:
    """Episodes per second of the run's own wall time, over its last `points` evaluations and
    `now` (its progress record, written after every batch, so one evaluation is enough).

    Why from the files and not the clock: a run's `wall_s` counts only the time it trained
    (it survives a resume, and the time between a stop and its resume is not in it), so the
    estimate is what the run will take once it runs, whenever that is. A run frozen by
    SIGSTOP mid-batch does count the freeze, until its next evaluations push it out. Never
    from episode 0: the warm-up episodes train nothing and would make every estimate too
    short. None when there are not two timed points to measure between.
    """
    timed = [m for m in [*metrics[-points:], now or {}] if _timed(m)]
    if len(timed) < 2:
        return None
    episodes, seconds = timed[-1]["episodes"] - timed[0]["episodes"], timed[-1]["wall_s"] - timed[0]["wall_s"]
    return episodes / seconds if episodes > 0 and seconds > 0 else None


def _timed(m: dict[str, Any]) -> bool:
    return all(
        isinstance(m.get(k), int | float) and not isinstance(m.get(k), bool) for k in ("episodes", "wall_s")
    )


def duration(seconds: float) -> str:
    """A rough human duration ("40 s", "12 min", "3.5 h"): an estimate, so no false precision."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 90 * 60:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def _count(value: Any) -> int | None:
    return value if isinstance(value, int) and not isinstance(value, bool) else None


def read_progress(run_dir: Path) -> Progress:
    """The run's `Progress`; never raises for a missing, damaged or odd file."""
    try:
        return Progress(read_json_object(Path(run_dir) / PROGRESS))
    except UnreadableFile:
        return Progress()


def progress_record(status: str, pid: int, **fields: Any) -> dict[str, Any]:
    """What `progress.json` holds: the status, the writer's identity, the counters."""
    return {"status": status, **fields, "pid": pid, "pid_start": process_start_ticks(pid)}


def owner_alive(progress: dict[str, Any], run_dir: Path) -> bool:
    """Whether the process that wrote `progress` is still that process, training `run_dir`.

    The pid and start time must match, and the process must be ours (same uid) and a
    `train` command naming this run directory: a record anyone could write by copying a
    live process's start time from /proc cannot aim a reader at that process.
    """
    pid, start = progress.get("pid"), progress.get("pid_start")
    if not isinstance(pid, int) or isinstance(pid, bool) or pid <= 0 or not isinstance(start, int):
        return False  # records without a start time cannot be trusted to name a process
    if process_start_ticks(pid) != start:
        return False
    try:
        if os.stat(f"/proc/{pid}").st_uid != os.getuid():
            return False
        args = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        cwd = Path(os.readlink(f"/proc/{pid}/cwd"))  # its relative paths are relative to this
    except OSError:
        return False
    argv = [a.decode("utf-8", "replace") for a in args if a]
    if "train" not in argv:
        return False
    here = Path(run_dir).resolve()
    return any(_same_dir(cwd / a, here) for a in argv)


def _same_dir(path: Path, here: Path) -> bool:
    try:
        return path.resolve() == here
    except (OSError, RuntimeError, ValueError):
        return False
