"""The trained agents a lab can play, found on disk: shipped ones and every run's.

The runs directory is untrusted input, as for jobs: names are resolved inside their root
(no `..`, absolute paths or links out), a directory whose files do not read as an agent is
skipped (or, in `runs/`, searched once more as a sweep's output), and nothing here writes.
"""

from __future__ import annotations

from pathlib import Path

from agent import rundir
from agent.checkpoint import META, CheckpointError
from agent.runstate import read_policy_meta

DEFAULT_AGENT = "push-objgrip-futureactual"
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
        if live == n or (live not in names and not (root / n).is_symlink() and (root / n / META).is_file()):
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
        _found(self.checkpoints_dir, "", out, sweeps=False)
        _found(self.runs_dir, "runs/", out, sweeps=True)
        return out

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


def _is_run(path: Path) -> bool:
    """A run directory (its checkpoint may not exist yet), never searched as a sweep's."""
    return (path / rundir.CONFIG).exists()


def _found(root: Path, prefix: str, out: dict[str, dict], sweeps: bool) -> None:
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
            meta, _ = read_policy_meta(path)
        except (CheckpointError, ValueError, OSError):
            if sweeps and path.is_dir() and not (root / name).is_symlink() and not _is_run(path):
                _found(path, f"{prefix}{name}/", out, sweeps=False)  # a link in runs/ would list it twice
            continue
        out[prefix + name] = meta
