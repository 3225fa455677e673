"""What a run directory saves and how it is read back: the one owner of that layout.

    RUN/config.json      the TrainConfig (JSON)
    RUN/metrics.jsonl    one line per evaluation
    RUN/progress.json    status and counters (agent.rundir)
    RUN/checkpoint/      a policy: DDPG.policy_state() + `policy_meta` (agent.checkpoint format)
    RUN/resume/          everything to go on bit for bit: DDPG.state(), the replay buffer's
                         state under `replay.`, and the trainer's counters and RNG states

Each component says what it saves (`state()` / `load_state()` on DDPG, Normalizer and
EpisodeBuffer; `counters()` / `load_counters()` on the Trainer); this module only puts
those dicts into files and back, so a new saved field is an edit to one component.
The trainer, `--init` transfer, `load_policy`, sweeps and the lab all read through here.
"""

from __future__ import annotations

import fcntl
import json
import os
import platform
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from agent import checkpoint as ckpt
from agent import rundir
from agent.config import TrainConfig
from agent.goals import GoalSpace

REPLAY = "replay."


def versions() -> dict[str, str]:
    """The library versions a checkpoint was written with (a user comparing runs asks first)."""
    import gymnasium
    import gymnasium_robotics
    import mujoco
    import torch

    return {
        "python": platform.python_version(),
        "torch": torch.__version__,
        "numpy": np.__version__,
        "mujoco": mujoco.__version__,
        "gymnasium": gymnasium.__version__,
        "gymnasium_robotics": gymnasium_robotics.__version__,
    }


def policy_meta(cfg: TrainConfig, space: GoalSpace, act_dim: int, counters: dict[str, Any]) -> dict[str, Any]:
    """checkpoint/meta.json: what `load_policy` needs to rebuild the nets, and where the run was."""
    return {
        "env": cfg.env,
        "goal_space": space.name,
        "relabel": cfg.relabel,
        "preset": cfg.preset,
        "hidden": cfg.hidden,
        "layers": cfg.layers,
        "obs_dim": space.obs_dim,
        "goal_dim": space.dim,
        "act_dim": act_dim,
        "clip_obs": cfg.clip_obs,
        "amp": cfg.amp,
        "episodes": counters["episodes"],
        "env_steps": counters["env_steps"],
        "updates": counters["updates"],
        "config": cfg.to_json(),
        "versions": versions(),
    }


def save(
    run_dir: Path,
    policy: dict[str, np.ndarray],
    learner: dict[str, np.ndarray],
    replay: dict[str, np.ndarray],
    counters: dict[str, Any],
    meta: dict[str, Any],
) -> None:
    """Write `resume/` (self-contained) then `checkpoint/`, each replaced atomically.

    A crash between the two leaves a checkpoint one evaluation older than the resume
    state, which is harmless: resuming reads only `resume/`.
    """
    state = {**learner, **{REPLAY + k: v for k, v in replay.items()}}
    ckpt.write_tensor_dir(Path(run_dir) / rundir.RESUME, state, {"counters": counters})
    ckpt.write_tensor_dir(Path(run_dir) / rundir.CHECKPOINT, policy, meta)


def read_resume(run_dir: Path) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], dict[str, Any], str]:
    """(learner state, replay state, counters, source name) of a run's `resume/`."""
    source = Path(run_dir) / rundir.RESUME
    state, meta = ckpt.read_tensor_dir(ckpt.resolve_checkpoint(source))
    counters = meta.get("counters")
    if not isinstance(counters, dict):
        raise ckpt.CheckpointError(f"{source}/{ckpt.META}: no 'counters' object")
    learner = {k: v for k, v in state.items() if not k.startswith(REPLAY)}
    replay = {k[len(REPLAY) :]: v for k, v in state.items() if k.startswith(REPLAY)}
    return learner, replay, counters, str(source)


def resume_episodes(run_dir: Path) -> int | None:
    """The episode count of the run's saved resume state, or None when it has none (metadata only)."""
    if not has_resume(run_dir):
        return None
    counters = ckpt.read_meta(ckpt.resolve_checkpoint(Path(run_dir) / rundir.RESUME)).get("counters")
    episodes = counters.get("episodes") if isinstance(counters, dict) else None
    return episodes if isinstance(episodes, int) else None


def read_policy(path: Path) -> tuple[dict[str, np.ndarray], dict[str, Any], Path]:
    """(tensors, meta, directory) of a checkpoint, from a run dir, a checkpoint dir or a file in one."""
    directory = ckpt.resolve_checkpoint(Path(path))
    tensors, meta = ckpt.read_tensor_dir(directory)
    return tensors, meta, directory


def policy_stamp(path: Path) -> int:
    """Changes whenever a new checkpoint is written (its meta file's mtime, ns): what a watcher polls."""
    return (ckpt.resolve_checkpoint(Path(path)) / ckpt.META).stat().st_mtime_ns


