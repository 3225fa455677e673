"""kill -9 at random moments never leaves a corrupt checkpoint; --resume continues."""

import json
import os
import signal
import subprocess
import time

import numpy as np
import pytest

from agent.checkpoint import read_tensor_dir, resolve_checkpoint
from agent.policy import load_policy
from app.train_process import resume_command, train_command
from tests.conftest import REPO, TINY_ARGS

TINY = [*TINY_ARGS, "--threads", "1", "--no-progress"]


def _wait_progress(run, episodes, proc, timeout=240.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            if json.loads((run / "progress.json").read_text())["episodes"] >= episodes:
                return True
        except (OSError, ValueError, KeyError):
            pass
        time.sleep(0.05)
    return False


def test_kill_9_at_random_moments(tmp_path):
    run = tmp_path / "run"
    rng = np.random.default_rng(0)
    start = train_command("reach", "grip", "futureactual", 0, "cpu", 400, ["--out", str(run), *TINY])
    seen = []
    last = 0
    for _ in range(6):
        resuming = (run / "resume").exists() or (run / "resume.old").exists()
        cmd = resume_command(run) if resuming else start
        (run / "progress.json").unlink(missing_ok=True)  # the child rewrites it on start
        proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        # Wait for progress past the last saved state (robust to a loaded machine), then
        # kill at a random moment: often inside a checkpoint write (one every 2 episodes).
        assert _wait_progress(run, last + 2, proc), proc.stderr.read().decode()[-2000:]
        time.sleep(float(rng.uniform(0.0, 1.5)))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        read_tensor_dir(resolve_checkpoint(run))  # verifies hash, manifest, shapes
        load_policy(run)
        last = read_tensor_dir(resolve_checkpoint(run / "resume"))[1]["counters"]["episodes"]
        seen.append(last)
    assert seen == sorted(seen) and seen[0] >= 2 and seen[-1] > seen[0], seen  # progress survives kills
    # Metric lines never run ahead of the saved state after a resume.
    done = subprocess.run(
        resume_command(run, seen[-1] + 4),
        cwd=REPO,
        capture_output=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr.decode()[-2000:]
    episodes = [json.loads(x)["episodes"] for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert episodes == sorted(set(episodes))
    assert not [p for p in os.listdir(run) if ".new." in p or ".tmp." in p]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["sigterm", "ctrl-c"])
def test_sigterm_saves_what_was_trained_since_the_last_evaluation(tmp_path, sig):
    """A cancel (the lab's, a session's stop, Ctrl-C in a terminal) saves at the end of the
    batch under way: with evaluations far apart, the saved state is past the last one, and
    --resume goes on there."""
    run = tmp_path / "run"
    args = [*TINY, "--eval-every", "1000", "--out", str(run)]  # later flags win: no save before 1,000
    proc = subprocess.Popen(
        train_command("reach", "grip", "futureactual", 0, "cpu", 5000, args),
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    assert _wait_progress(run, 6, proc), proc.stderr.read().decode()[-2000:]
    proc.send_signal(sig)
    assert proc.wait(timeout=120) == 143
    progress = json.loads((run / "progress.json").read_text())
    counters = read_tensor_dir(resolve_checkpoint(run / "resume"))[1]["counters"]
    saved = counters["episodes"]
    assert progress["status"] == "cancelled" and saved == progress["episodes"] >= 6
    assert f"stopped and saved at {saved} episodes".encode() in proc.stderr.read()
    assert counters["pending"] == ["critic_loss", "actor_loss", "q"]  # the updates since the start
    assert load_policy(run).meta["episodes"] == saved  # the checkpoint is that state's policy
