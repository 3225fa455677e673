"""The trained agents a lab can play, found on disk: shipped ones and every run's.

The runs directory is untrusted input, as for jobs: names are resolved inside their root
(no `..`, absolute paths or links out), a directory whose files do not read as an agent is
skipped (or, in `runs/`, searched once more as a sweep's output), and nothing here writes.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

from agent import rundir
from agent.checkpoint import META, CheckpointError, read_meta, resolve_checkpoint

DEFAULT_AGENT = "push-objgrip-futureactual"
#: A meta file changed this recently is read again at the next look, not cached: file times
#: are coarse (a kernel tick), so an edit in place within the same tick as the last read
#: would keep the same stat key (git's "racy clean" problem, solved the same way).
RACY_NS = 2_000_000_000
#: Goal spaces an env's first agent is picked from, the paper's choice first.
PREFERRED_SPACES = ("objgrip", "obj-0.03", "grip", "all", "obj")


def safe_child(root: Path, name: str) -> Path:
    """`root/name` if it stays inside root (no `..`, absolute paths or symlinks out)."""
    root = root.resolve()
    if not name or "/" in name or "\\" in name or name in (".", ".."):
        raise ValueError(f"invalid name {name!r}")
    path = (root / name).resolve()
    if path.parent != root:
        raise ValueError(f"{name!r} resolves outside {root}")
    return path


def _agent_names(root: Path) -> list[str]:
    """The names under `root` that may hold an agent. Hidden ones are being built (`protoge
    ship`); `NAME.old` is the agent NAME itself when a crash came between a swap's two
    renames (resolve_checkpoint reads it under NAME), else the swap's leftover."""
    names = {p.name for p in root.iterdir() if not p.name.startswith(".")}
    out = set()
    for n in names:
        live = n.removesuffix(".old")
        if live == n or (live not in names and not (root / n).is_symlink() and _is_file(root / n / META)):
            out.add(live)
        elif live not in names:
            out.add(n)  # a run that merely ends in .old
    return sorted(out)


