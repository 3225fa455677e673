"""The shared job list as one tab sees it: launch, progress, live curves, cancel.

Every tab reads the same change-driven index of the runs directory (`JobManager.list`),
so a tab costs nothing per run when nothing changed. Names, statuses and log tails
come from files anyone can write, so they are escaped before they reach markdown.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections.abc import Callable

import numpy as np
import viser
import viser.uplot as uplot

from agent import rundir
from agent.checkpoint import CheckpointError
from agent.config import PRESETS, RELABEL_STRATEGIES
from agent.goals import ENVS, default_goal, space_names
from app.agents import Agents
from app.jobs import MAX_EPISODES, TRANSFER_ENVS, JobInfo, JobManager, JobSpec
from app.markdown import code_block, escape
from app.train_process import train_config
from app.widgets import choice, on_user_update, whole_number

log = logging.getLogger("protoge.lab")
CURVE_COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd")
#: Learning curves: x is training episodes (uPlot reads x as a time axis unless told), y success.
CURVE_SCALES = {"x": uplot.Scale(time=False), "y": uplot.Scale(auto=False, range=(0.0, 1.0))}


def short_name(name: str, width: int = 40) -> str:
    """A job's name for the curve legend: its start and its end (the seed and time stamp that
    tell two jobs of one config apart), not just the first `width` characters."""
    if len(name) <= width:
        return name
    tail = width // 2
    return f"{name[: width - tail - 1]}…{name[-tail:]}"


def goal_options(env: str) -> list[str]:
    """The goal spaces a job may ask for, with the paper's epsilon for `obj-<eps>`."""
    return [s.replace("obj-<eps>", "obj-0.03") for s in space_names(env)]


def time_left(job: JobInfo) -> str:
    """A running job's remaining time at its recent pace ("~12 min"), else "-": a user
    deciding whether to wait for a job, or cancel it, wants this more than a percentage."""
    left = rundir.Progress(job.progress).time_left(job.metrics, job.counts[1])
    return "~" + left if job.status == "running" and left != "-" else "-"


def mark_dot(xs: np.ndarray, curve: np.ndarray, episodes: float) -> np.ndarray:
    """The "checkpoint shown" series: one point at the checkpoint's episodes, on the curve. A
    checkpoint newer than the last metrics line (a cancel saves between evaluations) sits at
    the last tested level, 0 before any test."""
    dot = np.where(xs == episodes, curve, np.nan)
    if np.all(np.isnan(dot)):
        tested = curve[~np.isnan(curve)]
        dot = np.where(xs == episodes, tested[-1] if tested.size else 0.0, np.nan)
    return dot


