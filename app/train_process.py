"""The `protoge train` child process that every lab job and every sweep run is.

One place builds its command line, so the lab and `protoge sweep` start the same
process and a run directory never depends on who started it.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, Protocol

from agent.config import TrainConfig, preset


class RunRequest(Protocol):
    """What a lab job and a sweep run both name: one `protoge train` child."""

    env: str
    goal: str
    relabel: str
    seed: int
    preset: str
    episodes: int


def train_config(run: RunRequest, overrides: dict[str, Any] | None = None) -> TrainConfig:
    """The TrainConfig the child will train with; its checks name every bad field."""
    return preset(
        run.preset,
        run.env,
        goal=run.goal,
        relabel=run.relabel,
        seed=run.seed,
        episodes=run.episodes,
        **(overrides or {}),
    )


def train_command(
    env: str, goal: str, relabel: str, seed: int, preset: str, episodes: int, extra: list[str]
) -> list[str]:
    """The `protoge train` child process every job and sweep run is."""
    return [
        sys.executable,
        "-m",
        "app.cli",
        "train",
        "--env",
        env,
        "--goal",
        goal,
        "--relabel",
        relabel,
        "--seed",
        str(seed),
        "--preset",
        preset,
        "--episodes",
        str(episodes),
        "--no-progress",
        *extra,
    ]


def resume_command(run_dir: Path, episodes: int | None = None) -> list[str]:
    """The `protoge train --resume` child that continues a stopped run, optionally to a new budget."""
    budget = [] if episodes is None else ["--episodes", str(episodes)]
    return [sys.executable, "-m", "app.cli", "train", "--resume", str(run_dir), *budget, "--no-progress"]
