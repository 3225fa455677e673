"""One browser tab of the lab: its scene, goal, simulator and rollout playback.

Threading: viser runs GUI callbacks on its own threads. They only validate and put a
typed command (`app.commands`) on this tab's queue. One worker thread per tab owns
all of the tab's state (simulator and MjData, policy, rollout, playback clock) and
is the only thread that reads or writes it; between commands it advances playback.
So no field is shared between threads, and a slow command never races the player.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from typing import Any

import numpy as np
import viser

from agent.checkpoint import CheckpointError
from agent.goals import ENVS, coarse_space_name
from agent.policy import Policy, load_policy
from agent.runstate import policy_stamp
from app import commands as cmd
from app import views
from app.agent_card import AgentCard, agent_card
from app.agents import Agents
from app.belief_layers import BeliefLayers
from app.compare import CompareView, PairEvaluation, evaluation_table, verdicts
from app.jobs import JobManager
from app.jobs_panel import JobsPanel
from app.markdown import escape
from app.placing import Placement, part_label
from app.playback import FPS, Playback
from app.recording import Recorded, record
from app.scene_cache import SceneCache
from app.simulator import GoalError, Rollout, Simulator
from app.tab_widgets import GOAL_HINT, NO_ENV_OPTION, VALUE_HELP, CompareWidgets, InspectWidgets
from app.widgets import finite_number
from scenes.markers import GoalMarkers, GoalRegion
from scenes.viser_scene import MujocoScene

log = logging.getLogger("protoge.lab")
WATCH_EVERY_S = 2.0  # how often a watching tab looks for its job's next checkpoint
WAITING = -1  # the watched stamp while the job has no checkpoint yet (real stamps are mtimes)
#: What the Compare tab's widgets ask for: their failures are said in that tab as well.
COMPARE_COMMANDS = (cmd.SetAgentB, cmd.Evaluate)
#: What acts on the loaded env. After a switch that failed there is none, and these are
#: refused by that reason rather than failing on whatever half of two envs was left.
NEEDS_ENV = (
    cmd.LoadAgent,
    cmd.SetGoal,
    cmd.ClickGoal,
    cmd.SetHeight,
    cmd.SetGoalPart,
    cmd.RandomGoal,
    cmd.Reset,
    cmd.Play,
    cmd.Step,
    cmd.SuccessMap,
    cmd.Export,
    cmd.SetAgentB,
    cmd.Evaluate,
)
NO_ENV = "no env is loaded (a failed switch leaves none): choose one in the Env menu"
#: The Protoge dims the goal line prints (OBJGRIP's 6 whole; ALL's first 6, then a note).
GOAL_DIMS_SHOWN = 6


class TabClosed(Exception):
    """Raised into a long command (the success map) when its tab closes: it stops at once."""


class Session:
    """One browser tab. `enqueue` is the only way in from other threads."""

    def __init__(
        self,
        client: viser.ClientHandle,
        scenes: SceneCache,
        agents: Agents,
        jobs: JobManager,
        help_text: str,
        can_run_jobs: bool = True,
    ):
        self.client = client
        self.scenes = scenes
        self.agents = agents
        self.commands: queue.Queue[cmd.Command] = queue.Queue()
        self.closed = threading.Event()
        # Owned by the worker thread from here on.
        self.sim: Simulator | None = None
        self.policy: Policy | None = None
        self.agent_name: str | None = None
        self.rollout: Rollout | None = None
        self.playback = Playback()
        self.start_seed = 0
        self.click_height = 0.0  # a part placed in the air: clicks land this high above its range's floor
        self.placement: Placement | None = None  # the part of the coarse goal clicks place
        self.mj_scene: MujocoScene | None = None
        self.compare: CompareView | None = None
        self.policy_b: Policy | None = None
        self.name_b: str | None = None
        self.rollout_b: Rollout | None = None
        self.value_shown = False
        self.watching: str | None = None  # a running job's run name
        self.watched_stamp: int | None = None  # its checkpoint's meta.json mtime, last loaded
        self.watch_checked = 0.0
        self.agents_checked = time.perf_counter()
        self.agents_failing = False  # the timed look at the disk failed last time (logged once)
        # Agent loads (LoadAgent, SetAgentB) put in the queue and not yet run: while one waits,
        # the timed look leaves its menu on the pick (`_refresh_agents`). Counted on the way in
        # by any thread, out by the worker, whatever the command then does.
        self._loads_lock = threading.Lock()
        self._loads_queued: dict[type, int] = {cmd.LoadAgent: 0, cmd.SetAgentB: 0}
        self._camera_lock = threading.Lock()
        self._camera: tuple[np.ndarray, np.ndarray] | None = None  # the latest view, for the headlight
        self.last_evaluation: tuple[dict, dict] | None = None
        self.rng = np.random.default_rng()
        tabs = client.gui.add_tab_group()
        with tabs.add_tab("Inspect"):
            self.ui = InspectWidgets.build(client.gui, self._user, self.enqueue)
        with tabs.add_tab("Compare"):
            self.ui_b = CompareWidgets.build(client.gui, lambda build: self._user(build, compare=True))
        self.evaluation = PairEvaluation(self.ui_b.eval_bar, self.closed)
        with tabs.add_tab("Train"):
            self.jobs_panel = JobsPanel(
                client,
                jobs,
                agents,
                lambda text: self.enqueue(cmd.Say(text)),
                lambda: self.enqueue(cmd.RefreshAgents()),
                can_run_jobs,
                on_watch=lambda run: self.enqueue(cmd.Watch(run)),
            )
        with tabs.add_tab("Help"):
            self.help_md = client.gui.add_markdown(help_text)
        self.markers = GoalMarkers(client.scene)
        self.region = GoalRegion(client.scene)
        self.layers = BeliefLayers(client.scene)
        client.camera.position = views.DEFAULT["position"]
        client.camera.look_at = views.DEFAULT["look_at"]
        client.camera.up_direction = (0.0, 0.0, 1.0)
        client.camera.on_update(self._on_camera)
        client.scene.on_click()(self._on_scene_click)
        self._handler_table = self._handlers()
        self.worker = threading.Thread(target=self._work, name=f"tab-{client.client_id}", daemon=True)
        env = agents.default_env()
        self.enqueue(cmd.LoadEnv(env, agents.default_agent(env)))
        # Threads start last, so a failure above leaves nothing running.
        self.worker.start()
        self.jobs_panel.start()

    # -- GUI: callbacks validate and enqueue (`app.tab_widgets`) --------------
    def _user(self, build, compare: bool = False) -> None:
        """Build a command from widget values; a bad value is refused here, with its reason."""
        try:
            self.enqueue(build())
        except (ValueError, TypeError) as e:
            self.enqueue(cmd.Say(f"**Refused:** {escape(str(e))}", compare))

    def _refuse(self, text: str, compare: bool) -> None:
        """Say why in the Inspect tab's message line and, for the Compare tab's own widgets,
        in that tab too: a refusal shown only in a tab out of sight reads as a dead button."""
        self.show_message(text)
        if compare:
            self.ui_b.note_md.content = text

    def show_message(self, text: str) -> None:
        self.ui.message.content = text

    def enqueue(self, command: cmd.Command) -> None:
        self._count_load(command, +1)
        self.commands.put(command)

    def _count_load(self, command: cmd.Command, step: int) -> None:
        if type(command) in self._loads_queued:
            with self._loads_lock:
                self._loads_queued[type(command)] += step

    def _on_camera(self, camera: Any) -> None:
        """MuJoCo's headlight shines along the view: keep the latest view for the worker to apply
        (a drag sends dozens a second; only the last one matters)."""
        with self._camera_lock:
            self._camera = (np.asarray(camera.position, dtype=np.float64), np.asarray(camera.look_at))

    def _on_scene_click(self, event: Any) -> None:
        """Check the click ray's numbers; the worker meets it with the placed part's plane (`app.placing`)."""
        try:
            o = np.array([finite_number(v, "click", -1e6, 1e6) for v in event.ray_origin])
            d = np.array([finite_number(v, "click", -1e6, 1e6) for v in event.ray_direction])
        except (ValueError, TypeError) as e:
            self.enqueue(cmd.Say(f"**Refused:** {escape(str(e))}"))
            return
        self.enqueue(cmd.ClickGoal(o, d))

    # -- the worker: owns everything below ------------------------------------
    def _work(self) -> None:
        last = time.perf_counter()
        while not self.closed.is_set():
            timeout = 1.0 / FPS if self.playback.playing else 0.2
            try:
                command = self.commands.get(timeout=timeout)
            except queue.Empty:
                command = None
            if command is not None:
                try:
                    self._run(command)
                finally:
                    self._count_load(command, -1)
                last = time.perf_counter()  # a slow command (a rollout) does not skip frames
            now = time.perf_counter()
            self._run(cmd.Tick(now - last), queued=False)
            if self.watching is not None and now - self.watch_checked >= WATCH_EVERY_S:
                self.watch_checked = now
                self._run(cmd.Watch(self.watching), queued=False)
            if now - self.agents_checked >= self.agents.rescan_every_s:
                self.agents_checked = now
                self._poll_agents()
            last = now
        # The worker owns the simulator: it closes it, never another thread mid-rollout.
        if self.sim is not None:
            self.sim.close()
            self.sim = None

    def _run(self, command: Any, queued: bool = True) -> None:
        """Run one command; its failure is shown in the tab, never raised out of the worker.

        A closed tab's commands are dropped: whatever they drew would go to a connection
        that no longer exists (viser warns once, then keeps such writes in a buffer nobody
        drains).
        """
        try:
            if self.closed.is_set():
                return
            if self.sim is None and isinstance(command, NEEDS_ENV):
                raise ValueError(NO_ENV)
            self._handler_table[type(command)](command)
        except (GoalError, CheckpointError, ValueError) as e:
            self._refuse(
                f"**Refused:** {escape(self.agents.public(str(e)))}", isinstance(command, COMPARE_COMMANDS)
            )
        except Exception as e:  # keep the tab alive whatever one command does
            if not self.closed.is_set():
                log.exception("command %s failed", type(command).__name__)
                text = f"**Error:** {type(e).__name__}: {escape(self.agents.public(str(e)))}"
                self._refuse(text, isinstance(command, COMPARE_COMMANDS))
        finally:
            if queued:
                self.commands.task_done()

    def _handlers(self) -> dict[type, Any]:
        return {
            cmd.LoadEnv: self._load_env,
            cmd.LoadAgent: lambda c: self._load_agent(c.name),
            cmd.SetGoal: lambda c: self._set_goal(c.goal),
            cmd.ClickGoal: self._click_goal,
            cmd.SetHeight: self._set_height,
            cmd.SetGoalPart: self._set_goal_part,
            cmd.RandomGoal: lambda c: self._random_goal(),
            cmd.Reset: lambda c: self._reset(c.seed),
            cmd.Play: lambda c: self._play(),
            cmd.Pause: lambda c: self.playback.pause(),
            cmd.Step: lambda c: self._step(),
            cmd.Seek: lambda c: self._seek(c.frame),
            cmd.SetSpeed: lambda c: setattr(self.playback, "speed", c.speed),
            cmd.RefreshAgents: lambda c: self._refresh_agents(),
            cmd.SetAgentB: lambda c: self._set_agent_b(c.name),
            cmd.ShowValueMap: self._show_value_map,
            cmd.Export: lambda c: self._export(),
            cmd.Watch: lambda c: self._watch(c.run),
            cmd.Tick: self._tick,
            cmd.SuccessMap: lambda c: self._success_map(),
            cmd.EvaluationDone: self._evaluation_done,
            cmd.EvaluationFailed: self._evaluation_failed,
            cmd.Say: lambda c: self._refuse(c.text, c.compare),
            cmd.Evaluate: lambda c: self._evaluate(c.episodes),
        }

    def wait_idle(self, timeout: float = 30.0) -> None:
        """Block until every queued command has run (tests and scripts use this)."""
        deadline = time.monotonic() + timeout
        while self.commands.unfinished_tasks and time.monotonic() < deadline:
            time.sleep(0.01)
        if self.commands.unfinished_tasks:
            raise TimeoutError("session commands did not finish in time")

    def _load_env(self, c: cmd.LoadEnv) -> None:
        self._stop_evaluation("the env changed")
        if self.sim is not None:
            self.sim.close()
            self.sim = None  # nothing below may step the closed env
        try:
            chosen = self._switch_env(c)
        except Exception:
            # Half of two envs (the new simulator with the old placement, say) is no state to
            # act on: none is left, and the message line keeps this failure's own reason.
            self._quietly(lambda: self._drop_env(c.env))
            raise
        if chosen is not None:  # outside the try: a refused agent leaves the env, as any refusal does
            self._load_agent(chosen)

    def _switch_env(self, c: cmd.LoadEnv) -> str | None:
        """Build the env's scene, simulator and widgets; the agent to load then (None: the tab closed)."""
        scene = self.scenes.get(c.env)
        self._set_agent_b("(none)")  # B was of the old env; the rollout goes with the reset below
        if self.mj_scene is not None:
            self.mj_scene.remove()
            self.mj_scene = None
        self.mj_scene = MujocoScene(self.client.scene, scene.bodies, scene.look, stop=self.closed)
        if self.closed.is_set():  # the tab closed mid-build: the rest would go nowhere
            return None
        self.mj_scene.follow_camera(
            np.asarray(self.client.camera.position), np.asarray(self.client.camera.look_at)
        )
        self.sim = Simulator(c.env, scene.body_ids)
        # The old env's agent goes first, so the start state is set with no agent and the
        # value map (when shown) is drawn once, for the new agent, not once per step here.
        self.policy, self.agent_name = None, None
        if NO_ENV_OPTION in self.ui.env_dd.options:
            self.ui.env_dd.options = list(ENVS)
        self.ui.env_dd.value = c.env  # the server's own assignment: not a user event
        parts = self.sim.coarse.parts
        self.ui.part_dd.options = [part_label(p.name) for p in parts]
        self.ui.part_dd.visible = len(parts) > 1
        self._place(self.sim.coarse.lead.name)
        names = self._refresh_agents()  # the new env's agents, none loaded yet
        chosen = c.agent if c.agent in names else (self.agents.default_agent(c.env) or "(none)")
        self._reset(self.start_seed, force=True)
        return chosen

    def _drop_env(self, env: str) -> None:
        if self.sim is not None:
            self.sim.close()
            self.sim = None
        self.placement = None
        self._set_agent_b("(none)")  # (a switch can fail before it got to B)
        self.ui.env_dd.options = [NO_ENV_OPTION, *ENVS]
        self.ui.env_dd.value = NO_ENV_OPTION
        self.markers.hide_goal()
        self.region.clear()
        self._show_no_agent(f"none loaded (the env {escape(env)} did not load: see the message line).")

    @staticmethod
    def _quietly(clear: Any) -> None:
        """Clear the view after a failure without masking it: the first error says what went wrong."""
        try:
            clear()
        except Exception:
            log.exception("clearing the view after a failure failed too")

    def _show_card(self, card: AgentCard | None) -> None:
        self.ui.card_md.content = "" if card is None else card.markdown
        self.ui.card_curve.visible = card is not None and len(card.episodes) > 0
        if card is not None and len(card.episodes):
            self.ui.card_curve.data = (card.episodes, card.success, card.low, card.high)

    def _poll_agents(self) -> None:
        """The timed refresh only logs a failure, once until it works again: shown every few
        seconds on the message line, it would hide every refusal."""
        try:
            if not self.closed.is_set():
                self._refresh_agents(keep_picks=True)
            self.agents_failing = False
        except Exception:
            if not self.agents_failing:
                log.warning("looking for new or deleted agents failed", exc_info=True)
            self.agents_failing = True

    def _refresh_agents(self, keep_picks: bool = False) -> list[str]:
        """Both Agent menus show the disk and what plays, after every load and every few
        seconds (runs come from the CLI and other labs too, not only from this tab's jobs).
        A playing agent stays listed while it plays (its weights are in memory, its files may
        be gone); with no agent A, "(none)" comes first and is shown, so picking any agent is
        a change the browser reports, and a menu never names an agent that is not loaded.
        With no env, no agent can act: both menus hold "(none)" alone. Returns the env's agents.

        `keep_picks` (the timed look): a menu showing a pick while a load of its kind is
        still queued keeps it, if it is still listed; set back to what plays, it would show the old
        name until the load ran, and every load sets its menu once it is done or refused. With
        no load queued the menu shows what plays: a refused load whose own refresh failed
        (the disk unreadable) is set right by the next look that works."""
        names = [] if self.sim is None else self.agents.names(self.sim.env_name)
        with self._loads_lock:
            pending = {kind for kind, n in self._loads_queued.items() if n > 0} if keep_picks else set()

        def menu(dd: Any, loaded: str | None, head: list[str], load: type) -> None:
            options = [*head, *names, *([loaded] if loaded is not None and loaded not in names else [])]
            shown = dd.value
            if tuple(options) != tuple(dd.options):
                dd.options = options  # (viser shows the first option if the value is not one)
            want = shown if load in pending and shown in options else loaded or "(none)"
            if dd.value != want:
                dd.value = want

        menu(self.ui.agent_dd, self.agent_name, [] if self.agent_name else ["(none)"], cmd.LoadAgent)
        menu(self.ui_b.agent_b_dd, self.name_b, ["(none)"], cmd.SetAgentB)
        return names

    def _load_agent(self, name: str) -> None:
        if name == self.agent_name and self.policy is not None:
            return
        if name == "(none)":
            self._show_no_agent("no trained agent for this env; train one in Jobs.")
            return
        # Everything the new agent needs is read before anything changes; a refusal leaves
        # no agent shown, never the old agent's card, Protoge or rollout under the new name.
        try:
            path = self.agents.path(name)
            policy = load_policy(path)
            assert self.sim is not None  # (LoadAgent needs an env; a switch loads after its own)
            if policy.env != self.sim.env_name:
                raise ValueError(f"agent {name} was trained on {policy.env}")
            card = agent_card(name, path, policy.meta)
        except Exception:
            self._quietly(
                lambda: self._show_no_agent(
                    f"none loaded ({escape(name)} was refused: see the message line)."
                )
            )
            raise
        self.policy, self.agent_name = policy, name
        self._refresh_agents()
        space = policy.space
        label = space.label() + ("" if space.name != coarse_space_name(space.env) else " (native)")
        self.ui.space_md.content = (
            f"Goal space: **{escape(label)}**, relabel {escape(str(policy.meta.get('relabel', '?')))}"
        )
        self._show_card(card)
        self._show_agent()

    def _show_no_agent(self, why: str) -> None:
        self.policy, self.agent_name = None, None
        self._refresh_agents()
        self.ui.space_md.content = f"Goal space: {why}"
        self._show_card(None)
        self._show_agent()

    def _show_agent(self) -> None:
        """The rollout, its verdict, the Protoge and the value map shown were the last agent's
        (as were a message about them and a running A-against-B evaluation)."""
        self._stop_evaluation("agent A changed")
        self.show_message(GOAL_HINT)
        if self.compare is not None:
            self.compare.rename_a(self.agent_name or "(none)")
        self._forget_rollout()
        self._refresh_value_map()  # (with no env: only cleared)
        if self.sim is not None:
            self.ui.result.content = f"Result: no rollout yet (start seed {self.start_seed})"
            self._show_goal()

    def _reset(self, seed: int | None, force: bool = False) -> None:
        """New start state. `None` draws a seed and shows it in the seed box."""
        assert self.sim is not None
        if seed is None:
            seed, force = int(self.rng.integers(0, 1_000_000)), True
            self.ui.seed_num.value = seed
        elif seed == self.sim.seed and not force:
            return
        self.sim.reset(seed)
        self.start_seed = seed
        self._sync_height()  # the env drew a new goal
        self._forget_rollout()
        self.show_message(GOAL_HINT)  # a refusal or an export of the last start state is no news
        self.ui.result.content = f"Result: no rollout yet (start seed {seed})"
        self._show_goal()
        self._refresh_value_map()

    def _set_goal(self, goal: np.ndarray, on_plane: bool = False) -> None:
        """`on_plane`: the goal lies on the click plane (a click, a slider move), so the slider
        is not written back; a stale value sent back mid-drag would make the slider jump."""
        assert self.sim is not None and self.placement is not None
        g = np.asarray(goal, dtype=np.float64).reshape(-1)
        if g.shape == (3,) and self.sim.coarse.dim > 3:  # a point for the part placed; keep the rest
            g = self.placement.place(self.sim.goal, g)
        self.sim.set_goal(g)
        if on_plane:
            self._goal_changed()
        else:
            self._goal_moved()

    def _place(self, part: str) -> None:
        """Clicks and Set goal now place `part`; the outline and the Height slider follow it."""
        assert self.sim is not None
        self.placement = placed = Placement.of(self.sim.coarse, self.sim.low, self.sim.high, part)
        self.ui.part_dd.value = placed.label
        self.ui.height.visible = placed.in_air
        # the object's start square belongs with its target only
        self.region.show(placed.low, placed.high, self.sim.start_region if self._placing_lead() else None)
        self.ui.height.max = max(placed.height_range[1], 0.01)
        self._sync_height()
        self.ui.goal_vec.value = tuple(float(v) for v in placed.point(self.sim.goal))
        self._refresh_value_map()

    def _sync_height(self) -> None:
        """The slider starts at the placed target's height (within its part's range), so a
        click keeps the height and no height carries over from another env, part or goal."""
        assert self.sim is not None and self.placement is not None
        placed = self.placement
        self.click_height = placed.height_of(self.sim.goal) if placed.in_air else 0.0
        self.ui.height.value = round(self.click_height, 2)
        self.region.show_height(self.click_height)

    def _set_goal_part(self, c: cmd.SetGoalPart) -> None:
        self._place(c.part)
        where = "on the plane the Height slider sets" if self.placement.in_air else "on the table"
        self.show_message(f"Clicks and Set goal now place the {self.placement.label}, {where}.")

    def _click_goal(self, c: cmd.ClickGoal) -> None:
        assert self.placement is not None
        self._set_goal(self.placement.click_point(c.origin, c.direction, self.click_height), on_plane=True)

    def _set_height(self, c: cmd.SetHeight) -> None:
        """A part placed in the air: the plane the next click lands on, and that target lifted to it."""
        assert self.sim is not None and self.placement is not None
        if not self.placement.in_air:
            return
        self.click_height = self.placement.check_height(c.height)
        self.region.show_height(c.height)
        lifted = self.placement.point(self.sim.goal)
        lifted[2] = self.placement.plane_z(c.height)
        self._set_goal(lifted, on_plane=True)
        self._refresh_value_map()  # after the goal: the map is drawn at the new height

    def _random_goal(self) -> None:
        assert self.sim is not None
        self.sim.random_goal(self.rng)
        self._goal_moved()

    def _goal_moved(self) -> None:
        """A typed or drawn goal in the air sets the Height slider and the click plane, so the
        next click keeps that height rather than dropping the goal to the old plane."""
        before = self.click_height
        self._sync_height()
        if self.click_height != before and self.sim.coarse.dim == 3:  # (dim > 3: _goal_changed does)
            self._refresh_value_map()  # the map lies on the plane, which moved with the goal
        self._goal_changed()

    def _goal_changed(self) -> None:
        if self.sim is not None and self.sim.coarse.dim > 3:
            self._refresh_value_map()  # its goals keep the goal's other part (PushAndReach)
        self._forget_rollout()
        self.show_message(GOAL_HINT)  # a refusal before this goal is no longer news
        self.ui.result.content = "Result: goal changed; press Play"
        self._show_goal()

    def _forget_rollout(self) -> None:
        """No rollout is shown: no path, no achieved dot, and the bodies at the start state
        (a rollout's last frame beside a new goal would read as where this goal starts)."""
        self.rollout = None
        self.rollout_b = None
        for markers in (self.markers, *([self.compare.markers] if self.compare is not None else [])):
            markers.show_path(None)
            markers.show_achieved(None)
        self.playback.clear()
        self.ui.scrub.value = 0
        if self.sim is not None and self.mj_scene is not None:
            self._set_poses(self.sim.start_poses())

    def _show_goal(self) -> None:
        assert self.sim is not None
        goal = self.sim.goal
        self.ui.goal_vec.value = tuple(float(v) for v in self.placement.point(goal))
        space = self.policy.space if self.policy else self.sim.coarse
        fine = space.protoge(goal)
        self.markers.show_goal(space, self.sim.coarse, goal, fine)
        if self.compare is not None and self.policy_b is not None:
            b = self.policy_b.space
            self.compare.markers.show_goal(b, self.sim.coarse, goal, b.protoge(goal))
        text = "goal " + np.array2string(goal, precision=3)
        if self.policy is not None and space.name != coarse_space_name(space.env):
            shown = fine[:GOAL_DIMS_SHOWN]
            text += f" → Protoge ({space.label()}) " + np.array2string(shown, precision=3)
            if fine.shape[0] > len(shown):
                text += f" … ({fine.shape[0]} dims; the scene draws the rest)"
        self.ui.goal_md.content = text

    def _play(self) -> None:
        if self.policy is None:
            raise ValueError("no trained agent for this env: pick one or train one in Jobs")
        assert self.sim is not None
        if self.rollout is None:
            self.rollout = self.sim.rollout(self.policy)
            self.markers.show_path(self.rollout.object_path)
            if self.compare is not None and self.policy_b is not None:
                self.rollout_b = self.sim.rollout(self.policy_b)  # same seed, same goal
                self.compare.markers.show_path(self.rollout_b.object_path)
            self.playback.load(len(self.rollout.success))
            self._show_frame(0)
        self.playback.play()

    def _step(self) -> None:
        if self.rollout is None:
            raise ValueError("no rollout to step through yet: press Play (Pause, then Step, walks it)")
        self._show_frame(self.playback.step())

    def _seek(self, frame: int) -> None:
        if self.rollout is not None and frame != self.playback.frame:
            self.playback.pause()
            self._show_frame(self.playback.seek(frame))

    def _set_poses(self, poses: np.ndarray, poses_b: np.ndarray | None = None) -> None:
        with self.client.atomic():
            if self.mj_scene is not None:
                self.mj_scene.set_poses(poses)
            if self.compare is not None:
                self.compare.bodies.set_poses(poses if poses_b is None else poses_b)

    def _show_frame(self, k: int) -> None:
        r, rb = self.rollout, self.rollout_b
        if r is None:
            return
        self._set_poses(r.poses[k], None if rb is None else rb.poses[k])
        self.markers.show_achieved(r.object_path[k])
        self.ui.scrub.value = k
        last = len(r.success) - 1
        text = f"Step {k}/{last}: goal {'reached' if r.success[k] else 'not reached'}"
        if k == last:
            text = f"**Final: {'success' if r.final_success else 'failure'}** (step {last}, seed {r.seed})"
        if rb is not None and self.compare is not None:
            self.compare.markers.show_achieved(rb.object_path[k])
            text = verdicts(r, rb, k)
        self.ui.result.content = text

    def _tick(self, c: cmd.Tick) -> None:
        """Between commands: move playback on, and the headlight to the latest view."""
        if self.playback.advance(c.dt):
            self._show_frame(self.playback.frame)
        with self._camera_lock:
            view, self._camera = self._camera, None
        if view is not None and self.mj_scene is not None:
            self.mj_scene.follow_camera(*view)

    def _watch(self, run: str | None) -> None:
        """Follow a job: when its checkpoint changed, load it as agent A and replay the goal."""
        if run is None:
            self._stop_watching("Stopped watching.")
            return
        if run != self.watching:
            self.watching, self.watched_stamp = run, None
        name = f"runs/{run}"
        try:
            path = self.agents.path(name)
            stamp = policy_stamp(path)
        except (CheckpointError, OSError, ValueError):
            if not (self.agents.runs_dir / run).is_dir():
                self._stop_watching(f"Stopped watching **{escape(run)}**: its run directory is gone.")
            elif self.watched_stamp != WAITING:  # said once: a refusal meanwhile stays in view
                self.watched_stamp = WAITING
                self.show_message(
                    f"Watching **{escape(run)}**: no checkpoint yet "
                    "(one comes with each evaluation, and with a cancel)"
                )
            return
        if stamp == self.watched_stamp:
            return
        policy = load_policy(path)
        self.watched_stamp = stamp
        if self.sim is None or policy.env != self.sim.env_name:
            self._load_env(cmd.LoadEnv(policy.env, None))
        self.agent_name = None  # a new checkpoint under the same name: load it again
        self._load_agent(name)
        episodes = policy.meta.get("episodes")
        self.jobs_panel.mark(run, episodes if isinstance(episodes, int | float) else None)
        self.show_message(
            f"Watching **{escape(run)}**: checkpoint at {escape(str(episodes))} episodes, replaying the goal"
        )
        self._play()

    def _stop_watching(self, text: str) -> None:
        self.watching, self.watched_stamp = None, None
        self.jobs_panel.mark(None)
        self.show_message(text)

    def _export(self) -> None:
        """The played rollout (and B's, when comparing) as files the browser downloads."""
        assert self.sim is not None
        if self.rollout is None or self.policy is None:
            raise ValueError("play a rollout first, then export it")
        a = Recorded(
            f"A: {self.agent_name}" if self.rollout_b else str(self.agent_name),
            self.rollout,
            self.policy.space,
        )
        b = None
        if self.rollout_b is not None and self.policy_b is not None:
            b = Recorded(f"B: {self.name_b}", self.rollout_b, self.policy_b.space)
        rec = record(self.scenes.get(self.sim.env_name), self.sim.coarse, a, b)
        stem = f"protoge-{self.sim.env_name}-seed{self.rollout.seed}" + ("-compare" if b else "")
        self.client.send_file_download(f"{stem}.html", rec.html.encode("utf-8"))
        self.client.send_file_download(f"{stem}.viser", rec.viser_bytes)
        self.show_message(f"Exported **{stem}.html** (plays in any browser, no server) and {stem}.viser")

    def _layer_height(self) -> float:
        """The maps' plane: where clicks place the lead part (the maps are of its goals)."""
        assert self.sim is not None and self.placement is not None
        if self._placing_lead():
            return self.placement.plane_z(self.click_height)
        return float(self.sim.region_low[2])

    def _placing_lead(self) -> bool:
        assert self.sim is not None and self.placement is not None
        return self.placement.part == self.sim.coarse.lead

    def _success_map(self) -> None:
        """Ground truth for the value map: where the agent really gets, from this start."""
        assert self.sim is not None
        if self.policy is None:
            raise ValueError("pick an agent first")
        self.ui.success_bar.visible, self.ui.success_bar.value = True, 0.0
        self.ui.value_md.content = self.layers.show_successes(
            self.policy,
            self.sim,
            self._layer_height(),
            self.start_seed,
            progress=self._success_progress,
        )
        self._set_poses(self.sim.start_poses())  # the rollouts moved the bodies' data, not the view

    def _success_progress(self, fraction: float) -> None:
        if self.closed.is_set():  # stop between rollouts: `close` waits for this worker
            raise TabClosed
        self.ui.success_bar.value = 100.0 * fraction

    def _show_value_map(self, c: cmd.ShowValueMap) -> None:
        self.value_shown = c.show
        self._refresh_value_map()

    def _refresh_value_map(self) -> None:
        """The start, agent or height changed: both maps were for the old one."""
        self.layers.clear()
        if not self.value_shown or self.sim is None:
            self.ui.value_md.content = VALUE_HELP  # no map shown: no legend of one
            return
        if self.policy is None or self.policy.critic is None:
            self.ui.value_md.content = "No value map: no agent, or its checkpoint holds no critic."
            return
        if not self._placing_lead():  # the map is of the object's targets; a click moves another part
            self.ui.value_md.content = (
                "The value map is of the object target: choose it in *Place* to see it."
            )
            return
        self.ui.value_md.content = self.layers.show_values(
            self.policy, self.sim, self._layer_height(), self.start_seed
        )

    def _set_agent_b(self, name: str) -> None:
        """Show agent B beside A (same env), or stop comparing with "(none)"."""
        self.ui_b.note_md.content = ""  # an earlier refusal is no longer news
        self._stop_evaluation("agent B changed")
        compared = self.compare is not None
        if compared:
            self.compare.remove()
        self.compare, self.policy_b, self.name_b, self.rollout_b = None, None, None, None
        if name == "(none)":
            self._stop_comparing(compared)
            return
        assert self.sim is not None  # (SetAgentB needs an env)
        try:
            policy = load_policy(self.agents.path(name))
            if policy.env != self.sim.env_name:
                raise ValueError(
                    f"agent {name} was trained on {policy.env}, the scene is {self.sim.env_name}"
                )
        except Exception:
            self._quietly(lambda: self._stop_comparing(compared))  # not half a comparison
            raise
        self.policy_b, self.name_b = policy, name
        self._refresh_agents()
        self.compare = CompareView(
            self.client.scene, self.scenes.get(self.sim.env_name), str(self.agent_name), name
        )
        self.client.camera.position = views.SIDE_BY_SIDE["position"]
        self.client.camera.look_at = views.SIDE_BY_SIDE["look_at"]
        self._forget_rollout()
        self.ui.result.content = "Result: comparing; press Play"
        self._show_goal()

    def _stop_comparing(self, compared: bool) -> None:
        self.ui_b.agent_b_dd.value = "(none)"
        if compared:  # the verdict line named B
            self._forget_rollout()
            self.ui.result.content = "Result: comparison stopped; press Play"
        self.client.camera.position, self.client.camera.look_at = (
            views.DEFAULT["position"],
            views.DEFAULT["look_at"],
        )

    def _stop_evaluation(self, why: str) -> None:
        if self.evaluation.cancel():
            self.ui_b.eval_md.content = f"Evaluation stopped: {why}."

    def _evaluate(self, episodes: int) -> None:
        """Score A and B on the same episodes without blocking the tab."""
        if self.policy is None or self.policy_b is None:
            raise ValueError("pick agent B (and agent A in Inspect) to evaluate both")
        self.ui_b.note_md.content = ""
        name_a, name_b = str(self.agent_name), str(self.name_b)
        seed = int(self.rng.integers(0, 1_000_000))
        self.evaluation.start(
            self.policy,
            self.policy_b,
            episodes,
            seed,
            done=lambda ticket, ra, rb: self.enqueue(
                cmd.EvaluationDone(ticket, name_a, name_b, ra, rb, seed)
            ),
            failed=lambda ticket, why: self.enqueue(cmd.EvaluationFailed(ticket, why)),
        )
        self.ui_b.eval_md.content = (
            f"Evaluating A and B on {episodes} episodes (seeds {seed}..{seed + episodes - 1})..."
        )

    def _evaluation_done(self, c: cmd.EvaluationDone) -> None:
        if not self.evaluation.finish(c.ticket):
            return  # stopped after it finished, before this arrived: its agents are no longer shown
        self.ui_b.eval_md.content = evaluation_table(c.name_a, c.name_b, c.result_a, c.result_b, c.seed)
        self.last_evaluation = (c.result_a, c.result_b)

    def _evaluation_failed(self, c: cmd.EvaluationFailed) -> None:
        if self.evaluation.finish(c.ticket):
            self.ui_b.eval_md.content = f"**Error:** {escape(self.agents.public(c.why))}"

    def close(self) -> None:
        self.closed.set()
        self.jobs_panel.close()
        if self.worker.is_alive():
            self.worker.join(timeout=30)  # it closes the simulator as it exits
        self.evaluation.join(timeout=30)
        if self.worker.is_alive():
            log.warning("tab %s: its worker is still busy 30 s after the tab closed", self.client.client_id)
