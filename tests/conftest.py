"""Shared fixtures: a tiny trained checkpoint and a headless lab."""

import shutil
import time
from types import SimpleNamespace

import pytest

from agent.config import cpu
from agent.train import Trainer
from app.headless import free_port  # noqa: F401  (one definition; the tests import it from here)
from app.paths import REPO  # noqa: F401  (tests import it from here)

#: `protoge train` flags for a run that finishes in seconds (jobs, sweeps, fault tests).
TINY_ARGS = (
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
)


def tiny_config(env: str = "reach", goal: str = "grip", **overrides):
    """A `cpu`-preset config that trains in seconds: what a test of files and faults needs."""
    sizes = dict(
        n_envs=2,
        hidden=16,
        batch_size=32,
        episodes=4,
        eval_every=2,
        eval_episodes=1,
        warmup_transitions=100,
        threads=1,
    )
    return cpu(env, goal=goal, **{**sizes, **overrides})


@pytest.fixture(scope="session")
def finished(tmp_path_factory):
    """A finished tiny reach run (checkpoint, resume state, metrics): read it, never change it."""
    run = tmp_path_factory.mktemp("finished") / "run"
    Trainer(tiny_config(), run).run()
    return run


@pytest.fixture
def run(finished, tmp_path):
    """A copy of `finished` that a test may damage."""
    d = tmp_path / "run"
    shutil.copytree(finished, d)
    return d


def snapshot(d):
    """Every file under `d` and its bytes: what "nothing changed" compares."""
    return {p.relative_to(d): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


@pytest.fixture(scope="session")
def tiny_checkpoints(tmp_path_factory):
    """A checkpoints dir with one tiny (barely trained) agent per env the tests play."""
    root = tmp_path_factory.mktemp("checkpoints")
    for env, goal in (("push", "objgrip"), ("pushandreach", "all")):
        cfg = tiny_config(env, goal, episodes=2)
        run = tmp_path_factory.mktemp(f"run-{env}")
        Trainer(cfg, run).run()
        (run / "checkpoint").rename(root / f"{env}-{goal}-futureactual")
        # As shipped agents are: the run's curve beside the checkpoint.
        (run / "metrics.jsonl").rename(root / f"{env}-{goal}-futureactual" / "metrics.jsonl")
    return root


class HeadlessCamera(SimpleNamespace):
    """A tab's camera: the pose the lab sets, and the update callbacks it registers."""

    def __init__(self):
        super().__init__(position=(0.0, 0.0, 1.0), look_at=(0.0, 0.0, 0.0), up_direction=None)
        self.callbacks = []

    def on_update(self, callback):
        self.callbacks.append(callback)
        return callback

    def move(self, position, look_at):
        """What a browser does when the user orbits: new pose, then the callbacks."""
        self.position, self.look_at = position, look_at
        for cb in self.callbacks:
            cb(self)


class HeadlessClient:
    """Stands in for a browser tab: the server's own scene and GUI APIs."""

    def __init__(self, server):
        self.gui = server.gui
        self.scene = server.scene
        self.client_id = -1
        self.camera = HeadlessCamera()
        self._server = server

    def atomic(self):
        return self._server.atomic()

    def send_file_download(self, filename: str, content: bytes) -> None:
        """What a tab would receive as a download."""
        self.downloads = {**getattr(self, "downloads", {}), filename: content}


def wait_for(predicate, timeout=60.0, interval=0.05):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval)
    return False