def read_transfer_source(path: Path, space: GoalSpace) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """A trained policy to start `space`'s run from (`--init`); its dims must fit the new space.

    Also returns what was loaded ("checkpoint": the directory, and the source's env, space,
    episodes and weights hash), to keep in the new run's config: a path names whatever sits
    there now, and a shipped agent is replaced in place (a continuation even replaces its
    own source), so the path alone no longer says where a run started.
    """
    tensors, meta, directory = read_policy(path)
    if meta.get("goal_dim") != space.dim or meta.get("obs_dim") != space.obs_dim:
        raise ckpt.CheckpointError(
            f"{directory}: trained on {meta.get('env')}/{meta.get('goal_space')} "
            f"(goal_dim {meta.get('goal_dim')}), which cannot start {space.env}/{space.name} "
            f"(goal_dim {space.dim})"
        )
    loaded = {k: meta[k] for k in ("env", "goal_space", "episodes", "env_steps", "sha256") if k in meta}
    return tensors, {"checkpoint": str(directory), **loaded}


def has_resume(run_dir: Path) -> bool:
    """Whether `--resume` can continue this run (a crash between renames leaves `resume.old`)."""
    d = Path(run_dir)
    return (d / rundir.RESUME).exists() or (d / f"{rundir.RESUME}.old").exists()


#: What a trainer itself puts in a run directory (the lab's jobs add their job file and log
#: before it starts). A fresh run finds only these, or nothing: anything else means `--out`
#: points at someone's files, which a fresh start would overwrite or clean away.
OWN = (
    rundir.CONFIG,
    rundir.METRICS,
    rundir.PROGRESS,
    rundir.CHECKPOINT,
    rundir.RESUME,
    f"{rundir.CHECKPOINT}.old",
    f"{rundir.RESUME}.old",
    rundir.JOB,
    rundir.LOG,
    rundir.LOCK,
)


def check_fresh(run_dir: Path) -> None:
    """Refuse to start a new run in a directory that holds files this project did not write."""
    d = Path(run_dir)
    if not d.is_dir():
        return
    foreign = sorted(p.name for p in d.iterdir() if p.name not in OWN and not ckpt.is_temp_of(p.name, OWN))
    if foreign:
        shown = ", ".join(foreign[:5]) + (", ..." if len(foreign) > 5 else "")
        raise ValueError(f"{d} holds files that are not a run's ({shown}): give a new or empty directory")


@contextmanager
def exclusive(run_dir: Path) -> Iterator[None]:
    """One trainer per run directory at a time.

    Two (a resume started twice, one spec swept from two shells) would interleave their
    metrics and overwrite each other's checkpoints. An flock, unlike a pid in a file, goes
    away with its process however it dies, so a killed run never blocks its own resume.
    """
    # O_NOFOLLOW: a planted symlink must not make the lock create or open a file elsewhere.
    flags = os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW
    busy = RunBusy(f"{run_dir}: another process is training this run now")
    with flocked(Path(run_dir) / rundir.LOCK, flags, busy):
        yield


@contextmanager
def flocked(path: Path, flags: int, busy: Exception) -> Iterator[None]:
    """Hold an exclusive flock on `path` (opened with `flags`), or raise `busy` at once."""
    fd = os.open(path, flags, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise busy from None
        yield
    finally:
        os.close(fd)  # releases the lock


class RunBusy(RuntimeError):
    """The run directory is locked by a live trainer."""


def holds_run(run_dir: Path) -> bool:
    """Whether a run (a checkpoint or resume state) already lives here: a new run must not overwrite it."""
    d = Path(run_dir)
    return (d / rundir.CHECKPOINT).exists() or has_resume(d)


def read_config(run_dir: Path) -> TrainConfig:
    """The config of a run to resume."""
    file = Path(run_dir) / rundir.CONFIG
    if not file.is_file():
        raise ckpt.CheckpointError(f"{file}: missing; is {run_dir} a run directory?")
    try:
        d = json.loads(file.read_bytes().decode("utf-8"))
        if not isinstance(d, dict):
            raise TypeError(f"a JSON object, not {type(d).__name__}")
        return TrainConfig.from_json(d)
    except (ValueError, TypeError, RecursionError) as e:  # bad UTF-8, JSON, fields or values
        raise ckpt.CheckpointError(f"{file}: not a valid config ({e})") from None


def write_config(run_dir: Path, cfg: TrainConfig) -> None:
    ckpt.atomic_write_json(Path(run_dir) / rundir.CONFIG, cfg.to_json())


def append_metrics(run_dir: Path, line: dict[str, Any]) -> None:
    """One evaluation line, flushed to disk before the checkpoint that follows it."""
    with open(Path(run_dir) / rundir.METRICS, "a") as f:
        f.write(json.dumps(line) + "\n")
        f.flush()
        os.fsync(f.fileno())


def truncate_metrics(run_dir: Path, episodes: int) -> None:
    """Drop metric lines written after the state a run (re)starts from."""
    path = Path(run_dir) / rundir.METRICS
    if not path.exists():
        return
    keep = []
    for ln in path.read_text().splitlines():
        try:
            if json.loads(ln)["episodes"] <= episodes:
                keep.append(ln)
        except (json.JSONDecodeError, KeyError, TypeError):
            pass  # a line torn by a crash or a full disk
    ckpt.atomic_write_bytes(path, ("\n".join(keep) + "\n" if keep else "").encode())
