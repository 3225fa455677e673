"""This project's own markers on top of the MuJoCo scene.

- coarse goal: a translucent red ball whose radius is the env's success threshold;
- Protoge: for OBJGRIP a ghost (translucent green) gripper marker at the target
  gripper position; for ALL the same, plus a readout of the other encoded dims;
  for PushAndReach's native goal, the gripper target ball;
- achieved goal: a small orange ball at the object (or gripper, in Reach);
- the object's path during a rollout: a polyline;
- where goals may be set: the env's goal range outlined on the table (PickAndPlace:
  the volume above it, plus a plane at the height slider's value), and the square
  the object's start is drawn from.
"""

from __future__ import annotations

import numpy as np

from agent.goals import COARSE_THRESHOLD, FINGERS_PART, GRIPPER_PART, OBJECT_PART, GoalSpace

OBJECT_SIZE = 0.05  # the Fetch box and puck are 5 cm wide

GOAL_COLOR = (230, 40, 40)
GHOST_COLOR = (40, 200, 90)
ACHIEVED_COLOR = (255, 150, 0)
PATH_COLOR = (30, 90, 230)
REGION_COLOR = (230, 40, 40)
START_COLOR = (120, 120, 120)
REGION_LIFT = 0.002  # above the table top, so the outline is not hidden in it


def rectangle_segments(low: np.ndarray, high: np.ndarray, z: float) -> np.ndarray:
    """(4, 2, 3) edges of the axis-aligned rectangle [low, high] (x, y) at height z."""
    (x0, y0), (x1, y1) = low[:2], high[:2]
    corners = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]])
    return np.stack([corners, np.roll(corners, -1, axis=0)], axis=1)