class JobsPanel:
    def __init__(
        self,
        client: viser.ClientHandle,
        jobs: JobManager,
        agents: Agents,
        message: Callable[[str], None],
        on_new_agents: Callable[[], None],
        can_run_jobs: bool = True,
        on_watch: Callable[[str | None], None] = lambda run: None,
    ):
        self.client = client
        self.jobs = jobs
        self.agents = agents
        self._tab_message = message
        self.on_new_agents = on_new_agents
        self.can_run_jobs = can_run_jobs
        self.on_watch = on_watch
        self._marks_lock = threading.Lock()
        self._sources_lock = threading.Lock()
        self._mark: tuple[str, float] | None = None  # (job, episodes of the checkpoint shown)
        self._done: set[str] = set()
        self._last_key: object = None
        self._train_env = "push"  # the train job's env while the form shows a transfer
        self.closed = threading.Event()
        gui = client.gui
        with gui.add_folder("Jobs"):  # the Train tab's only content: open, not an empty-looking tab
            if not can_run_jobs:
                gui.add_markdown("This lab is read-only: jobs are started and stopped by its operator.")
            self.kind = gui.add_dropdown("Kind", options=["train", "transfer"], initial_value="train")
            self.env = gui.add_dropdown("Job env", options=list(ENVS), initial_value="push")
            self.goal = gui.add_dropdown("Goal space", options=goal_options("push"), initial_value="objgrip")
            self.relabel = gui.add_dropdown("Relabel", options=list(reversed(RELABEL_STRATEGIES)))
            self.preset = gui.add_dropdown("Preset", options=sorted(PRESETS, key=lambda p: p != "cpu"))
            # No min/max on number fields: the browser would clamp a 0 to 1 without a word, and
            # a launch must rather refuse what was typed (`spec` checks every value).
            self.episodes = gui.add_number("Episodes", initial_value=1000, step=1)
            self.seed = gui.add_number("Seed", initial_value=0, step=1)
            self.source = gui.add_dropdown("Transfer from", options=["(none)"], visible=False)
            self.launch = gui.add_button("Launch job", disabled=not can_run_jobs)
            self.note = gui.add_markdown("")  # what the last button here did, where it was pressed
            self.status = gui.add_markdown("No jobs yet.")
            self.bar = gui.add_progress_bar(0.0, visible=False)
            self.curve = gui.add_uplot(
                data=(np.zeros(1), np.zeros(1)),
                series=(uplot.Series(label="episodes"), uplot.Series(label="(no runs)", stroke="gray")),
                scales=CURVE_SCALES,
                title="Coarse test success",
                aspect=1.6,
                visible=False,
            )
            self.cancel_dd = gui.add_dropdown("Running job", options=["(none)"])
            self.cancel_btn = gui.add_button("Cancel job", disabled=not can_run_jobs)
            self.watch_btn = gui.add_button("Watch job learn (Inspect shows each new checkpoint)")
            self.unwatch_btn = gui.add_button("Stop watching")
        on_user_update(self.env, lambda _: self._env_changed())
        on_user_update(self.kind, lambda _: self._kind_changed())
        on_user_update(self.goal, lambda _: self._refresh_sources())
        self.launch.on_click(lambda _: self._launch())
        self.cancel_btn.on_click(lambda _: self._cancel())
        self.watch_btn.on_click(lambda _: self._watch())
        self.unwatch_btn.on_click(lambda _: self.on_watch(None))
        self.thread = threading.Thread(target=self._refresh_loop, daemon=True)
        self._refresh_lock = threading.Lock()  # the refresh thread and button callbacks both refresh

    def start(self) -> None:
        self.thread.start()

    def message(self, text: str) -> None:
        """Say it in this tab (the user pressed a button here) and in the Inspect tab's line."""
        self.note.content = text
        self._tab_message(text)

    def _env_changed(self) -> None:
        env = choice(self.env.value, "Job env", ENVS)
        self.goal.options = goal_options(env)
        self.goal.value = default_goal(env)
        self._refresh_sources()

    def _kind_changed(self) -> None:
        transfer = self.kind.value == "transfer"
        if transfer and self.env.value in ENVS:
            self._train_env = str(self.env.value)  # back to "train" returns to it
        self.source.visible = transfer
        self.env.options = list(TRANSFER_ENVS if transfer else ENVS)
        self.env.value = TRANSFER_ENVS[0] if transfer else self._train_env
        self._env_changed()

    def _refresh_sources(self) -> None:
        """Transfer sources: Push agents of the job's goal space, the only ones whose weights fit."""
        if self.kind.value != "transfer":
            return
        with self._sources_lock:  # the refresh thread and a goal change: the later goal's list wins
            fitting = [
                n
                for n, m in self.agents.list().items()
                if m.get("env") == "push" and m.get("goal_space") == self.goal.value
            ]
            options = fitting or ["(none)"]
            if tuple(options) != tuple(self.source.options):  # (an assignment is a message to the browser)
                self.source.options = options

    def spec(self) -> JobSpec:
        """The job the widgets describe; ValueError names the first bad value."""
        init = None
        if self.kind.value == "transfer":
            if self.source.value == "(none)":
                raise ValueError("choose a trained Push agent to transfer from")
            init = self.source.value
        spec = JobSpec(
            env=self.env.value,
            goal=self.goal.value,
            relabel=self.relabel.value,
            preset=self.preset.value,
            episodes=whole_number(self.episodes.value, "episodes", 1, MAX_EPISODES),
            seed=whole_number(self.seed.value, "seed", 0, 2**31 - 1),
            init=init,
        )
        # A run plays whole batches of n_envs episodes: ask for what it will really train, so
        # the job list never reads "8/1".
        batch = train_config(spec).n_envs
        whole = min(-(-spec.episodes // batch), MAX_EPISODES // batch) * batch
        return dataclasses.replace(spec, episodes=whole)

    def _launch(self) -> None:
        try:
            if not self.can_run_jobs:
                raise ValueError("this lab is read-only: only its operator starts jobs")
            spec = self.spec()
            name = self.jobs.launch(spec, owner=self.client.client_id)
            asked = whole_number(self.episodes.value, "episodes", 1, MAX_EPISODES)
            rounded = "" if spec.episodes == asked else f" (whole batches of its envs; {asked} asked)"
            # The count always: a field left showing text the number input refused ("abc")
            # still holds the last number it took, and that is what runs.
            self.message(f"Started job **{escape(name)}**: {spec.episodes} episodes{rounded}")
        except (ValueError, CheckpointError) as e:
            self.message(f"**Refused:** {escape(self.agents.public(str(e)))}")
        self.refresh()

    def _cancel(self) -> None:
        name = str(self.cancel_dd.value)
        if not self.can_run_jobs:
            self.message("**Refused:** this lab is read-only: only its operator stops jobs")
            return
        # A trainer gets up to CANCEL_GRACE_S to record its status: not on viser's callback thread.
        self.message(f"Cancelling {escape(name)}...")
        threading.Thread(target=self._cancel_job, args=(name,), name="cancel", daemon=True).start()

    def _cancel_job(self, name: str) -> None:
        try:
            self.jobs.cancel(name)
            self.message(f"Cancelled {escape(name)}")
        except (ValueError, OSError) as e:
            self.message(f"**Refused:** {escape(self.agents.public(str(e)))}")
        self.refresh()

    def _watch(self) -> None:
        name = str(self.cancel_dd.value)
        if name == "(none)" or name not in self.jobs.running():
            self.message("**Refused:** pick a running job to watch")
            return
        self.on_watch(name)

    def mark(self, job: str | None, episodes: float | None = None) -> None:
        """Mark on the curve the checkpoint the tab shows (the tab's worker calls this)."""
        with self._marks_lock:
            self._mark = None if job is None or episodes is None else (job, float(episodes))
        self._last_key = None  # redraw at the next refresh

    def refresh(self) -> None:
        with self._refresh_lock:
            self._refresh()

    def _refresh(self) -> None:
        jobs = self.jobs.list()
        key = [(j.name, j.status, j.error, j.progress.get("episodes"), len(j.metrics)) for j in jobs]
        if key == self._last_key:
            return
        self._last_key = key
        if not jobs:
            self.status.content = "No jobs yet."
            return
        rows = ["| job | status | episodes | test success | time left |", "|---|---|---|---|---|"]
        for j in jobs[-8:]:
            succ = f"{j.metrics[-1]['test_success']:.2f}" if j.metrics else "-"
            done, total = j.counts
            counts = escape(f"{done}/{'?' if total is None else total}")
            status = f"{j.status} ({j.error})" if j.status == "running" and j.error else j.status
            rows.append(f"| {escape(j.name)} | {escape(status)} | {counts} | {succ} | {time_left(j)} |")
        errors = [
            f"**{escape(j.name)} failed:**\n{code_block(self.agents.public(j.error))}"
            for j in jobs[-8:]
            if j.status == "failed" and j.error
        ]
        running = [j for j in jobs if j.status == "running"]
        shown = (running or jobs)[-1]  # what the bar follows: the newest running job, else the last
        rows.append(f"\nThe bar below: **{escape(shown.name)}** ({escape(shown.status)})")
        self.status.content = "\n".join(rows) + ("\n\n" + "\n\n".join(errors[-2:]) if errors else "")
        done = {j.name for j in jobs if j.status == "done"}
        if done - self._done:
            self.on_new_agents()
        self._done = done
        self.cancel_dd.options = [j.name for j in running] or ["(none)"]
        self.bar.visible = True
        self.bar.value = 100.0 * shown.fraction
        self._update_curve([j for j in jobs if j.metrics][-4:])

    def _update_curve(self, jobs: list) -> None:
        if not jobs:
            return
        with self._marks_lock:
            mark = self._mark
        xs = sorted({m["episodes"] for j in jobs for m in j.metrics} | ({mark[1]} if mark else set()))
        xs = np.array(xs, dtype=np.float64)
        ys = []
        for j in jobs:
            lookup = {m["episodes"]: m["test_success"] for m in j.metrics}
            ys.append(np.array([lookup.get(x, np.nan) for x in xs], dtype=np.float64))
        series = [uplot.Series(label="episodes")] + [
            uplot.Series(label=short_name(j.name), stroke=CURVE_COLORS[i % 4], width=2, spanGaps=True)
            for i, j in enumerate(jobs)
        ]
        if mark is not None and mark[0] in [j.name for j in jobs]:
            k = [j.name for j in jobs].index(mark[0])
            ys.append(mark_dot(xs, ys[k], mark[1]))
            series.append(
                uplot.Series(
                    label="checkpoint shown",
                    stroke="#000000",
                    width=0,
                    points=uplot.Series_Points(show=True, size=10, fill="#000000"),
                )
            )
        with self.client.atomic():  # series and data must change together
            self.curve.series = tuple(series)
            self.curve.data = (xs, *ys)
            self.curve.scales = CURVE_SCALES
            self.curve.visible = True

    def _refresh_loop(self) -> None:
        scanned = time.monotonic()
        while not self.closed.wait(1.0):
            try:
                self.refresh()
                if time.monotonic() - scanned >= self.agents.rescan_every_s:
                    scanned = time.monotonic()
                    self._refresh_sources()
            except Exception:
                if self.closed.is_set():
                    return
                log.exception("job refresh failed")

    def close(self) -> None:
        self.closed.set()
