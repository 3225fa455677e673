"""Each env's scene (meshes, lights, background), built once and shared by all tabs."""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from agent.envs import make_env
from scenes.convert import BodyMesh, body_meshes
from scenes.lighting import background_rgb, headlight, model_lights
from scenes.viser_scene import SceneLook


@dataclass(frozen=True)
class EnvScene:
    """Immutable, so tabs share it without locks."""

    env: str
    bodies: list[BodyMesh]
    look: SceneLook

    @property
    def body_ids(self) -> np.ndarray:
        return np.array([b.body_id for b in self.bodies])


class SceneCache:
    def __init__(self) -> None:
        self._scenes: dict[str, EnvScene] = {}
        self._lock = threading.Lock()

    def get(self, env: str) -> EnvScene:
        with self._lock:
            if env not in self._scenes:
                e = make_env(env)
                model = e.unwrapped.model
                look = SceneLook(tuple(model_lights(model)), headlight(model), background_rgb(model))
                self._scenes[env] = EnvScene(env, body_meshes(model), look)
                e.close()
            return self._scenes[env]
