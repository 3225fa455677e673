"""What a lab tab can be asked to do: one frozen dataclass per command.

GUI callbacks validate their input, build one of these and put it on the tab's queue;
the tab's worker thread runs it (`app.session`). A misspelt command is a NameError at
import time, not a string that fails only when a browser sends it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class Command:
    """What every command is: the tab's worker looks its handler up by the command's type."""


@dataclass(frozen=True)
class LoadEnv(Command):
    env: str
    agent: str | None = None
    """Agent to load with it; None picks the env's default."""


@dataclass(frozen=True)
class LoadAgent(Command):
    name: str


@dataclass(frozen=True)
class SetGoal(Command):
    goal: np.ndarray


@dataclass(frozen=True)
class ClickGoal(Command):
    """A click ray (world frame); the worker meets it with the table top."""

    origin: np.ndarray
    direction: np.ndarray


@dataclass(frozen=True)
class SetGoalPart(Command):
    """Which part of a goal with several (PushAndReach: box and gripper targets) clicks and
    Set goal place."""

    part: str


@dataclass(frozen=True)
class SetHeight(Command):
    """A part placed in the air (PickAndPlace's and Reach's goal, PushAndReach's gripper
    target): the height above its range's floor that clicks set goals at."""

    height: float


@dataclass(frozen=True)
class RandomGoal(Command):
    pass


@dataclass(frozen=True)
class Reset(Command):
    seed: int | None
    """None draws a new seed."""


@dataclass(frozen=True)
class Play(Command):
    pass


@dataclass(frozen=True)
class Pause(Command):
    pass


@dataclass(frozen=True)
class Step(Command):
    pass


@dataclass(frozen=True)
class Seek(Command):
    frame: int


@dataclass(frozen=True)
class SetSpeed(Command):
    speed: float


@dataclass(frozen=True)
class SetAgentB(Command):
    """Compare: the second agent, shown beside the first ("(none)" stops comparing)."""

    name: str


@dataclass(frozen=True)
class Evaluate(Command):
    """Compare: score both agents on `episodes` shared episodes."""

    episodes: int


@dataclass(frozen=True)
class ShowValueMap(Command):
    show: bool


@dataclass(frozen=True)
class SuccessMap(Command):
    """Real rollouts from the current start to a coarse grid of goals."""


@dataclass(frozen=True)
class Export(Command):
    """The current rollout (or comparison) as a recording the browser downloads."""


@dataclass(frozen=True)
class Watch(Command):
    """Follow a running job: load each checkpoint it writes and replay the goal (None: stop)."""

    run: str | None


@dataclass(frozen=True)
class Tick(Command):
    """The worker's own: `dt` seconds passed (playback, the headlight)."""

    dt: float


@dataclass(frozen=True)
class EvaluationDone(Command):
    """An evaluation thread's result, handed to the worker that owns the tab."""

    ticket: int  # which evaluation: one stopped since is dropped
    name_a: str
    name_b: str
    result_a: dict
    result_b: dict
    seed: int


@dataclass(frozen=True)
class EvaluationFailed(Command):
    """An evaluation thread's failure, said by the worker (after a stop, not at all)."""

    ticket: int
    why: str


@dataclass(frozen=True)
class Say(Command):
    """A message from another thread (a refused widget value, a job's news), put in line with
    the commands queued before it, so a goal hint they write later cannot hide it."""

    text: str
    compare: bool = False


@dataclass(frozen=True)
class RefreshAgents(Command):
    """A job finished: offer its agent without disturbing the current choice."""
