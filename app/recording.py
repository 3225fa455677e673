"""A rollout (or a comparison) as a viser recording and as one HTML file that plays it offline.

viser records only a server's shared scene, and each lab tab has its own, so the
recording is built in a private viser server that no page can reach (it binds
loopback behind a random token nobody is told): the same scene, markers and per-step
poses, with a sleep of one env step (0.04 s) between frames. Two serializers record
the same messages: one gives the `.viser` file, the other viser's single-file HTML
client with the recording inside, which any browser plays with no server.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from html import escape

import numpy as np
import rich
import viser

from agent.goals import GoalSpace
from app import views
from app.access import AccessPolicy, guarded_viser, new_token
from app.compare import CompareView
from app.playback import FPS
from app.scene_cache import EnvScene
from app.simulator import Rollout
from scenes.markers import GoalMarkers
from scenes.viser_scene import MujocoScene

HOLD_END_S = 1.0  # the last frame stays this long before the recording loops
#: Above the table's far edge, inside the default view's frame (Compare's height, 1.25 m,
#: is above the top of that view).
SINGLE_LABEL_AT = (1.3, 0.75, 0.9)


@dataclass(frozen=True)
class Recorded:
    name: str
    rollout: Rollout
    space: GoalSpace


@dataclass(frozen=True)
class Recording:
    viser_bytes: bytes
    html: str


def verdict(rollout: Rollout) -> str:
    """How the rollout ended, in the coarse goal space the env itself scores.

    The exported page has no lab around it to say this, so the label carries it.
    """
    word = "success" if rollout.final_success else "failure"
    distance = float(np.linalg.norm(rollout.achieved[-1] - rollout.goal))
    return f"{word}, {distance:.3f} m from the goal (seed {rollout.seed})"


def _titled(html: str, title: str) -> str:
    """viser's client page is titled "Viser"; a downloaded file should say what it plays."""
    return html.replace("<title>Viser</title>", f"<title>{escape(title)}</title>", 1)


def record(env_scene: EnvScene, coarse: GoalSpace, a: Recorded, b: Recorded | None = None) -> Recording:
    """Record `a` (and `b` beside it, as the lab's Compare shows it) frame by frame."""
    with guarded_viser(AccessPolicy(new_token(), loopback=True)):
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        scene = server.scene
        scene.set_up_direction("+z")
        view = views.SIDE_BY_SIDE if b is not None else views.DEFAULT  # as the lab shows it
        server.initial_camera.position = view["position"]
        server.initial_camera.look_at = view["look_at"]
        server.initial_camera.up = (0.0, 0.0, 1.0)
        first = MujocoScene(scene, env_scene.bodies, env_scene.look)
        first.follow_camera(np.asarray(view["position"]), np.asarray(view["look_at"]))
        markers = GoalMarkers(scene)
        goal = a.rollout.goal
        markers.show_goal(a.space, coarse, goal, a.space.protoge(goal))
        markers.show_path(a.rollout.object_path)
        second = None
        if b is not None:
            second = CompareView(scene, env_scene, a.name, b.name)
            second.label_a.text = f"{a.name}: {verdict(a.rollout)}"
            second.label_b.text = f"{b.name}: {verdict(b.rollout)}"
            second.markers.show_goal(b.space, coarse, goal, b.space.protoge(goal))
            second.markers.show_path(b.rollout.object_path)
        else:
            scene.add_label("/label_a", f"{a.name}: {verdict(a.rollout)}", position=SINGLE_LABEL_AT)
        to_file, to_html = server.get_scene_serializer(), server.get_scene_serializer()
        frames = len(a.rollout.success)
        for k in range(frames):
            with server.atomic():
                first.set_poses(a.rollout.poses[k])
                markers.show_achieved(a.rollout.object_path[k])
                if second is not None and b is not None:
                    second.bodies.set_poses(b.rollout.poses[k])
                    second.markers.show_achieved(b.rollout.object_path[k])
            for s in (to_file, to_html):
                s.insert_sleep(HOLD_END_S if k == frames - 1 else 1.0 / FPS)
        title = f"ProtoGE: {a.name}" + (f" vs {b.name}" if b is not None else f", {verdict(a.rollout)}")
        return Recording(to_file.serialize(), _titled(to_html.as_html(), title))
    finally:
        _stop_quietly(server)


def _stop_quietly(server: viser.ViserServer) -> None:
    """viser prints "(viser) Server stopped" through rich's console whatever `verbose` says;
    in the lab's terminal, after an export, that reads as if the lab had stopped. stop()
    joins the server thread, which prints just before it ends, so muting rich's console
    for the call drops that line."""
    with _MUTED:
        server.stop()


class _MutedConsole:
    """rich's console is the process's, and tabs export from their own threads: the first
    export in mutes it, the last one out restores the console's own setting. While muted,
    rich output of the lab's own viser server is dropped too (a rejected client's version
    mismatch); the lab prints its own lines with print, which goes through."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.depth = 0
        self.was_quiet = False

    def __enter__(self) -> None:
        console = rich.get_console()
        with self.lock:
            if self.depth == 0:
                self.was_quiet, console.quiet = console.quiet, True
            self.depth += 1

    def __exit__(self, *exc: object) -> None:
        with self.lock:
            self.depth -= 1
            if self.depth == 0:
                rich.get_console().quiet = self.was_quiet


_MUTED = _MutedConsole()
