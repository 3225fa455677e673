"""What a lab tab can be asked to do: one frozen dataclass per command.

GUI callbacks validate their input, build one of these and put it on the tab's queue;
the tab's worker thread runs it (`app.session`). A misspelt command is a NameError at
import time, not a string that fails only when a browser sends it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LoadEnv:
    env: str
    agent: str | None = None
    """Agent to load with it; None picks the env's default."""


@dataclass(frozen=True)
class LoadAgent:
    name: str


@dataclass(frozen=True)
class SetGoal:
    goal: np.ndarray


@dataclass(frozen=True)
class ClickGoal:
    """A click ray (world frame); the worker meets it with the table top."""

    origin: np.ndarray
    direction: np.ndarray


@dataclass(frozen=True)
class SetHeight:
    """PickAndPlace: the height above the table that clicks set goals at."""

    height: float


@dataclass(frozen=True)
class RandomGoal:
    pass


@dataclass(frozen=True)
class Reset:
    seed: int | None
    """None draws a new seed."""


@dataclass(frozen=True)
class Play:
    pass


@dataclass(frozen=True)
class Pause:
    pass


@dataclass(frozen=True)
class Step:
    pass


@dataclass(frozen=True)
class Seek:
    frame: int


@dataclass(frozen=True)
class SetSpeed:
    speed: float


@dataclass(frozen=True)
class SetAgentB:
    """Compare: the second agent, shown beside the first ("(none)" stops comparing)."""

    name: str


@dataclass(frozen=True)
class Evaluate:
    """Compare: score both agents on `episodes` shared episodes."""

    episodes: int


@dataclass(frozen=True)
class ShowValueMap:
    show: bool


@dataclass(frozen=True)
class Export:
    """The current rollout (or comparison) as a recording the browser downloads."""


@dataclass(frozen=True)
class Watch:
    """Follow a running job: load each checkpoint it writes and replay the goal (None: stop)."""

    run: str | None


@dataclass(frozen=True)
class RefreshAgents:
    """A job finished: offer its agent without disturbing the current choice."""


Command = (
    LoadEnv
    | LoadAgent
    | SetGoal
    | ClickGoal
    | RandomGoal
    | Reset
    | Play
    | Pause
    | Step
    | Seek
    | SetSpeed
    | RefreshAgents
)