class Agents:
    """Trained agents the lab can play: `checkpoints/*`, `runs/*/checkpoint`, and a sweep's
    runs one level further down (`runs/<sweep>/<run>/checkpoint`, where `protoge sweep` puts them)."""

    #: Seconds between a tab's looks for agents added or deleted on disk: runs come from this
    #: lab's jobs, the CLI and other machines alike, and a job's end is not the only news.
    rescan_every_s = 5.0

    def __init__(self, runs_dir: Path, checkpoints_dir: Path):
        self.runs_dir = Path(runs_dir)
        self.checkpoints_dir = Path(checkpoints_dir)
        # meta file -> (its stat key, its parsed meta), from the last listing. Every tab looks
        # twice per `rescan_every_s`, and a sweep's runs/ holds hundreds of checkpoints: an
        # unchanged file is stat-ed, not read and parsed again. A published dict is never
        # changed (each listing builds a new one), so tabs listing at once need no lock.
        self._metas: dict[Path, tuple[tuple[int, ...], dict[str, Any]]] = {}

    def public(self, text: str) -> str:
        """`text` with the lab's two directories written as the lab names them (`runs/`,
        `checkpoints/`): a refusal shown in any visitor's tab says which agent, not where the
        server keeps its files (the server's log keeps the full path)."""
        forms = {
            (form, shown)
            for root, shown in ((self.runs_dir, "runs"), (self.checkpoints_dir, "checkpoints"))
            for form in (str(root.resolve()), str(root.absolute()))
        }
        for form, shown in sorted(forms, key=lambda f: -len(f[0])):  # a root inside the other first
            text = text.replace(form, shown)
        return text

    def list(self) -> dict[str, dict]:
        """name -> metadata, for every readable checkpoint (unreadable ones are skipped)."""
        out: dict[str, dict] = {}
        seen: dict[Path, tuple[tuple[int, ...], dict[str, Any]]] = {}
        read = partial(self._read_meta, seen=seen)
        _found(self.checkpoints_dir, "", out, read, sweeps=False)
        _found(self.runs_dir, "runs/", out, read, sweeps=True)
        self._metas = seen  # entries of agents gone from disk go with the old dict
        return out

    def _read_meta(self, path: Path, seen: dict) -> dict[str, Any]:
        """A checkpoint's meta, parsed again only when its file changed. Checkpoints are
        written by rename, so a new one is a new inode; a file replaced between the stat and
        the read is cached under the old key and read again at the next look."""
        file = resolve_checkpoint(path) / META
        st = os.stat(file)
        key = (st.st_dev, st.st_ino, st.st_mtime_ns, st.st_ctime_ns, st.st_size)
        hit = self._metas.get(file)
        meta = hit[1] if hit is not None and hit[0] == key else read_meta(file.parent)
        if time.time_ns() - st.st_mtime_ns > RACY_NS:
            seen[file] = (key, meta)
        return meta

    def names(self, env: str) -> list[str]:
        return [n for n, m in self.list().items() if m.get("env") == env]

    def default_env(self) -> str:
        meta = self.list().get(DEFAULT_AGENT)
        return str(meta["env"]) if meta else "push"

    def default_agent(self, env: str) -> str | None:
        """What an env opens on: the lab's default, else the paper's method for that env
        (OBJGRIP, Slide's epsilon Protoge, Reach's gripper goal) with futureactual, shipped
        agents before runs; an alphabetical first pick would open Push on ALL."""
        agents = {n: m for n, m in self.list().items() if m.get("env") == env}
        if DEFAULT_AGENT in agents:
            return DEFAULT_AGENT

        def rank(name: str) -> tuple:
            meta = agents[name]
            space = str(meta.get("goal_space"))
            return (
                name.startswith("runs/"),
                PREFERRED_SPACES.index(space) if space in PREFERRED_SPACES else len(PREFERRED_SPACES),
                meta.get("relabel") != "futureactual",
                name,
            )

        return min(agents, key=rank) if agents else None

    def path(self, name: str) -> Path:
        if name.startswith("runs/"):
            parts = name[len("runs/") :].split("/")
            if len(parts) > 2:
                raise ValueError(f"invalid name {name!r}: runs/RUN or runs/SWEEP/RUN")
            path = self.runs_dir
            for part in parts:
                path = safe_child(path, part)
            if len(parts) == 2 and _is_run(path.parent):
                raise ValueError(f"invalid name {name!r}: {parts[0]} is a run, not a sweep's directory")
            return path
        return safe_child(self.checkpoints_dir, name)


def _is_file(path: Path) -> bool:
    """Path.is_file, False where it may not look (Python 3.11's raises for EACCES): one
    unreadable entry in a shared runs/ must not hide every other agent."""
    try:
        return path.is_file()
    except OSError:
        return False


def _is_run(path: Path) -> bool:
    """A run directory (its checkpoint may not exist yet), never searched as a sweep's."""
    return (path / rundir.CONFIG).exists()


def _found(
    root: Path, prefix: str, out: dict[str, dict], read: Callable[[Path], dict[str, Any]], sweeps: bool
) -> None:
    """Add the agents under `root` to `out`. With `sweeps`, a directory that is neither an
    agent nor a run (no config.json) is read as a sweep's output and searched once more."""
    if not root.is_dir():
        return
    for name in _agent_names(root):
        try:
            path = safe_child(root, name)
        except ValueError:
            continue  # a link out of root
        try:
            meta = read(path)
        except (CheckpointError, ValueError, OSError):
            try:
                if sweeps and path.is_dir() and not (root / name).is_symlink() and not _is_run(path):
                    # Never through a link in runs/: it would list the same runs twice.
                    _found(path, f"{prefix}{name}/", out, read, sweeps=False)
            except OSError:
                pass  # a directory this user may not enter (another user's private run)
            continue
        out[prefix + name] = meta
