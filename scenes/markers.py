"""This project's own markers on top of the MuJoCo scene.

- coarse goal: a translucent red ball whose radius is the env's success threshold;
- Protoge: for OBJGRIP a ghost (translucent green) gripper marker at the target
  gripper position; for ALL the same, plus a readout of the other encoded dims;
  for PushAndReach's native goal, the gripper target ball;
- achieved goal: a small orange ball at the object (or gripper, in Reach);
- the object's path during a rollout: a polyline.
"""

from __future__ import annotations

import numpy as np

from agent.goals import COARSE_THRESHOLD, GRIP, GoalSpace

GOAL_COLOR = (230, 40, 40)
GHOST_COLOR = (40, 200, 90)
ACHIEVED_COLOR = (255, 150, 0)
PATH_COLOR = (30, 90, 230)


def protoge_positions(space: GoalSpace, fine_goal: np.ndarray) -> dict[str, np.ndarray]:
    """Where a fine goal puts the object and the gripper (world positions)."""
    g = np.asarray(fine_goal, dtype=np.float64)
    if space.name == "all":
        return {"object": g[3:6], "gripper": g[GRIP]}
    if space.name == "objgrip":
        return {"object": g[0:3], "gripper": g[3:6]}
    if space.env == "reach":
        return {"gripper": g[0:3]}
    return {"object": g[0:3]}


def protoge_readout(space: GoalSpace, fine_goal: np.ndarray) -> str:
    """Text for the dims of an ALL Protoge that positions cannot show."""
    if space.name != "all":
        return ""
    g = np.asarray(fine_goal)
    parts = [
        ("object - gripper", g[6:9]),
        ("fingers", g[9:11]),
        ("rotation", g[11:14]),
        ("velocities", g[14:25]),
    ]
    return "; ".join(f"{name} = {np.array2string(v, precision=3, suppress_small=True)}" for name, v in parts)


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
        self.achieved = scene.add_icosphere(
            f"{prefix}/achieved", radius=0.012, color=ACHIEVED_COLOR, visible=False, cast_shadow=False
        )
        self.readout = scene.add_label(f"{prefix}/readout", "", visible=False)
        self.path = None

    def show_goal(self, space: GoalSpace, coarse_goal: np.ndarray, fine_goal: np.ndarray) -> None:
        c = np.asarray(coarse_goal, dtype=np.float64)
        self.goal.position = tuple(c[:3])
        self.goal.visible = True
        self.goal2.visible = c.shape[0] == 6  # PushAndReach: the gripper target
        if c.shape[0] == 6:
            self.goal2.position = tuple(c[3:6])
        pos = protoge_positions(space, fine_goal)
        self.ghost.visible = "gripper" in pos and space.name != "grip"
        if self.ghost.visible:
            self.ghost.position = tuple(pos["gripper"])
        text = protoge_readout(space, fine_goal)
        self.readout.visible = bool(text)
        if text:
            self.readout.text = "Protoge (ALL): " + text
            self.readout.position = tuple(c[:3] + np.array([0.0, 0.0, 0.15]))

    def show_achieved(self, position: np.ndarray) -> None:
        self.achieved.position = tuple(np.asarray(position, dtype=np.float64))
        self.achieved.visible = True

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
