"""Checkpoints: tensors in safetensors, metadata in JSON, written atomically.

Nothing is ever unpickled. A checkpoint directory holds `weights.safetensors` (actor,
critic, normalizer statistics) and `meta.json` (env, goal space, config, versions,
the SHA-256 of the weights file and every tensor's shape and dtype). Loading checks
all of it and names the file and the problem when something is off.

A directory is replaced in two renames (`new` -> live after live -> `old`), so a
crash at any moment leaves either the previous or the new checkpoint readable;
`resolve_checkpoint` falls back to `.old` when the crash came between the renames.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import shutil
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.numpy import load as st_load_bytes
from safetensors.numpy import save as st_save_bytes

from agent import rundir
from agent.normalizer import Normalizer

FORMAT = "protoge-checkpoint/1"
WEIGHTS = "weights.safetensors"
META = "meta.json"
MAX_FILE_BYTES = 2 * 1024**3  # refuse anything larger before reading it
MAX_META_BYTES = 1024**2
#: What a policy checkpoint holds, by tensor-name prefix: the networks that act and value,
#: and the input normalizers. The learner writes these and the loader accepts only these.
POLICY_PARTS = ("actor", "critic")
NORMALIZERS = ("obs_norm", "goal_norm")


class CheckpointError(ValueError):
    """A checkpoint that cannot be used; the message names the file and the reason."""


def umask() -> int | None:
    """The process's umask as Linux reports it, or None where it cannot be read without
    setting it (`os.umask` sets it for every thread at once: another thread's file made in
    that moment would get the wrong mode)."""
    with contextlib.suppress(OSError, ValueError, IndexError, StopIteration):
        status = Path("/proc/self/status").read_text()
        return int(next(line for line in status.splitlines() if line.startswith("Umask:")).split()[1], 8)
    return None


def _plain_mode(fd_or_path: int | Path, full: int) -> None:
    """Give a mkstemp/mkdtemp result the mode plain creation would (`full` less the umask).
    Best effort: where the umask is unknown, or the filesystem refuses chmod (some CIFS and
    FUSE mounts), it stays private, which loses nothing."""
    mask = umask()
    if mask is None:
        return
    with contextlib.suppress(OSError):
        if isinstance(fd_or_path, int):
            os.fchmod(fd_or_path, full & ~mask)
        else:
            fd_or_path.chmod(full & ~mask)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write via a temp file in the same directory, fsync, then rename over `path`.

    The file gets the mode a plain `open(path, "w")` would give it (0666 less the umask),
    not mkstemp's private 0600: a run's files and figures stay readable where the user's
    other files are (a class sharing one machine, a web directory).
    """
    path = Path(path)
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.tmp.", dir=path.parent)
        _plain_mode(fd, 0o666)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as e:
        if tmp is not None:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
        if isinstance(e, OSError) and e.filename != str(path.parent):
            e.filename, e.filename2 = str(path), None  # the user's path, not our temp file's
        raise


