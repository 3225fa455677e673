"""One env's MuJoCo scene in one viser scene: bodies, the model's lights, headlight, background.

Built once per env change; per frame only the body frames' poses change (`set_poses`).
Each body is a frame whose children are its geoms, one mesh per geom with MuJoCo's
colour (`scenes.convert.geom_rgba`), lit by the model's lights instead of viser's
default environment map (`scenes.lighting`).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from scenes.convert import BodyMesh
from scenes.lighting import Light, add_lights, headlight_position


@dataclass(frozen=True)
class SceneLook:
    """What an env's scene looks like, computed once per env and shared by all tabs."""

    lights: tuple[Light, ...]
    headlight: Light | None
    background: tuple[int, int, int] | None


class MujocoScene:
    """The handles of one env's scene in one client; `remove` before building another."""

    def __init__(
        self,
        scene,
        bodies: list[BodyMesh],
        look: SceneLook,
        prefix: str = "/mujoco",
        lit: bool = True,
        stop: threading.Event | None = None,
    ):
        """`lit=False` builds a copy of the bodies only (a second agent's scene beside the
        first, under a prefix whose frame offsets it), which the first's lights light.

        A build sends every body's meshes; once `stop` is set (the tab closed) it adds no
        more bodies, and the part built is good only for `remove`, which takes it away.
        """
        self.scene = scene
        self.prefix = prefix
        if lit:
            scene.configure_environment_map(None)  # MuJoCo lights only
            scene.configure_default_lights(enabled=False)
            if look.background is not None:
                scene.set_background_image(np.full((4, 4, 3), look.background, dtype=np.uint8), format="png")
        self.frames = []
        self._handles = []
        self.headlight = None
        stopped = stop.is_set if stop is not None else lambda: False
        for b in bodies:
            if stopped():
                return
            frame = scene.add_frame(f"{prefix}/bodies/{b.body_id}", show_axes=False)
            self.frames.append(frame)
            for part in b.parts:
                rgba = part.rgba
                self._handles.append(
                    scene.add_mesh_simple(
                        f"{prefix}/bodies/{b.body_id}/g{part.geom_id}",
                        np.asarray(part.mesh.vertices, dtype=np.float32),
                        np.asarray(part.mesh.faces, dtype=np.uint32),
                        color=tuple(int(round(255 * c)) for c in rgba[:3]),
                        opacity=float(rgba[3]) if rgba[3] < 1.0 else None,
                        cast_shadow=False,
                        receive_shadow=False,
                    )
                )
        if not lit or stopped():
            return
        self._handles += add_lights(scene, list(look.lights), prefix=f"{prefix}/lights")
        if look.headlight is not None:
            self.headlight = add_lights(scene, [look.headlight], prefix=f"{prefix}/headlight")[0]

    def set_poses(self, poses: np.ndarray) -> None:
        """(B, 7) [x, y, z, qw, qx, qy, qz] poses, one per body, in `bodies` order."""
        for frame, p in zip(self.frames, poses, strict=True):
            frame.position = p[:3]
            frame.wxyz = p[3:]

    def follow_camera(self, position: np.ndarray, look_at: np.ndarray) -> None:
        """Point the headlight along the view, as MuJoCo's does."""
        if self.headlight is not None:
            self.headlight.position = headlight_position(position, look_at)

    def remove(self) -> None:
        for h in self._handles + self.frames + ([self.headlight] if self.headlight else []):
            h.remove()
        self._handles, self.frames, self.headlight = [], [], None
