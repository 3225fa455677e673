"""Where a click or a typed point puts a goal: which part of it, on which plane.

A coarse goal may have several parts (PushAndReach: the box target and the gripper
target), and a click gives one point, so the user places one part at a time and the
others stay. A part whose range has height (PickAndPlace's object, PushAndReach's
gripper) is placed on a horizontal plane the Height slider lifts above the range's
floor; one whose range is flat lies on the table. Pure functions of the goal space and
the env's goal range, so the rule is tested without a browser; the session only holds
which part and which height the user chose.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agent.goals import GoalSpace, Part
from app.simulator import GoalError

#: The widest Height slider (PickAndPlace's object range is 0.45 m high); each part's own
#: range (`Placement.height_range`) bounds it further.
HEIGHT_RANGE = (0.0, 0.45)
#: A click whose ray meets the plane this far from the range's centre hit the horizon.
FAR_CLICK_M = 2.0


@dataclass(frozen=True)
class Placement:
    """One part of a coarse goal, and where the env's goal range lets it go."""

    part: Part
    low: np.ndarray  # (3,) the part's slice of the env's goal range
    high: np.ndarray  # (3,)

    @classmethod
    def of(cls, coarse: GoalSpace, low: np.ndarray, high: np.ndarray, name: str) -> Placement:
        """The part `name` of `coarse` goals, within the env's goal range [low, high] (coarse dims)."""
        for part in coarse.parts:
            if part.name == name:
                dims = list(part.dims)
                return cls(part, np.asarray(low, np.float64)[dims], np.asarray(high, np.float64)[dims])
        raise ValueError(f"{coarse.env} goals have no {name} part")

    @property
    def in_air(self) -> bool:
        return bool(self.high[2] > self.low[2])

    @property
    def height_range(self) -> tuple[float, float]:
        """Heights above the floor that stay inside the range: a plane above its top would
        make every click a refusal."""
        return 0.0, float(self.high[2] - self.low[2])

    def check_height(self, height: float) -> float:
        top = self.height_range[1]
        if not 0.0 <= height <= top + 1e-9:
            raise ValueError(f"Height must be in [0, {top:.2f}] for the {self.label}, got {height:g}")
        return height

    def plane_z(self, height: float) -> float:
        """The height clicks land at: the range's floor, lifted by `height` when in the air."""
        return float(self.low[2]) + (height if self.in_air else 0.0)

    def point(self, goal: np.ndarray) -> np.ndarray:
        """This part of a coarse goal: (3,)."""
        return np.asarray(goal, np.float64)[list(self.part.dims)]

    def height_of(self, goal: np.ndarray) -> float:
        """This part's height above the range's floor, within the slider's range (so a
        click after switching parts keeps the target's height)."""
        return float(np.clip(self.point(goal)[2] - self.low[2], *self.height_range))

    def place(self, goal: np.ndarray, point: np.ndarray) -> np.ndarray:
        """`goal` with this part moved to `point`, the other parts as they were."""
        out = np.array(goal, np.float64)
        out[list(self.part.dims)] = point
        return out

    def click_point(self, origin: np.ndarray, direction: np.ndarray, height: float) -> np.ndarray:
        """Where a click's ray meets the plane the part is placed on: where the user saw the
        pointer (an oblique click on a raised plane lands on the plane, not the table below)."""
        origin, direction = np.asarray(origin, np.float64), np.asarray(direction, np.float64)
        z0 = self.plane_z(height)
        if abs(direction[2]) < 1e-9 or (z0 - origin[2]) / direction[2] <= 0:
            raise GoalError("click the table, not the sky")
        p = origin + (z0 - origin[2]) / direction[2] * direction
        p[2] = z0
        centre = (self.low + self.high) / 2
        if np.linalg.norm(p[:2] - centre[:2]) > FAR_CLICK_M:  # past the table: the horizon, not a goal
            raise GoalError("click the table, not the sky")
        return p

    @property
    def label(self) -> str:
        """What the Place dropdown says: "gripper target"."""
        return part_label(self.part.name)


def part_label(name: str) -> str:
    return f"{name} target"


def part_name(label: object) -> str:
    """The part a Place label names (a raw client may send anything)."""
    if not isinstance(label, str) or not label.endswith(" target"):
        raise ValueError(f"Place must name a goal part's target, got {label!r}")
    return label[: -len(" target")]
