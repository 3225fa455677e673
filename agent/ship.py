"""Shipping: a run's checkpoint becomes an agent in `checkpoints/NAME`, with its own eval.json.

A shipped agent is what the lab plays and what `tests/test_shipped_agents.py` re-checks,
so it must be self-contained and honest: the verified checkpoint, the config it was
trained with, the part of its curve that the checkpoint has trained (a live run's
metrics.jsonl is ahead of its last checkpoint), and an eval.json measured on exactly the
files shipped. Everything is built in a hidden sibling directory and swapped in at the
end, under a lock on the agents directory, so a crash, a bad source, a failed evaluation
or a second ship at the same time leaves the previous agent as it was.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from agent import checkpoint as ckpt
from agent import rundir, runstate
from agent.config import RELABEL_STRATEGIES
from agent.evaluate import evaluate_policy
from agent.policy import load_policy

EVAL = "eval.json"
#: One path component, never hidden (hidden names are the builder's temps, which the lab
#: skips) and never a swap's `.old`/`.new`.
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+-]*")
#: Whatever the shipper's umask: a shipped agent is for others to read (the lab, a class).
FILE_MODE, DIR_MODE = 0o644, 0o755
#: A live run replaces its checkpoint every few minutes; a read that straddles the swap
#: fails its hash check and is simply read again.
READ_TRIES, READ_PAUSE_S = 3, 0.5


class ShipError(ValueError):
    """The run cannot be shipped under that name; nothing was changed."""


def default_name(meta: dict[str, Any]) -> str:
    """The convention the lab and the shipped-agent test read: env, goal space, relabel."""
    return f"{meta['env']}-{meta['goal_space']}-{meta['relabel']}"


def check_name(name: str, meta: dict[str, Any]) -> None:
    if not _NAME.fullmatch(name) or name.endswith((".old", ".new")):
        raise ShipError(f"{name!r}: an agent's name is one plain file name (letters, digits, . _ + -)")
    if not name.startswith(f"{meta['env']}-{meta['goal_space']}-"):
        raise ShipError(
            f"{name!r}: a {meta['env']} {meta['goal_space']} agent's name starts with "
            f"'{meta['env']}-{meta['goal_space']}-' (the lab and tests read env and goal space from it)"
        )


def _read_source(source: Path) -> tuple[dict, dict[str, Any]]:
    """One verified read of tensors and meta, with the fields shipping itself relies on
    checked (the rest `load_policy` checks on the built copy)."""
    for attempt in range(READ_TRIES):
        try:
            tensors, meta = ckpt.read_tensor_dir(source)
            break
        except ckpt.CheckpointError:
            if attempt == READ_TRIES - 1:
                raise
            time.sleep(READ_PAUSE_S)
    where = source / ckpt.META
    fields = (("env", str), ("goal_space", str), ("relabel", str), ("episodes", int), ("config", dict))
    for key, kind in fields:
        value = meta.get(key)
        if not isinstance(value, kind) or isinstance(value, bool):
            raise ckpt.CheckpointError(f"{where}: field {key!r} must be a {kind.__name__}, got {value!r}")
    if meta["relabel"] not in RELABEL_STRATEGIES:
        raise ckpt.CheckpointError(f"{where}: relabel {meta['relabel']!r} is not one of {RELABEL_STRATEGIES}")
    return tensors, meta


def _run_dir(source: Path) -> Path:
    """The run whose metrics.jsonl is the curve of the checkpoint `source`."""
    return source.parent if source.name in (rundir.CHECKPOINT, f"{rundir.CHECKPOINT}.old") else source


def _curve(run_dir: Path, episodes: int) -> list[dict[str, Any]]:
    """The run's evaluations up to the checkpoint's episode count."""
    return [m for m in rundir.read_metrics(run_dir / rundir.METRICS) if m["episodes"] <= episodes]


def _own_init(config: dict[str, Any], dest: Path) -> None:
    """A continuation of the agent it replaces would name itself as its start: say which one.

    The hash the run recorded when it loaded its source is the one it started from; the
    agent at `dest` now is only that one if nobody shipped there since (older runs recorded
    no hash: then the one at `dest` is named)."""
    extra = config.get("extra")
    init = extra.get("init") if isinstance(extra, dict) else None
    if isinstance(init, str) and dest.is_dir() and Path(init).resolve() == dest.resolve():
        loaded = extra.get("init_source")
        if isinstance(loaded, dict) and isinstance(loaded.get("sha256"), str):
            extra["init"] = f"{init} (the agent it loaded from there, weights sha256 {loaded['sha256'][:12]})"
            return
        try:
            sha = ckpt.read_meta(dest)["sha256"][:12]
        except ckpt.CheckpointError:
            sha = "unreadable"
        extra["init"] = f"{init} (the agent shipped there before, weights sha256 {sha})"


def _existing(dest: Path) -> Path | None:
    """The agent now at `dest` (or, after a crash between a swap's renames, at `dest.old`)."""
    for d in (dest, dest.with_name(dest.name + ".old")):
        if d.is_symlink():
            raise ShipError(f"{d}: a symbolic link (not followed); remove it or ship under another name")
        if d.exists():
            if not d.is_dir():
                raise ShipError(f"{d}: exists and is not a directory")
            try:
                ckpt.read_meta(d)
            except ckpt.CheckpointError as e:
                raise ShipError(f"{d}: holds something that is not an agent ({e}); left as it is") from None
            return d
    return None


def _previous_eval(agent: Path | None) -> dict[str, Any]:
    if agent is None:
        return {}
    try:
        return rundir.read_json_object(agent / EVAL)
    except rundir.UnreadableFile as e:  # a damaged eval.json must not block its own repair
        return {"unreadable": f"{agent}: {e}"}


def ship(
    run: Path,
    into: Path,
    name: str | None = None,
    episodes: int = 200,
    seed: int = 123,
    replace: bool = False,
    progress: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """Ship the checkpoint of `run` (a run or checkpoint directory) as `into/name`.

    Returns where it went (`shipped`), the new eval.json, `curve_points` (evaluations in the
    shipped metrics.jsonl) and `previous`, the replaced agent's eval.json ({} if none), so
    the caller sees at once whether the new agent is the better one.
    """
    source = ckpt.resolve_checkpoint(Path(run))
    tensors, meta = _read_source(source)
    name = name or default_name(meta)
    check_name(name, meta)
    into = Path(into)
    if into.exists() and not into.is_dir():
        raise ShipError(f"{into}: a file, not a directory (--into names where agents live)")
    into.mkdir(parents=True, exist_ok=True)
    dest = into / name
    # One ship at a time per agents directory: the existence check and the swap must see the
    # same directory, and a stale temp may only be swept when no ship is building it.
    busy = ShipError(f"{into}: another `protoge ship` is writing here now")
    with runstate.flocked(into, os.O_RDONLY | os.O_DIRECTORY, busy):
        existing = _existing(dest)
        if existing is not None and not replace:
            raise ShipError(f"{existing} already holds an agent; pass --replace to put this one in its place")
        previous = _previous_eval(existing)
        ckpt.remove_stale_temps(into, [name])  # a killed ship's build; none is running (the lock)
        # The config the checkpoint was trained with (a resumed run's config.json may have moved on).
        config = json.loads(json.dumps(meta["config"]))
        _own_init(config, dest)
        meta = {k: v for k, v in meta.items() if k not in ("format", "sha256", "tensors")}
        meta["config"] = config
        meta["shipped_from"] = str(run)
        curve = _curve(_run_dir(source), meta["episodes"])

        new = Path(tempfile.mkdtemp(prefix=f".{name}.new.", dir=into))
        try:
            ckpt.write_tensor_files(new, tensors, meta)
            ckpt.atomic_write_json(new / rundir.CONFIG, config)
            lines = "".join(json.dumps(m) + "\n" for m in curve)
            ckpt.atomic_write_bytes(new / rundir.METRICS, lines.encode())
            result = evaluate_policy(load_policy(new), episodes, seed, progress=progress)
            ckpt.atomic_write_json(new / EVAL, result)
            for p in new.iterdir():
                p.chmod(FILE_MODE)
            new.chmod(DIR_MODE)
            ckpt.swap_in(new, dest)
        except BaseException:
            shutil.rmtree(new, ignore_errors=True)
            raise
    return {"shipped": str(dest), **result, "curve_points": len(curve), "previous": previous}
