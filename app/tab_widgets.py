"""The Inspect and Compare tabs' widgets, and the callbacks that turn a user's edit into a command.

Kept apart from `app.session` so the tab's worker reads as the state machine it is: the
widgets here are laid out once, and every callback runs on a viser thread, where it may
only check a value and hand a typed command to the worker (`app.session`'s threading
rule). A value the user typed is checked here, so a refusal names the widget at once.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import viser
import viser.uplot as uplot

from agent.goals import ENVS
from app import commands as cmd
from app.jobs_panel import CURVE_SCALES
from app.placing import HEIGHT_RANGE, part_label, part_name
from app.playback import SPEED_RANGE
from app.simulator import GOAL_STEP
from app.widgets import finite_number, on_user_update, whole_number

MAX_SEED = 2**31 - 1
GOAL_LIMIT = 100.0  # metres: anything beyond is a typing error, refused before the range check
MAX_EVAL_EPISODES = 1000
GOAL_HINT = "Click on the table to set a goal."
#: The Env menu's entry while no env is loaded, so that any env, the failed one too, is a new pick.
NO_ENV_OPTION = "(none)"
VALUE_HELP = (
    "For the current start state, the agent's value of each goal in the red range: "
    "V(s0, g) = Q(s0, pi(s0, protoge(g)), protoge(g)). Click the map to set a goal."
)

#: Called with a function that builds a command from widget values; it enqueues the command
#: or shows the ValueError/TypeError the function raised.
User = Callable[[Callable[[], cmd.Command]], None]
Enqueue = Callable[[cmd.Command], None]


# The band's edges: a faint line, no dots.
EDGE = {"stroke": "rgba(31,119,180,0.35)", "width": 1, "points": uplot.Series_Points(show=False)}


@dataclass(frozen=True)
class InspectWidgets:
    """The Inspect tab: agent, goal, rollout playback and the value maps."""

    env_dd: Any
    agent_dd: Any
    space_md: Any
    card_md: Any
    card_curve: Any
    goal_md: Any  # the goal and its Protoge, kept beside messages
    message: Any
    goal_vec: Any
    part_dd: Any  # PushAndReach's goal has two targets: this picks the one clicks and Set goal place
    height: Any
    set_goal_btn: Any
    random_btn: Any
    seed_num: Any
    reset_btn: Any
    play_btn: Any
    pause_btn: Any
    step_btn: Any
    scrub: Any
    speed: Any
    result: Any
    export_btn: Any
    value_cb: Any
    value_md: Any
    success_btn: Any
    success_bar: Any

    @classmethod
    def build(cls, gui: viser.GuiApi, user: User, enqueue: Enqueue) -> InspectWidgets:
        gui.configure_theme(control_width="large")
        w: dict[str, Any] = {}
        with gui.add_folder("Agent"):
            w["env_dd"] = gui.add_dropdown("Env", options=list(ENVS), initial_value="push")
            w["agent_dd"] = gui.add_dropdown("Agent", options=["(none)"])
            w["space_md"] = gui.add_markdown("Goal space: -")
            w["card_md"] = gui.add_markdown("")
            w["card_curve"] = gui.add_uplot(
                data=(np.zeros(1),) * 4,
                series=(
                    uplot.Series(label="episodes"),
                    uplot.Series(label="test success", stroke="#1f77b4", width=2),
                    uplot.Series(label="95 % low", **EDGE),
                    uplot.Series(label="95 % high", **EDGE),
                ),
                bands=(uplot.Band(series=(3, 2), fill="rgba(31,119,180,0.15)"),),
                scales=CURVE_SCALES,
                title="This agent's training curve (coarse test success, 95 % band)",
                aspect=2.0,
                visible=False,
            )
        with gui.add_folder("Goal"):
            w["goal_md"] = gui.add_markdown("goal: -")
            w["message"] = gui.add_markdown(GOAL_HINT)
            w["goal_vec"] = gui.add_vector3("Goal (x, y, z)", initial_value=(1.3, 0.75, 0.42), step=GOAL_STEP)
            w["part_dd"] = gui.add_dropdown("Place", options=[part_label("object")], visible=False)
            w["height"] = gui.add_slider(
                "Height",
                min=HEIGHT_RANGE[0],
                max=HEIGHT_RANGE[1],
                step=0.01,
                initial_value=0.0,
                visible=False,
            )
            w["set_goal_btn"] = gui.add_button("Set goal")
            w["random_btn"] = gui.add_button("Random goal")
            # No min/max: the browser would clamp out-of-range input silently; the command refuses it.
            w["seed_num"] = gui.add_number("Start seed", initial_value=0, step=1)
            w["reset_btn"] = gui.add_button("Reset start (new seed)")
        with gui.add_folder("Rollout"):
            w["play_btn"] = gui.add_button("Play")
            w["pause_btn"] = gui.add_button("Pause")
            w["step_btn"] = gui.add_button("Step")
            w["scrub"] = gui.add_slider("Step", min=0, max=50, step=1, initial_value=0)
            w["speed"] = gui.add_slider(
                "Speed", min=SPEED_RANGE[0], max=SPEED_RANGE[1], step=0.1, initial_value=1.0
            )
            w["result"] = gui.add_markdown("Result: no rollout yet")
            w["export_btn"] = gui.add_button("Export rollout (HTML + .viser)")
        with gui.add_folder("Value map", expand_by_default=False):
            w["value_cb"] = gui.add_checkbox("Show the critic's value map", initial_value=False)
            w["value_md"] = gui.add_markdown(VALUE_HELP)
            w["success_btn"] = gui.add_button("Success map: real rollouts to a 5x5 grid of goals")
            w["success_bar"] = gui.add_progress_bar(0.0, visible=False)
        tab = cls(**w)
        tab._wire(user, enqueue)
        return tab

    def _wire(self, user: User, enqueue: Enqueue) -> None:
        # "(none)" is the server's word for a failed switch; picked (while a switch is on its
        # way), it asks for nothing.
        on_user_update(
            self.env_dd, lambda v: None if v == NO_ENV_OPTION else user(lambda: cmd.LoadEnv(env_name(v)))
        )
        on_user_update(self.agent_dd, lambda v: user(lambda: cmd.LoadAgent(str(v))))
        on_user_update(
            self.seed_num, lambda v: user(lambda: cmd.Reset(whole_number(v, "Start seed", 0, MAX_SEED)))
        )
        on_user_update(
            self.height, lambda v: user(lambda: cmd.SetHeight(finite_number(v, "Height", *HEIGHT_RANGE)))
        )
        on_user_update(self.part_dd, lambda v: user(lambda: cmd.SetGoalPart(part_name(v))))
        on_user_update(self.scrub, lambda v: user(lambda: cmd.Seek(whole_number(v, "Step", 0, 50))))
        on_user_update(
            self.speed, lambda v: user(lambda: cmd.SetSpeed(finite_number(v, "Speed", *SPEED_RANGE)))
        )
        on_user_update(self.value_cb, lambda v: enqueue(cmd.ShowValueMap(bool(v))))
        self.set_goal_btn.on_click(lambda _: user(lambda: cmd.SetGoal(typed_goal(self.goal_vec.value))))
        self.random_btn.on_click(lambda _: enqueue(cmd.RandomGoal()))
        self.reset_btn.on_click(lambda _: enqueue(cmd.Reset(None)))
        self.play_btn.on_click(lambda _: enqueue(cmd.Play()))
        self.pause_btn.on_click(lambda _: enqueue(cmd.Pause()))
        self.step_btn.on_click(lambda _: enqueue(cmd.Step()))
        self.export_btn.on_click(lambda _: enqueue(cmd.Export()))
        self.success_btn.on_click(lambda _: enqueue(cmd.SuccessMap()))


@dataclass(frozen=True)
class CompareWidgets:
    """The Compare tab: agent B, and an evaluation of A and B on the same episodes."""

    agent_b_dd: Any
    eval_n: Any
    eval_btn: Any
    note_md: Any  # why the tab's last request was refused; the evaluation's own lines stay below
    eval_bar: Any
    eval_md: Any

    @classmethod
    def build(cls, gui: viser.GuiApi, user: User) -> CompareWidgets:
        gui.add_markdown(
            "Pick a second agent of the same env: it plays from the same start to the same goal "
            "in a copy of the scene beside the first (A: the Inspect tab's agent, B: this one)."
        )
        tab = cls(
            agent_b_dd=gui.add_dropdown("Agent B", options=["(none)"]),
            eval_n=gui.add_number("Episodes", initial_value=50, step=1),  # checked on Evaluate
            eval_btn=gui.add_button("Evaluate A and B"),
            note_md=gui.add_markdown(""),
            eval_bar=gui.add_progress_bar(0.0, visible=False),
            eval_md=gui.add_markdown(
                "Evaluate plays both agents on the same episodes, drawn as the env draws them."
            ),
        )
        on_user_update(tab.agent_b_dd, lambda v: user(lambda: cmd.SetAgentB(str(v))))
        tab.eval_btn.on_click(
            lambda _: user(
                lambda: cmd.Evaluate(whole_number(tab.eval_n.value, "Episodes", 1, MAX_EVAL_EPISODES))
            )
        )
        return tab


def typed_goal(value: Any) -> np.ndarray:
    """The Goal box's three numbers, each finite and within `GOAL_LIMIT`."""
    if not isinstance(value, tuple | list) or len(value) != 3:
        raise ValueError(f"Goal must be three numbers, got {value!r}")
    return np.array([finite_number(v, "Goal", -GOAL_LIMIT, GOAL_LIMIT) for v in value])


def env_name(value: Any) -> str:
    if value not in ENVS:
        raise ValueError(f"unknown env {value!r}; valid envs: {', '.join(ENVS)}")
    return str(value)