def atomic_write_json(path: Path, obj: Any) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=1, sort_keys=True) + "\n").encode())


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def write_tensor_files(directory: Path, tensors: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
    """Write the two checkpoint files into `directory`: the weights, then the meta.json
    that vouches for them (hash and manifest)."""
    arrays = {k: np.ascontiguousarray(v) for k, v in tensors.items()}
    blob = st_save_bytes(arrays)
    meta = dict(meta)
    meta["format"] = FORMAT
    meta["sha256"] = _sha256(blob)
    meta["tensors"] = {k: {"shape": list(v.shape), "dtype": str(v.dtype)} for k, v in arrays.items()}
    atomic_write_bytes(Path(directory) / WEIGHTS, blob)
    atomic_write_json(Path(directory) / META, meta)


def write_tensor_dir(directory: Path, tensors: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
    """Write `tensors` + `meta` as a checkpoint directory, replacing it atomically."""
    directory = Path(directory)
    directory.parent.mkdir(parents=True, exist_ok=True)
    new = Path(tempfile.mkdtemp(prefix=f".{directory.name}.new.", dir=directory.parent))
    try:
        _plain_mode(new, 0o777)  # as mkdir would make it, not mkdtemp's 0700
        write_tensor_files(new, tensors, meta)
        swap_in(new, directory)
    except BaseException:
        shutil.rmtree(new, ignore_errors=True)
        raise


def swap_in(new: Path, directory: Path) -> None:
    """Put the finished directory `new` in place of `directory` (see the module docstring).

    An `.old` beside a live directory is a finished swap's leftover; without one it is the
    live copy itself (a crash came between the renames), so it goes only once `new` is in."""
    old = directory.with_name(directory.name + ".old")
    if old.exists() and directory.exists():
        shutil.rmtree(old)
    if directory.exists():
        os.replace(directory, old)
    os.replace(new, directory)
    if old.exists():
        shutil.rmtree(old)


#: The random part mkstemp/mkdtemp append: 8 characters from their alphabet.
_TEMP = re.compile(r"^\.(?P<name>.+)\.(?:new|tmp)\.[a-z0-9_]{8}$")


def is_temp_of(filename: str, names: Iterable[str]) -> bool:
    """Whether `filename` is a temp that the writers above make for one of `names`."""
    m = _TEMP.match(filename)
    return m is not None and m.group("name") in set(names)


def remove_stale_temps(directory: Path, names: Iterable[str]) -> None:
    """Drop half-written temps of `names` that a crash left behind, and nothing else.

    Only the names the caller writes: a directory may hold other people's files whose
    names merely look like temps.
    """
    for p in Path(directory).iterdir():
        if is_temp_of(p.name, names):
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p, ignore_errors=True)
            else:
                p.unlink(missing_ok=True)


def resolve_checkpoint(path: Path) -> Path:
    """A run directory, a checkpoint directory, or a file in one -> the checkpoint dir."""
    path = Path(path)
    if path.is_file() and path.name in (WEIGHTS, META):
        path = path.parent
    for candidate in (path, path / "checkpoint"):
        if (candidate / META).is_file():
            return candidate
        old = candidate.with_name(candidate.name + ".old")
        # A symlinked `.old` is not a swap's leftover: never read through it (a link out).
        if not candidate.exists() and not old.is_symlink() and (old / META).is_file():
            return old
    if not path.exists():
        raise CheckpointError(f"{path}: no such file or directory")
    raise CheckpointError(
        f"{path}: not a checkpoint (expected {META} and {WEIGHTS} here or in {path}/checkpoint)"
    )


def _read_part(directory: Path, name: str, limit: int) -> bytes:
    """A checkpoint file's bytes: a regular file, capped, never blocking (anyone may have put
    a FIFO or a link in a runs dir), or a CheckpointError that names it."""
    try:
        return rundir.read_regular(directory / name, limit)
    except FileNotFoundError:
        raise CheckpointError(f"{directory / name}: missing") from None
    except rundir.UnreadableFile as e:  # its message starts with the file's name
        raise CheckpointError(f"{directory}: {e}") from None


def read_meta(directory: Path) -> dict[str, Any]:
    file = Path(directory) / META
    data = _read_part(Path(directory), META, MAX_META_BYTES)
    try:
        meta = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as e:
        raise CheckpointError(f"{file}: not valid JSON ({type(e).__name__})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointError(f"{file}: not a ProtoGE checkpoint (format must be {FORMAT!r})")
    if not isinstance(meta.get("tensors"), dict) or not isinstance(meta.get("sha256"), str):
        raise CheckpointError(f"{file}: missing the 'tensors' manifest or 'sha256'")
    return meta


def read_tensor_dir(directory: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Load and verify a checkpoint directory: hash, manifest, shapes, dtypes, finiteness."""
    directory = Path(directory)
    meta = read_meta(directory)
    file = directory / WEIGHTS
    blob = _read_part(directory, WEIGHTS, MAX_FILE_BYTES)
    if _sha256(blob) != meta["sha256"]:
        raise CheckpointError(f"{file}: contents do not match the SHA-256 in {META} (truncated or modified)")
    try:
        tensors = st_load_bytes(blob)
    except (SafetensorError, ValueError, OSError) as e:
        raise CheckpointError(f"{file}: not a valid safetensors file ({e})") from None
    manifest = meta["tensors"]
    if set(manifest) != set(tensors):
        raise CheckpointError(f"{file}: tensor names do not match the manifest in {META}")
    for name, arr in tensors.items():
        spec = manifest[name]
        if (
            not isinstance(spec, dict)
            or list(arr.shape) != spec.get("shape")
            or str(arr.dtype) != spec.get("dtype")
        ):
            raise CheckpointError(
                f"{file}: tensor {name!r} is {arr.dtype}{list(arr.shape)}, manifest says {spec}"
            )
        if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
            raise CheckpointError(f"{file}: tensor {name!r} contains NaN or Inf")
    return tensors, meta


def module_arrays(prefix: str, module: torch.nn.Module) -> dict[str, np.ndarray]:
    return {f"{prefix}.{k}": v.detach().float().cpu().numpy() for k, v in module.state_dict().items()}


def load_module(prefix: str, module: torch.nn.Module, tensors: dict[str, np.ndarray], source: str) -> None:
    """Load `prefix.*` tensors into `module`, checking names and shapes first."""
    expected = module.state_dict()
    got = {k[len(prefix) + 1 :]: v for k, v in tensors.items() if k.startswith(prefix + ".")}
    if set(got) != set(expected):
        missing = sorted(set(expected) - set(got))[:3]
        raise CheckpointError(f"{source}: {prefix} parameters do not match the network (missing {missing})")
    for k, v in expected.items():
        if tuple(got[k].shape) != tuple(v.shape):
            raise CheckpointError(
                f"{source}: {prefix}.{k} has shape {tuple(got[k].shape)}, the network needs {tuple(v.shape)}"
            )
        if not np.issubdtype(got[k].dtype, np.floating):  # int or bool weights would load as casts
            raise CheckpointError(f"{source}: {prefix}.{k} is {got[k].dtype}, not floating point")
    module.load_state_dict({k: torch.from_numpy(np.array(got[k])) for k in expected})


def normalizer_arrays(prefix: str, norm: Normalizer) -> dict[str, np.ndarray]:
    return {f"{prefix}.{k}": v for k, v in norm.state().items()}


def load_normalizer(prefix: str, norm: Normalizer, tensors: dict[str, np.ndarray], source: str) -> None:
    """Load `prefix.{count,sum,sumsq}` into `norm`; a missing or misshapen one is a CheckpointError."""
    try:
        norm.load_state({k: tensors[f"{prefix}.{k}"] for k in Normalizer.STATE_KEYS})
    except KeyError as e:
        raise CheckpointError(f"{source}: missing normalizer tensor {e}") from None
    except ValueError as e:
        raise CheckpointError(f"{source}: {e}") from None
