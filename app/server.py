"""The lab: a viser server with one independent session per browser tab.

Each tab gets its own scene, goal, simulator and rollout. GUI callbacks only validate
and enqueue commands; one worker thread per tab owns its simulator (and MjData), and
one playback thread per tab moves the bodies along a finished rollout. Jobs are
shared: every tab sees the same job list, read back from the runs directory.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import viser
import viser.uplot as uplot

from agent.checkpoint import CheckpointError
from agent.goals import ENVS, coarse_space_name, goal_space, space_names
from agent.policy import Policy, load_policy
from app.access import LOOPBACK_HOSTS, AccessPolicy, guarded_viser, new_token
from app.jobs import Agents, JobManager, JobSpec
from app.simulator import GoalError, Rollout, Simulator
from scenes.convert import BodyMesh, body_meshes
from scenes.lighting import background_rgb, headlight, model_lights
from scenes.markers import GoalMarkers
from scenes.viser_scene import MujocoScene, SceneLook

log = logging.getLogger("protoge.lab")
DEFAULT_AGENT = "push-objgrip-futureactual"
FPS = 25.0  # Fetch steps are 0.04 s, so speed 1x plays 25 steps per second
REPO = Path(__file__).resolve().parent.parent
HELP = REPO / "static" / "help.md"  # the GUI's Help folder
CAMERA = {"position": (2.15, 0.05, 1.05), "look_at": (1.3, 0.75, 0.425)}


@dataclass(frozen=True)
class EnvScene:
    """Meshes of one env, built once and shared by all tabs (they are immutable)."""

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
                from agent.envs import make_env

                e = make_env(env)
                model = e.unwrapped.model
                look = SceneLook(tuple(model_lights(model)), headlight(model), background_rgb(model))
                self._scenes[env] = EnvScene(env, body_meshes(model), look)
                e.close()
            return self._scenes[env]


class Session:
    """One browser tab: its scene, GUI, simulator worker and playback loop."""

    def __init__(self, lab: Lab, client: viser.ClientHandle):
        self.lab = lab
        self.client = client
        self.commands: queue.Queue[tuple[str, tuple]] = queue.Queue()
        self.closed = threading.Event()
        self.sim: Simulator | None = None
        self.policy: Policy | None = None
        self.agent_name: str | None = None
        self.rollout: Rollout | None = None
        self.frame = 0
        self.playing = False
        self.mj_scene: MujocoScene | None = None
        self.rng = np.random.default_rng()
        self._build_gui()
        self.markers = GoalMarkers(client.scene)
        client.camera.position = CAMERA["position"]
        client.camera.look_at = CAMERA["look_at"]
        client.camera.up_direction = (0.0, 0.0, 1.0)
        client.camera.on_update(self._on_camera)
        client.scene.on_click()(self._on_scene_click)
        self.worker = threading.Thread(target=self._work, name=f"sim-{client.client_id}", daemon=True)
        self.player = threading.Thread(target=self._play, name=f"play-{client.client_id}", daemon=True)
        self.worker.start()
        self.player.start()
        env = self.lab.default_env()
        self.enqueue("load_env", env, self.lab.default_agent(env))

    # -- GUI ----------------------------------------------------------------
    def _build_gui(self) -> None:
        gui = self.client.gui
        gui.configure_theme(control_width="large")
        with gui.add_folder("Agent"):
            self.env_dd = gui.add_dropdown("Env", options=list(ENVS), initial_value="push")
            self.agent_dd = gui.add_dropdown("Agent", options=["(none)"])
            self.space_md = gui.add_markdown("Goal space: -")
        with gui.add_folder("Goal"):
            self.message = gui.add_markdown("Click on the table to set a goal.")
            self.goal_vec = gui.add_vector3("Goal (x, y, z)", initial_value=(1.3, 0.75, 0.42), step=0.01)
            self.height = gui.add_slider(
                "Height (PickAndPlace)", min=0.0, max=0.45, step=0.01, initial_value=0.0, visible=False
            )
            self.set_goal_btn = gui.add_button("Set goal")
            self.random_btn = gui.add_button("Random goal")
            self.seed_num = gui.add_number("Start seed", initial_value=0, min=0, max=2**31 - 1, step=1)
            self.reset_btn = gui.add_button("Reset start (new seed)")
        with gui.add_folder("Rollout"):
            self.play_btn = gui.add_button("Play")
            self.pause_btn = gui.add_button("Pause")
            self.step_btn = gui.add_button("Step")
            self.scrub = gui.add_slider("Step", min=0, max=50, step=1, initial_value=0)
            self.speed = gui.add_slider("Speed", min=0.1, max=4.0, step=0.1, initial_value=1.0)
            self.result = gui.add_markdown("Result: no rollout yet")
        self.jobs_panel = JobsPanel(
            self.lab, self.client, self.show_message, on_new_agents=lambda: self.enqueue("refresh_agents")
        )
        with gui.add_folder("Help", expand_by_default=False):
            self.help_md = gui.add_markdown(self.lab.help_text)

        self.env_dd.on_update(lambda _: self.enqueue("load_env", self.env_dd.value, None))
        self.agent_dd.on_update(lambda _: self.enqueue("load_agent", self.agent_dd.value))
        self.set_goal_btn.on_click(lambda _: self.enqueue("set_goal", self._typed_goal()))
        self.random_btn.on_click(lambda _: self.enqueue("random_goal"))
        self.reset_btn.on_click(lambda _: self.enqueue("reset", None))
        self.seed_num.on_update(lambda _: self.enqueue("reset", int(self.seed_num.value)))
        self.play_btn.on_click(lambda _: self.enqueue("play"))
        self.pause_btn.on_click(lambda _: self._pause())
        self.step_btn.on_click(lambda _: self._step())
        self.scrub.on_update(lambda _: self._scrub())

    def _typed_goal(self) -> np.ndarray:
        g = np.array(self.goal_vec.value, dtype=np.float64)
        if self.sim is not None and self.sim.coarse.dim == 6:  # PushAndReach: keep the gripper target
            g = np.concatenate([g, self.sim.goal[3:]])
        return g

    def show_message(self, text: str) -> None:
        self.message.content = text

    def enqueue(self, name: str, *args) -> None:
        self.commands.put((name, args))

    # -- the worker: owns the simulator --------------------------------------
    def _work(self) -> None:
        while not self.closed.is_set():
            try:
                name, args = self.commands.get(timeout=0.2)
            except queue.Empty:
                continue
            try:
                getattr(self, f"_cmd_{name}")(*args)
            except (GoalError, CheckpointError, ValueError) as e:
                self.show_message(f"**Refused:** {e}")
            except Exception as e:  # keep the tab alive whatever one command does
                if self.closed.is_set():
                    return
                log.exception("command %s failed", name)
                self.show_message(f"**Error:** {type(e).__name__}: {e}")
            finally:
                self.commands.task_done()

    def wait_idle(self, timeout: float = 30.0) -> None:
        """Block until every queued command has run (tests and scripts use this)."""
        deadline = time.monotonic() + timeout
        while self.commands.unfinished_tasks and time.monotonic() < deadline:
            time.sleep(0.01)
        if self.commands.unfinished_tasks:
            raise TimeoutError("session commands did not finish in time")

    def _cmd_load_env(self, env: str, agent: str | None) -> None:
        if self.sim is not None:
            self.sim.close()
        scene = self.lab.scenes.get(env)
        self.playing = False
        self.rollout = None
        if self.mj_scene is not None:
            self.mj_scene.remove()
        self.mj_scene = MujocoScene(self.client.scene, scene.bodies, scene.look)
        self.mj_scene.follow_camera(self.client.camera.position, self.client.camera.look_at)
        self.sim = Simulator(env, scene.body_ids)
        if self.env_dd.value != env:
            self.env_dd.value = env
        self.height.visible = env == "pickandplace"
        names = self.lab.agent_names(env)
        self.agent_dd.options = names or ["(none)"]
        chosen = agent if agent in names else (names[0] if names else "(none)")
        self.agent_dd.value = chosen
        self._cmd_load_agent(chosen)
        self._cmd_reset(int(self.seed_num.value), force=True)

    def _cmd_refresh_agents(self) -> None:
        """A job finished: offer its agent without disturbing the current choice."""
        if self.sim is not None:
            names = self.lab.agent_names(self.sim.env_name)
            if names and set(names) != set(self.agent_dd.options):
                current = self.agent_dd.value
                self.agent_dd.options = names
                if current in names:
                    self.agent_dd.value = current

    def _cmd_load_agent(self, name: str) -> None:
        if name == self.agent_name and self.policy is not None:
            return  # the dropdown echoing a value this session set itself
        self.policy, self.agent_name = None, None
        if name == "(none)":
            self.space_md.content = "Goal space: no trained agent for this env; train one below."
            return
        policy = load_policy(self.lab.agents.path(name))
        if self.sim is not None and policy.env != self.sim.env_name:
            raise ValueError(f"agent {name} was trained on {policy.env}")
        self.policy, self.agent_name = policy, name
        self.rollout = None
        space = policy.space
        label = space.label() + ("" if space.name != coarse_space_name(space.env) else " (native)")
        self.space_md.content = f"Goal space: **{label}**, relabel {policy.meta.get('relabel', '?')}"
        if self.sim is not None:
            self._show_goal()

    def _cmd_reset(self, seed: int | None, force: bool = False) -> None:
        """New start state. `None` draws a seed; the seed box then echoes it back (a no-op)."""
        assert self.sim is not None
        if seed is None:
            seed, force = int(self.rng.integers(0, 1_000_000)), True
            self.seed_num.value = seed
        elif seed == self.sim.seed and not force:
            return
        self.sim.reset(seed)
        self.rollout = None
        self.playing = False
        self._set_poses(self.sim.start_poses())
        self.markers.show_path(None)
        self.result.content = f"Result: no rollout yet (start seed {seed})"
        self._show_goal()

    def _cmd_set_goal(self, goal: np.ndarray) -> None:
        assert self.sim is not None
        self.sim.set_goal(goal)
        self._goal_changed()

    def _cmd_random_goal(self) -> None:
        assert self.sim is not None
        self.sim.random_goal(self.rng)
        self._goal_changed()

    def _goal_changed(self) -> None:
        self.rollout = None
        self.playing = False
        self.markers.show_path(None)
        self.result.content = "Result: goal changed; press Play"
        self._show_goal()

    def _show_goal(self) -> None:
        assert self.sim is not None
        goal = self.sim.goal
        self.goal_vec.value = tuple(float(v) for v in goal[:3])
        space = (
            self.policy.space
            if self.policy
            else goal_space(self.sim.env_name, coarse_space_name(self.sim.env_name))
        )
        fine = space.protoge(goal)
        self.markers.show_goal(space, goal, fine)
        text = "goal " + np.array2string(goal, precision=3)
        if self.policy is not None and space.name != coarse_space_name(space.env):
            text += f" → Protoge ({space.label()}) " + np.array2string(
                fine[: min(6, fine.shape[0])], precision=3
            )
        self.show_message(text)

    def _cmd_play(self) -> None:
        if self.policy is None:
            raise ValueError("no trained agent for this env: pick one or train one in Jobs")
        assert self.sim is not None
        if self.rollout is None:
            self.rollout = self.sim.rollout(self.policy)
            self.markers.show_path(self.rollout.object_path)
            self.frame = 0
        elif self.frame >= len(self.rollout.success) - 1:
            self.frame = 0
        self.playing = True

    # -- playback ------------------------------------------------------------
    def _pause(self) -> None:
        self.playing = False

    def _step(self) -> None:
        self.playing = False
        if self.rollout is not None:
            self._show_frame(min(self.frame + 1, len(self.rollout.success) - 1))

    def _scrub(self) -> None:
        if self.rollout is not None and int(self.scrub.value) != self.frame:
            self.playing = False
            self._show_frame(int(self.scrub.value))

    def _set_poses(self, poses: np.ndarray) -> None:
        if self.mj_scene is not None:
            with self.client.atomic():
                self.mj_scene.set_poses(poses)

    def _on_camera(self, camera) -> None:
        """MuJoCo's headlight shines along the view, so it follows this tab's camera."""
        scene = self.mj_scene
        if scene is not None:
            scene.follow_camera(camera.position, camera.look_at)

    def _show_frame(self, k: int) -> None:
        r = self.rollout
        if r is None:
            return
        self.frame = k
        self._set_poses(r.poses[k])
        self.markers.show_achieved(r.object_path[k])
        if int(self.scrub.value) != k:
            self.scrub.value = k
        last = len(r.success) - 1
        status = "reached" if r.success[k] else "not reached"
        text = f"Step {k}/{last}: goal {status}"
        if k == last:
            text = f"**Final: {'success' if r.final_success else 'failure'}** (step {last}, seed {r.seed})"
        self.result.content = text

    def _play(self) -> None:
        t_last = time.perf_counter()
        pos = 0.0
        while not self.closed.is_set():
            time.sleep(1.0 / FPS)
            now = time.perf_counter()
            dt, t_last = now - t_last, now
            r = self.rollout
            if not self.playing or r is None:
                pos = float(self.frame)
                continue
            pos = min(pos + dt * FPS * float(self.speed.value), len(r.success) - 1)
            k = int(pos)
            if k != self.frame or k == 0:
                try:
                    self._show_frame(k)
                except Exception:  # the tab went away mid-rollout
                    return
            if k >= len(r.success) - 1:
                self.playing = False

    def close(self) -> None:
        self.closed.set()
        self.jobs_panel.close()
        if self.sim is not None:
            self.sim.close()
            self.sim = None

    def _on_scene_click(self, event) -> None:
        """Intersect the click ray with the table top (PickAndPlace: plus the height slider)."""
        if self.sim is None:
            return
        o, d = np.asarray(event.ray_origin), np.asarray(event.ray_direction)
        z0 = float(self.sim.low[2])
        if abs(d[2]) < 1e-9:
            return
        t = (z0 - o[2]) / d[2]
        if t <= 0:
            self.show_message("**Refused:** click the table, not the sky")
            return
        p = o + t * d
        p[2] = z0 + (float(self.height.value) if self.sim.env_name == "pickandplace" else 0.0)
        goal = p if self.sim.coarse.dim == 3 else np.concatenate([p, self.sim.goal[3:]])
        self.enqueue("set_goal", goal)


class JobsPanel:
    """The shared job list as seen from one tab: launch, progress, curves, cancel."""

    def __init__(
        self,
        lab: Lab,
        client: viser.ClientHandle,
        message: Callable[[str], None],
        on_new_agents: Callable[[], None] = lambda: None,
    ):
        self.lab = lab
        self.client = client
        self.message = message
        self.on_new_agents = on_new_agents
        self._done: set[str] = set()
        self.closed = threading.Event()
        gui = client.gui
        with gui.add_folder("Jobs", expand_by_default=False):
            self.kind = gui.add_dropdown("Kind", options=["train", "transfer"], initial_value="train")
            self.env = gui.add_dropdown("Job env", options=list(ENVS), initial_value="push")
            self.goal = gui.add_dropdown(
                "Goal space", options=["objgrip", "obj", "all", "obj-0.03"], initial_value="objgrip"
            )
            self.relabel = gui.add_dropdown("Relabel", options=["futureactual", "future"])
            self.preset = gui.add_dropdown("Preset", options=["cpu", "paper"])
            self.episodes = gui.add_number("Episodes", initial_value=1000, min=1, max=100_000, step=1)
            self.seed = gui.add_number("Seed", initial_value=0, min=0, max=2**31 - 1, step=1)
            self.source = gui.add_dropdown("Transfer from", options=["(none)"], visible=False)
            self.launch = gui.add_button("Launch job")
            self.status = gui.add_markdown("No jobs yet.")
            self.bar = gui.add_progress_bar(0.0, visible=False)
            self.curve = gui.add_uplot(
                data=(np.zeros(1), np.zeros(1)),
                series=(uplot.Series(label="episodes"), uplot.Series(label="(no runs)", stroke="gray")),
                title="Coarse test success",
                aspect=1.6,
                visible=False,
            )
            self.cancel_dd = gui.add_dropdown("Running job", options=["(none)"])
            self.cancel_btn = gui.add_button("Cancel job")
        self.env.on_update(lambda _: self._env_changed())
        self.kind.on_update(lambda _: self._kind_changed())
        self.launch.on_click(lambda _: self._launch())
        self.cancel_btn.on_click(lambda _: self._cancel())
        self._last_key: object = None
        self.thread = threading.Thread(target=self._refresh_loop, daemon=True)
        self.thread.start()

    def _env_changed(self) -> None:
        env = self.env.value
        names = [s.replace("obj-<eps>", "obj-0.03") for s in space_names(env)]
        self.goal.options = names
        self.goal.value = "objgrip" if "objgrip" in names else names[0]

    def _kind_changed(self) -> None:
        transfer = self.kind.value == "transfer"
        self.source.visible = transfer
        if transfer:
            self.env.value = "pushandreach"
            self.source.options = self.lab.agent_names("push") or ["(none)"]

    def spec(self) -> JobSpec:
        init = None
        if self.kind.value == "transfer":
            if self.source.value == "(none)":
                raise ValueError("choose a trained Push agent to transfer from")
            init = self.source.value
        return JobSpec(
            env=self.env.value,
            goal=self.goal.value,
            relabel=self.relabel.value,
            preset=self.preset.value,
            episodes=int(self.episodes.value),
            seed=int(self.seed.value),
            init=init,
        )

    def _launch(self) -> None:
        try:
            name = self.lab.jobs.launch(self.spec())
            self.message(f"Started job **{name}**")
        except (ValueError, CheckpointError) as e:
            self.message(f"**Refused:** {e}")
        self.refresh()

    def _cancel(self) -> None:
        try:
            self.lab.jobs.cancel(self.cancel_dd.value)
            self.message(f"Cancelled {self.cancel_dd.value}")
        except ValueError as e:
            self.message(f"**Refused:** {e}")
        self.refresh()

    def refresh(self) -> None:
        jobs = self.lab.jobs.list()
        key = [(j.name, j.status, j.progress.get("episodes"), len(j.metrics)) for j in jobs]
        if key == self._last_key:
            return
        self._last_key = key
        if not jobs:
            self.status.content = "No jobs yet."
            return
        rows = ["| job | status | episodes | test success |", "|---|---|---|---|"]
        for j in jobs[-8:]:
            succ = f"{j.metrics[-1]['test_success']:.2f}" if j.metrics else "-"
            total = j.progress.get("total_episodes", j.config.get("episodes", "?"))
            rows.append(f"| {j.name} | {j.status} | {j.progress.get('episodes', 0)}/{total} | {succ} |")
        errors = [
            f"**{j.name} failed:**\n```\n{j.error}\n```"
            for j in jobs[-8:]
            if j.status == "failed" and j.error
        ]
        self.status.content = "\n".join(rows) + ("\n\n" + "\n\n".join(errors[-2:]) if errors else "")
        done = {j.name for j in jobs if j.status == "done"}
        if done - self._done:
            self.on_new_agents()
        self._done = done
        running = [j for j in jobs if j.status == "running"]
        self.cancel_dd.options = [j.name for j in running] or ["(none)"]
        shown = running[0] if running else jobs[-1]
        self.bar.visible = True
        self.bar.value = 100.0 * shown.fraction
        self._update_curve([j for j in jobs if j.metrics][-4:])

    def _update_curve(self, jobs: list) -> None:
        if not jobs:
            return
        xs = np.array(sorted({m["episodes"] for j in jobs for m in j.metrics}), dtype=np.float64)
        ys = []
        for j in jobs:
            lookup = {m["episodes"]: m["test_success"] for m in j.metrics}
            ys.append(np.array([lookup.get(x, np.nan) for x in xs], dtype=np.float64))
        colors = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd"]
        series = [uplot.Series(label="episodes")] + [
            uplot.Series(label=j.name[:40], stroke=colors[i % 4], width=2, spanGaps=True)
            for i, j in enumerate(jobs)
        ]
        with self.client.atomic():  # series and data must change together
            self.curve.series = tuple(series)
            self.curve.data = (xs, *ys)
            self.curve.scales = {"y": uplot.Scale(auto=False, range=(0.0, 1.0))}
            self.curve.visible = True

    def _refresh_loop(self) -> None:
        while not self.closed.wait(1.0):
            try:
                self.refresh()
            except Exception:
                if self.closed.is_set():
                    return
                log.exception("job refresh failed")

    def close(self) -> None:
        self.closed.set()


class Lab:
    """The server: scenes shared, sessions per client, jobs in the runs dir."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 8080,
        runs_dir: Path = Path("runs"),
        checkpoints_dir: Path | None = None,
        max_jobs: int = 2,
        token: str | None = None,
        no_token: bool = False,
    ):
        """`token`: the access token (a random one when None); `no_token`: none at all,
        which only loopback allows (any local user, but still no other website)."""
        loopback = host in LOOPBACK_HOSTS
        if no_token and not loopback:
            raise ValueError(f"--no-token is for loopback only; binding {host} needs the token")
        if token is not None and len(token) < 16:
            raise ValueError("the access token must be at least 16 characters")
        self.access = AccessPolicy(None if no_token else (token or new_token()), loopback)
        self.help_text = HELP.read_text(encoding="utf-8")
        self.runs_dir = Path(runs_dir)
        self.agents = Agents(self.runs_dir, checkpoints_dir or REPO / "checkpoints")
        self.jobs = JobManager(self.runs_dir, self.agents, max_running=max_jobs)
        self.scenes = SceneCache()
        self.sessions: dict[int, Session] = {}
        self._lock = threading.Lock()
        with guarded_viser(self.access):
            self.server = viser.ViserServer(host=host, port=port, label="ProtoGE Lab", verbose=False)
        self.access.port = self.server.get_port()
        self.server.scene.set_up_direction("+z")
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)

    @property
    def base_url(self) -> str:
        host = self.server.get_host()
        return f"http://{'[' + host + ']' if ':' in host else host}:{self.server.get_port()}"

    @property
    def url(self) -> str:
        """The URL to open: it carries the token, which the page swaps for a cookie."""
        token = self.access.token
        return self.base_url + (f"/?token={token}" if token else "/")

    def default_env(self) -> str:
        meta = self.agents.list().get(DEFAULT_AGENT)
        return str(meta["env"]) if meta else "push"

    def default_agent(self, env: str) -> str | None:
        names = self.agent_names(env)
        if DEFAULT_AGENT in names:
            return DEFAULT_AGENT
        return names[0] if names else None

    def agent_names(self, env: str) -> list[str]:
        return [n for n, m in self.agents.list().items() if m.get("env") == env]

    def _connect(self, client: viser.ClientHandle) -> None:
        session = Session(self, client)
        with self._lock:
            self.sessions[client.client_id] = session

    def _disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            session = self.sessions.pop(client.client_id, None)
        if session is not None:
            session.close()

    def stop(self) -> None:
        with self._lock:
            sessions = list(self.sessions.values())
            self.sessions.clear()
        for s in sessions:
            s.close()
        self.jobs.shutdown()
        self.server.stop()