def box_segments(low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """(12, 2, 3) edges of the axis-aligned box [low, high]."""
    bottom = rectangle_segments(low, high, float(low[2]))
    top = rectangle_segments(low, high, float(high[2]))
    pillars = np.stack([bottom[:, 0], top[:, 0]], axis=1)
    return np.concatenate([bottom, top, pillars])


class GoalRegion:
    """Where a click is accepted, and where the object starts, in one client's scene."""

    def __init__(self, scene, prefix: str = "/region"):
        self.scene = scene
        self.prefix = prefix
        self._handles: list = []
        self.plane = None
        self.low = self.high = None

    def show(self, low, high, start: tuple[np.ndarray, np.ndarray] | None) -> None:
        """Draw the goal range, a box [low, high] of its lead part's points, and the start square."""
        self.clear()
        low, high = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
        self.low, self.high = low, high
        z = float(low[2]) + REGION_LIFT
        edges = box_segments(low, high) if high[2] > low[2] else rectangle_segments(low, high, z)
        self._handles.append(
            self.scene.add_line_segments(
                f"{self.prefix}/goal_range", edges.astype(np.float32), REGION_COLOR, thickness=0.003
            )
        )
        self._handles.append(self._sheet("goal_area", low, high, z, 0.12))
        if high[2] > low[2]:  # in the air: the plane a click lands on at the slider's height
            self.plane = self._sheet("height_plane", low, high, z, 0.2)
            self._handles.append(self.plane)
        if start is not None:
            s_low, s_high = start
            self._handles.append(
                self.scene.add_line_segments(
                    f"{self.prefix}/object_start",
                    rectangle_segments(s_low, s_high, float(s_low[2]) + REGION_LIFT).astype(np.float32),
                    START_COLOR,
                    thickness=0.002,
                )
            )

    def _sheet(self, name: str, low: np.ndarray, high: np.ndarray, z: float, opacity: float):
        """A translucent, paper-thin box over the rectangle [low, high] (x, y) at height z."""
        size = high - low
        return self.scene.add_box(
            f"{self.prefix}/{name}",
            color=REGION_COLOR,
            dimensions=(float(size[0]), float(size[1]), 0.001),
            position=(float(low[0] + size[0] / 2), float(low[1] + size[1] / 2), z),
            opacity=opacity,
            cast_shadow=False,
            receive_shadow=False,
        )

    def show_height(self, height: float) -> None:
        """Move the PickAndPlace plane to `height` above the table."""
        if self.plane is not None and self.low is not None:
            p = self.plane.position
            self.plane.position = (p[0], p[1], float(self.low[2]) + REGION_LIFT + height)

    def clear(self) -> None:
        for h in self._handles:
            h.remove()
        self._handles, self.plane = [], None


def protoge_positions(space: GoalSpace, fine_goal: np.ndarray) -> dict[str, np.ndarray]:
    """Where a goal puts the object and the gripper (world positions), by the space's parts."""
    g = np.asarray(fine_goal, dtype=np.float64)
    out = {}
    for name in (OBJECT_PART, GRIPPER_PART):
        v = space.part(g, name)
        if v is not None:
            out[name] = v
    return out


def protoge_readout(space: GoalSpace, fine_goal: np.ndarray) -> str:
    """Text for the parts of a Protoge that positions cannot show (ALL's other dims).

    ALL sets most of them to 0 (fingers, rotation, velocities); counting those keeps the
    label short enough to read in the scene, while every non-zero part shows its values."""
    g = np.asarray(fine_goal)
    parts = [p for p in space.parts if p.name not in (OBJECT_PART, GRIPPER_PART)]
    zero = [p for p in parts if not np.any(g[list(p.dims)])]
    shown = [
        f"{p.name} = {np.array2string(g[list(p.dims)], precision=3, suppress_small=True)}"
        for p in parts
        if p not in zero
    ]
    if zero:
        shown.append(f"the other {sum(len(p.dims) for p in zero)} dims = 0")
    return "; ".join(shown)


class GoalMarkers:
    """Marker handles in one client's scene; `show_goal` and `show_path` update them."""

    def __init__(self, scene, prefix: str = "/markers"):
        self.scene = scene
        self.prefix = prefix
        self.goal = scene.add_icosphere(
            f"{prefix}/goal",
            radius=COARSE_THRESHOLD,
            color=GOAL_COLOR,
            opacity=0.35,
            visible=False,
            cast_shadow=False,
        )
        self.goal2 = scene.add_icosphere(
            f"{prefix}/goal_gripper",
            radius=COARSE_THRESHOLD,
            color=GHOST_COLOR,
            opacity=0.25,
            visible=False,
            cast_shadow=False,
        )
        self.ghost = scene.add_box(
            f"{prefix}/protoge_gripper",
            color=GHOST_COLOR,
            dimensions=(0.03, 0.1, 0.03),
            opacity=0.45,
            visible=False,
            cast_shadow=False,
        )
        # A state goal (ALL) encodes a whole state: the object resting upright at its
        # target, and the fingers at their opening (each slides along y from the centre).
        self.ghost_object = scene.add_box(
            f"{prefix}/protoge_object",
            color=GHOST_COLOR,
            dimensions=(OBJECT_SIZE, OBJECT_SIZE, OBJECT_SIZE),
            opacity=0.3,
            visible=False,
            cast_shadow=False,
        )
        self.ghost_fingers = [
            scene.add_box(
                f"{prefix}/protoge_finger_{side}",
                color=GHOST_COLOR,
                dimensions=(0.02, 0.008, 0.04),
                opacity=0.6,
                visible=False,
                cast_shadow=False,
            )
            for side in ("left", "right")
        ]
        self.achieved = scene.add_icosphere(
            f"{prefix}/achieved", radius=0.012, color=ACHIEVED_COLOR, visible=False, cast_shadow=False
        )
        self.readout = scene.add_label(f"{prefix}/readout", "", visible=False)
        self.path = None

    def show_goal(
        self, space: GoalSpace, coarse_space: GoalSpace, coarse_goal: np.ndarray, fine_goal: np.ndarray
    ) -> None:
        """Red ball: the coarse goal's object part (Reach: its gripper part); green ball: a
        coarse gripper target beside an object one (PushAndReach); ghost: the gripper
        target a Protoge adds; label: the Protoge's other parts."""
        coarse = protoge_positions(coarse_space, coarse_goal)
        both = OBJECT_PART in coarse and GRIPPER_PART in coarse
        self.goal.position = tuple(coarse.get(OBJECT_PART, coarse.get(GRIPPER_PART)))
        self.goal.visible = True
        self.goal2.visible = both
        if both:
            self.goal2.position = tuple(coarse[GRIPPER_PART])
        fine = protoge_positions(space, fine_goal)
        self.ghost.visible = GRIPPER_PART in fine and GRIPPER_PART not in coarse
        if self.ghost.visible:
            self.ghost.position = tuple(fine[GRIPPER_PART])
        fingers = space.part(np.asarray(fine_goal, dtype=np.float64), FINGERS_PART)
        state_goal = fingers is not None and OBJECT_PART in fine and GRIPPER_PART in fine
        self.ghost_object.visible = state_goal
        for finger in self.ghost_fingers:
            finger.visible = state_goal
        if state_goal:
            self.ghost_object.position = tuple(fine[OBJECT_PART])
            self.ghost_object.wxyz = (1.0, 0.0, 0.0, 0.0)  # upright: the Protoge's rotation is 0
            for sign, finger, opening in zip((1.0, -1.0), self.ghost_fingers, fingers, strict=True):
                finger.position = tuple(fine[GRIPPER_PART] + np.array([0.0, sign * float(opening), 0.0]))
        text = protoge_readout(space, fine_goal)
        self.readout.visible = bool(text)
        if text:
            self.readout.text = f"Protoge ({space.label()}): " + text
            self.readout.position = tuple(np.asarray(self.goal.position) + np.array([0.0, 0.0, 0.15]))

    def hide_goal(self) -> None:
        """No env, no goal: nothing of the last env's goal stays drawn."""
        for handle in (
            self.goal,
            self.goal2,
            self.ghost,
            self.ghost_object,
            *self.ghost_fingers,
            self.readout,
        ):
            handle.visible = False

    def show_achieved(self, position: np.ndarray | None) -> None:
        """The object's (Reach: the gripper's) position at the frame shown; None: no rollout."""
        self.achieved.visible = position is not None
        if position is not None:
            self.achieved.position = tuple(np.asarray(position, dtype=np.float64))

    def show_path(self, points: np.ndarray | None) -> None:
        """Draw the object's path (T, 3) as segments; None removes it."""
        if self.path is not None:
            self.path.remove()
            self.path = None
        if points is None or len(points) < 2:
            return
        p = np.asarray(points, dtype=np.float32)
        segments = np.stack([p[:-1], p[1:]], axis=1)  # (T-1, 2, 3)
        self.path = self.scene.add_line_segments(f"{self.prefix}/path", segments, PATH_COLOR, thickness=0.004)
