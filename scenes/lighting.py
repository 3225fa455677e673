"""The model's own lights and MuJoCo's headlight, as three.js (viser) lights.

MuJoCo lights a geom with fixed-function Phong: the ambient terms of all lights plus
each light's diffuse colour times n.l, on the geom's rgba. three.js's Lambert BRDF
carries a 1/pi that MuJoCo's does not, so every intensity here is pi times MuJoCo's
value: a face that MuJoCo lights with 0.8 gets 0.8 of its colour in the browser too.
Specular highlights are not reproduced (viser's standard material has no Phong term).

MuJoCo's headlight is a directional light that shines along the camera's view, on by
default (`visual/headlight active`), with or without model lights; the lab moves it
with each tab's camera. The background is the mean colour of the model's skybox.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import mujoco
import numpy as np

#: Directional lights in viser shine from their position toward the world origin.
DIRECTIONAL_DISTANCE = 5.0


@dataclass(frozen=True)
class Light:
    kind: Literal["directional", "spot", "ambient"]
    color: tuple[int, int, int]
    intensity: float
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    direction: tuple[float, float, float] = (0.0, 0.0, -1.0)
    angle: float = math.pi / 4  # spot: half-angle of the cone, radians
    cast_shadow: bool = False


def _color_intensity(rgb: np.ndarray) -> tuple[tuple[int, int, int], float]:
    """Split a MuJoCo colour (any magnitude) into an 8-bit hue and a three.js intensity."""
    rgb = np.asarray(rgb, dtype=np.float64)
    peak = float(rgb.max())
    if peak <= 0.0:
        return (0, 0, 0), 0.0
    hue = tuple(int(round(255 * v / peak)) for v in rgb)
    return (hue[0], hue[1], hue[2]), math.pi * peak


def model_lights(model: mujoco.MjModel) -> list[Light]:
    """The model's active lights, plus one ambient light summing every ambient term."""
    out: list[Light] = []
    ambient = np.array(model.vis.headlight.ambient, dtype=np.float64) * bool(model.vis.headlight.active)
    for i in range(model.nlight):
        if not model.light_active[i]:
            continue
        ambient = ambient + model.light_ambient[i]
        color, intensity = _color_intensity(model.light_diffuse[i])
        d = np.asarray(model.light_dir[i], dtype=np.float64)
        d = d / (np.linalg.norm(d) or 1.0)
        shadow = bool(model.light_castshadow[i])
        if _is_directional(model, i):
            pos = tuple(float(v) for v in -d * DIRECTIONAL_DISTANCE)
            out.append(Light("directional", color, intensity, position=pos, cast_shadow=shadow))
        else:
            out.append(
                Light(
                    "spot",
                    color,
                    intensity,
                    position=tuple(float(v) for v in model.light_pos[i]),
                    direction=tuple(float(v) for v in d),
                    angle=math.radians(float(model.light_cutoff[i])),
                    cast_shadow=shadow,
                )
            )
    color, intensity = _color_intensity(ambient)
    if intensity > 0:
        out.append(Light("ambient", color, intensity))
    return out


def _is_directional(model: mujoco.MjModel, i: int) -> bool:
    # MuJoCo >= 3.3 has light_type; older releases a light_directional flag.
    if hasattr(model, "light_type"):
        return int(model.light_type[i]) == int(mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    return bool(model.light_directional[i])


def headlight(model: mujoco.MjModel) -> Light | None:
    """MuJoCo's camera light (its diffuse part; its ambient is in `model_lights`)."""
    if not model.vis.headlight.active:
        return None
    color, intensity = _color_intensity(np.array(model.vis.headlight.diffuse))
    return Light("directional", color, intensity) if intensity > 0 else None


def headlight_position(camera_position: np.ndarray, look_at: np.ndarray) -> tuple[float, float, float]:
    """Where to put a viser directional light so that it shines along the view direction."""
    back = np.asarray(camera_position, dtype=np.float64) - np.asarray(look_at, dtype=np.float64)
    back = back / (np.linalg.norm(back) or 1.0)
    return tuple(float(v) for v in back * DIRECTIONAL_DISTANCE)


def background_rgb(model: mujoco.MjModel) -> tuple[int, int, int] | None:
    """The skybox's mean colour (Fetch: a gradient of two near-equal greens), or None."""
    for t in range(model.ntex):
        if int(model.tex_type[t]) == int(mujoco.mjtTexture.mjTEXTURE_SKYBOX):
            n = int(model.tex_width[t]) * int(model.tex_height[t]) * int(model.tex_nchannel[t])
            adr = int(model.tex_adr[t])
            pixels = np.asarray(model.tex_data[adr : adr + n]).reshape(-1, int(model.tex_nchannel[t]))
            mean = pixels[:, :3].mean(axis=0)
            return (int(round(mean[0])), int(round(mean[1])), int(round(mean[2])))
    return None


def add_lights(scene, lights: list[Light], prefix: str = "/lights") -> list:
    """Create viser handles for `lights` in one scene (a client's or the server's)."""
    handles = []
    for k, light in enumerate(lights):
        name = f"{prefix}/{k}-{light.kind}"
        if light.kind == "ambient":
            handles.append(scene.add_light_ambient(name, color=light.color, intensity=light.intensity))
        elif light.kind == "directional":
            handles.append(
                scene.add_light_directional(
                    name,
                    color=light.color,
                    intensity=light.intensity,
                    position=light.position,
                    cast_shadow=light.cast_shadow,
                )
            )
        else:
            handles.append(
                scene.add_light_spot(
                    name,
                    color=light.color,
                    intensity=light.intensity,
                    position=light.position,
                    direction=light.direction,
                    angle=light.angle,
                    decay=0.0,  # MuJoCo's default attenuation (1, 0, 0) is none
                    cast_shadow=light.cast_shadow,
                )
            )
    return handles
