"""Disk-full and read-only runs dirs on real filesystems (a small tmpfs), not permission bits.

Root ignores permission bits, so these mount a tmpfs (root or CAP_SYS_ADMIN needed;
skipped with the reason elsewhere). A failed save must give one clear error and leave
the last good checkpoint and resume state intact, so nothing is lost.
"""

import os
import subprocess
import sys

import pytest

from agent.checkpoint import read_tensor_dir, resolve_checkpoint
from agent.policy import load_policy
from app.train_process import resume_command, train_command
from tests.conftest import REPO, TINY_ARGS


def _mount(point, *options):
    return subprocess.run(["mount", *options, str(point)], capture_output=True, text=True)


@pytest.fixture
def small_fs(tmp_path):
    point = tmp_path / "fs"
    point.mkdir()
    r = _mount(point, "-t", "tmpfs", "-o", "size=4m", "tmpfs")
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (needs root or CAP_SYS_ADMIN): {r.stderr.strip()}")
    yield point
    subprocess.run(["umount", "-l", str(point)], capture_output=True)


def _train(run, episodes, resume=False):
    cmd = (
        resume_command(run, episodes)
        if resume
        else train_command(
            "reach", "grip", "futureactual", 0, "cpu", episodes, ["--out", str(run), *TINY_ARGS]
        )
    )
    return subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300)


def _fill(fs, leave: int = 16384):
    """Fill the filesystem but `leave` bytes: room for small JSON files, not a checkpoint."""
    filler = fs / "filler"
    with open(filler, "wb", buffering=0) as f:
        try:
            while True:
                f.write(b"\0" * 4096)
        except OSError:
            pass
    with open(filler, "r+b") as f:
        f.truncate(max(0, filler.stat().st_size - leave))
    return filler


def _episodes(run, name):
    return read_tensor_dir(resolve_checkpoint(run / name))[1][
        "episodes" if name == "checkpoint" else "counters"
    ]


def test_disk_full_gives_a_clear_error_and_loses_nothing(small_fs):
    run = small_fs / "run"
    assert _train(run, 4).returncode == 0
    filler = _fill(small_fs)
    r = _train(run, 8, resume=True)
    assert r.returncode == 2, r.stderr[-2000:]
    assert "No space left on device" in r.stderr and "Traceback" not in r.stderr, r.stderr[-2000:]
    # The last good state is untouched and still loads; no half-written temp dirs remain.
    assert _episodes(run, "checkpoint") == 4
    assert _episodes(run, "resume")["episodes"] == 4
    load_policy(run)
    assert not [p.name for p in run.iterdir() if ".new." in p.name or ".tmp." in p.name]
    # With space again, the run continues from where it was.
    filler.unlink()
    r = _train(run, 8, resume=True)
    assert r.returncode == 0, r.stderr[-2000:]
    assert _episodes(run, "checkpoint") == 8


def test_read_only_runs_dir_gives_a_clear_error_and_still_evaluates(small_fs):
    run = small_fs / "run"
    assert _train(run, 4).returncode == 0
    r = _mount(small_fs, "-o", "remount,ro")
    assert r.returncode == 0, r.stderr
    r = _train(run, 8, resume=True)
    assert r.returncode == 2 and "Read-only file system" in r.stderr, r.stderr[-2000:]
    assert "Traceback" not in r.stderr
    fresh = _train(small_fs / "new-run", 4)
    assert fresh.returncode == 2 and "Read-only file system" in fresh.stderr, fresh.stderr[-2000:]
    # Reading is unaffected: the agent in the read-only dir still evaluates.
    e = subprocess.run(
        [sys.executable, "-m", "app.cli", "eval", str(run), "--episodes", "2"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert e.returncode == 0, e.stderr[-2000:]
    assert _episodes(run, "checkpoint") == 4


@pytest.mark.parametrize("mask", [0o022, 0o077])
def test_atomic_writes_get_the_mode_a_plain_write_would(tmp_path, mask):
    """Not mkstemp's private 0600 (and mkdtemp's 0700): a run's files, checkpoints and
    figures are as readable as the user's umask makes every other file."""
    import numpy as np

    from agent.checkpoint import atomic_write_bytes, umask, write_tensor_dir

    before = os.umask(mask)
    try:
        assert umask() == mask
        atomic_write_bytes(tmp_path / "fig.png", b"x")
        write_tensor_dir(tmp_path / "ckpt", {"actor.w": np.zeros(2, np.float32)}, {"env": "push"})
        plain = tmp_path / "plain"
        plain.write_bytes(b"x")
        (tmp_path / "plain-dir").mkdir()
    finally:
        os.umask(before)
    mode = lambda p: p.stat().st_mode & 0o777  # noqa: E731
    assert mode(tmp_path / "fig.png") == mode(plain) == 0o666 & ~mask
    assert mode(tmp_path / "ckpt") == mode(tmp_path / "plain-dir") == 0o777 & ~mask
    assert {mode(p) for p in (tmp_path / "ckpt").iterdir()} == {0o666 & ~mask}


def test_where_the_umask_cannot_be_read_writes_stay_private_and_work(tmp_path, monkeypatch):
    """No /proc (or a filesystem that refuses chmod): the file is written all the same."""
    import agent.checkpoint as ckpt

    monkeypatch.setattr(ckpt, "umask", lambda: None)
    ckpt.atomic_write_bytes(tmp_path / "a.json", b"{}")
    assert (tmp_path / "a.json").read_bytes() == b"{}"
    assert (tmp_path / "a.json").stat().st_mode & 0o777 == 0o600

    def refuse(*args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(ckpt, "umask", lambda: 0o022)
    monkeypatch.setattr(ckpt.os, "fchmod", refuse)
    ckpt.atomic_write_bytes(tmp_path / "b.json", b"{}")
    assert (tmp_path / "b.json").read_bytes() == b"{}"
