"""kill -9 at random moments never leaves a corrupt checkpoint; --resume continues."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np

from agent.checkpoint import read_tensor_dir, resolve_checkpoint
from agent.policy import load_policy
from tests.conftest import REPO

TINY = [
    "--hidden",
    "16",
    "--batch-size",
    "32",
    "--eval-every",
    "2",
    "--eval-episodes",
    "1",
    "--warmup-transitions",
    "100",
    "--n-envs",
    "2",
    "--threads",
    "1",
    "--no-progress",
]


def test_kill_9_at_random_moments(tmp_path):
    run = tmp_path / "run"
    rng = np.random.default_rng(0)
    start = [
        sys.executable,
        "-m",
        "app.cli",
        "train",
        "--env",
        "reach",
        "--goal",
        "grip",
        "--episodes",
        "400",
        "--out",
        str(run),
        *TINY,
    ]
    seen = []
    for _ in range(6):
        cmd = (
            start
            if not (run / "resume").exists() and not (run / "resume.old").exists()
            else [sys.executable, "-m", "app.cli", "train", "--resume", str(run), "--no-progress"]
        )
        proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        time.sleep(float(rng.uniform(2.5, 5.0)))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        if (run / "checkpoint").exists() or (run / "checkpoint.old").exists():
            read_tensor_dir(resolve_checkpoint(run))  # verifies hash, manifest, shapes
            load_policy(run)
            state = read_tensor_dir(resolve_checkpoint(run / "resume"))[1]
            seen.append(state["counters"]["episodes"])
    assert seen and seen == sorted(seen) and seen[-1] > 0, seen  # progress survives every kill
    # Metric lines never run ahead of the saved state after a resume.
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "app.cli",
            "train",
            "--resume",
            str(run),
            "--episodes",
            str(seen[-1] + 4),
            "--no-progress",
        ],
        cwd=REPO,
        capture_output=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr.decode()[-2000:]
    episodes = [json.loads(x)["episodes"] for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert episodes == sorted(set(episodes))
    assert not [p for p in os.listdir(run) if ".new." in p or ".tmp." in p]
