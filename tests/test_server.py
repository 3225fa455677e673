"""The lab's handlers without a browser: goals, rollouts, jobs, several sessions."""

import json
import os
import re
import shutil
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from agent.checkpoint import CheckpointError
from agent.goals import ENVS
from agent.stats import wilson_interval
from app import commands as cmd
from app.agent_card import agent_card
from app.agents import Agents, safe_child
from app.belief_layers import MISSED, REACHED
from app.jobs import JobSpec
from app.markdown import escape
from app.server import Lab
from app.session import Session
from app.tab_widgets import GOAL_HINT
from app.train_process import train_command, train_config
from tests.conftest import TINY_ARGS, HeadlessClient, free_port, wait_for

TINY = TINY_ARGS


@pytest.fixture
def lab(tmp_path, tiny_checkpoints):
    lab = Lab(port=free_port(), runs_dir=tmp_path / "runs", checkpoints_dir=tiny_checkpoints)
    yield lab
    lab.stop()


def session(lab) -> Session:
    s = lab.new_session(HeadlessClient(lab.server))
    s.wait_idle()
    return s


def test_session_starts_on_the_default_agent(lab):
    s = session(lab)
    try:
        assert s.sim.env_name == "push" and s.agent_name == "push-objgrip-futureactual"
        assert s.policy.env == "push" and s.policy.space.name == "objgrip"
        assert "OBJGRIP" in s.ui.space_md.content
        assert len(s.mj_scene.frames) == len(lab.scenes.get("push").bodies)
        assert s.mj_scene.headlight is not None  # Fetch keeps MuJoCo's headlight on
        s.client.camera.move((1.3, 2.0, 0.5), (1.3, 0.75, 0.5))  # the user orbits to the side
        # The worker applies the latest view on its next tick.
        assert wait_for(lambda: np.allclose(s.mj_scene.headlight.position, (0.0, 5.0, 0.0), atol=1e-9), 5)
        assert s.help_md.content == lab.help_text and "Protoge" in lab.help_text
    finally:
        s.close()


def test_set_goal_roll_out_and_refuse_bad_goals(lab):
    s = session(lab)
    try:
        s.enqueue(cmd.SetGoal(np.array([1.3, 0.75, s.sim.low[2]])))
        s.wait_idle()
        np.testing.assert_allclose(s.sim.goal, [1.3, 0.75, s.sim.low[2]])
        np.testing.assert_allclose(s.markers.goal.position, s.sim.goal)
        np.testing.assert_allclose(s.markers.ghost.position, s.sim.goal + [0, 0, 0.05])
        s.enqueue(cmd.SetGoal(np.array([3.0, 0.75, s.sim.low[2]])))  # off the table
        s.wait_idle()
        assert "Refused" in s.ui.message.content and "outside" in s.ui.message.content
        np.testing.assert_allclose(s.sim.goal, [1.3, 0.75, s.sim.low[2]])  # the old goal stays
        # Push's z is the table's 0.4249: the widget's two decimals (0.42) mean it, 0.44 does not.
        s.enqueue(cmd.SetGoal(np.array([1.35, 0.75, round(s.sim.low[2], 2)])))
        s.wait_idle()
        assert s.sim.goal[2] == s.sim.low[2] and s.sim.goal[0] == 1.35, s.ui.message.content
        s.enqueue(cmd.SetGoal(np.array([1.3, 0.75, 0.44])))
        s.wait_idle()
        assert "Refused" in s.ui.message.content and "goal z=0.440 is outside" in s.ui.message.content
        s.enqueue(cmd.SetGoal(np.array([1.3, 0.75, s.sim.low[2]])))
        s.wait_idle()
        s.enqueue(cmd.SetSpeed(4.0))
        s.enqueue(cmd.Play())
        s.wait_idle()
        assert s.rollout is not None and s.rollout.poses.shape[0] == 51
        assert wait_for(lambda: "Final:" in s.ui.result.content, timeout=30)
        final = "success" if s.rollout.final_success else "failure"
        assert final in s.ui.result.content
        s.enqueue(cmd.Reset(42))
        s.wait_idle()
        assert s.sim.seed == 42 and s.rollout is None
    finally:
        s.close()


def test_scene_click_sets_a_goal_on_the_table(lab):
    s = session(lab)
    try:
        from types import SimpleNamespace

        z = s.sim.low[2]
        event = SimpleNamespace(ray_origin=(1.3, 0.75, 2.0), ray_direction=(0.0, 0.0, -1.0))
        s._on_scene_click(event)
        s.wait_idle()
        np.testing.assert_allclose(s.sim.goal, [1.3, 0.75, z])
        s._on_scene_click(SimpleNamespace(ray_origin=(1.3, 0.75, 2.0), ray_direction=(0.0, 0.0, 1.0)))
        s.wait_idle()
        assert "Refused" in s.ui.message.content and "sky" in s.ui.message.content
        s.enqueue(cmd.SetGoal(np.array([1.3, 0.75, z])))
        # Just above the horizon the ray meets the table's plane kilometres away: the sky, too.
        s._on_scene_click(SimpleNamespace(ray_origin=(0.0, 0.75, 2.0), ray_direction=(1.0, 0.0, -0.001)))
        s.wait_idle()
        assert "sky" in s.ui.message.content and s.sim.goal[0] == 1.3
        s.enqueue(cmd.Step())  # no rollout yet: say what to do
        s.wait_idle()
        assert "no rollout to step through yet: press Play" in s.ui.message.content
    finally:
        s.close()


def test_two_sessions_do_not_share_goals(lab):
    a, b = session(lab), session(lab)
    try:
        a.enqueue(cmd.SetGoal(np.array([1.25, 0.7, a.sim.low[2]])))
        b.enqueue(cmd.SetGoal(np.array([1.45, 0.85, b.sim.low[2]])))
        a.wait_idle()
        b.wait_idle()
        assert a.sim is not b.sim
        np.testing.assert_allclose(a.sim.goal[:2], [1.25, 0.7])
        np.testing.assert_allclose(b.sim.goal[:2], [1.45, 0.85])
    finally:
        a.close()
        b.close()
    assert wait_for(lambda: not a.worker.is_alive(), 5)  # nothing leaks


def test_switching_env_to_pushandreach_shows_both_targets(lab):
    s = session(lab)
    try:
        s.enqueue(cmd.LoadEnv("pushandreach"))
        s.wait_idle()
        assert s.sim.coarse.dim == 6 and s.agent_name == "pushandreach-all-futureactual"
        assert s.policy.env == "pushandreach" and s.policy.space.name == "all"
        # Both targets of the 6-D goal: the box's (red ball) and the gripper's (second ball).
        assert s.markers.goal.visible and s.markers.goal2.visible and s.markers.readout.visible
        np.testing.assert_allclose(s.markers.goal.position, s.sim.goal[:3])
        np.testing.assert_allclose(s.markers.goal2.position, s.sim.goal[3:])
    finally:
        s.close()


def test_jobs_run_list_and_cancel(lab):
    name = lab.jobs.launch(JobSpec(env="reach", goal="grip", episodes=4, extra_args=TINY))
    assert wait_for(lambda: lab.jobs.list()[0].status == "done", timeout=120), lab.jobs.list()[0]
    job = lab.jobs.list()[0]
    assert job.name == name and job.metrics and job.fraction == 1.0
    assert f"runs/{name}" in lab.agents.names("reach")  # a finished job's agent is playable

    long = lab.jobs.launch(JobSpec(env="reach", goal="grip", episodes=5000, extra_args=TINY))
    assert wait_for(lambda: any(j.name == long and j.status == "running" for j in lab.jobs.list()), 30)
    lab.jobs.cancel(long)
    assert wait_for(lambda: {j.name: j.status for j in lab.jobs.list()}[long] == "cancelled", 30)


def test_job_parameters_are_validated(lab):
    with pytest.raises(ValueError, match="unknown env 'mars'"):
        lab.jobs.launch(JobSpec(env="mars"))
    with pytest.raises(ValueError, match=r"episodes must be an integer in \[1, "):
        lab.jobs.launch(JobSpec(episodes=10**9))
    with pytest.raises(ValueError, match="unknown goal space 'fancy' for env 'push'; valid: "):
        lab.jobs.launch(JobSpec(env="push", goal="fancy"))
    with pytest.raises(ValueError, match=r"^invalid name '\.\./\.\./etc'$"):
        lab.jobs.launch(JobSpec(env="pushandreach", init="../../etc"))
    with pytest.raises(
        ValueError, match="a transfer job continues a Push agent on pushandreach .* not on 'slide'"
    ):
        lab.jobs.launch(JobSpec(env="slide", goal="obj", init="push-objgrip-futureactual"))
    assert not lab.runs_dir.exists() or not any(lab.runs_dir.iterdir())  # nothing was started


def test_a_crashing_job_reports_its_error(lab):
    # The child refuses what only it checks (here a flag the lab itself never sends).
    bad_flag = (*TINY, "--batch-size", "0")
    name = lab.jobs.launch(JobSpec(env="reach", goal="grip", episodes=2, extra_args=bad_flag))
    assert wait_for(lambda: {j.name: j.status for j in lab.jobs.list()}[name] == "failed", 60)
    job = {j.name: j for j in lab.jobs.list()}[name]
    assert "batch_size must be >= 1, got 0" in job.error, job.error


def test_a_transfer_source_that_cannot_start_the_job_is_refused_before_it_starts(lab, tmp_path):
    wrong_space = r"push/objgrip \(goal_dim 6\), which cannot start pushandreach/all"
    with pytest.raises(CheckpointError, match=wrong_space):
        lab.jobs.launch(JobSpec(env="pushandreach", goal="all", episodes=2, init="push-objgrip-futureactual"))
    bad = tmp_path / "agents" / "bad"
    shutil.copytree(lab.agents.checkpoints_dir / "push-objgrip-futureactual", bad)
    (bad / "weights.safetensors").write_bytes(b"junk")
    lab.agents.checkpoints_dir = bad.parent
    with pytest.raises(CheckpointError, match="contents do not match the SHA-256 in meta.json"):
        lab.jobs.launch(JobSpec(env="pushandreach", goal="objgrip", episodes=2, init="bad"))
    assert not lab.runs_dir.exists() or not any(lab.runs_dir.iterdir())  # nothing was started


def test_safe_child_refuses_escapes(tmp_path):
    (tmp_path / "ok").mkdir()
    assert safe_child(tmp_path, "ok") == (tmp_path / "ok").resolve()
    for name in ("..", "../x", "/etc", "a/b", ""):
        with pytest.raises(ValueError, match=f"^invalid name {re.escape(repr(name))}$"):
            safe_child(tmp_path, name)
    (tmp_path / "link").symlink_to("/etc")
    with pytest.raises(ValueError, match="outside"):
        safe_child(tmp_path, "link")


def test_a_sweeps_runs_are_agents_one_level_down_and_no_further(tmp_path, tiny_checkpoints):
    source = tiny_checkpoints / "push-objgrip-futureactual"
    runs = tmp_path / "runs"
    shutil.copytree(
        source, runs / "fig3" / "push-objgrip-futureactual-s0" / "checkpoint"
    )  # protoge sweep's layout
    shutil.copytree(source, runs / "fig3" / "deeper" / "run" / "checkpoint")  # not a sweep's
    (runs / "fig3" / "push-objgrip-futureactual-s0.log").write_text("a sweep's log beside its run")
    (runs / "job").mkdir()
    (runs / "job" / "config.json").write_text("{}")  # a run with no checkpoint yet: not searched inside
    shutil.copytree(source, runs / "job" / "inner" / "checkpoint")
    outside = tmp_path / "elsewhere"
    shutil.copytree(source, outside / "run" / "checkpoint")
    (runs / "linked").symlink_to(outside)  # a link out of the runs dir is never followed
    agents = Agents(runs, tmp_path / "none")
    assert list(agents.list()) == ["runs/fig3/push-objgrip-futureactual-s0"]
    assert (
        agents.path("runs/fig3/push-objgrip-futureactual-s0")
        == (runs / "fig3" / "push-objgrip-futureactual-s0").resolve()
    )
    (runs / "alias").symlink_to(runs / "fig3")  # a link inside runs/: listed once, under its own name
    assert list(agents.list()) == ["runs/fig3/push-objgrip-futureactual-s0"]
    for name in (
        "runs/fig3/deeper/run",
        "runs/../x",
        "runs/fig3/../../x",
        "runs/linked/run",
        "runs/job/inner",
    ):
        with pytest.raises(ValueError):
            agents.path(name)


def test_a_listing_reads_only_the_metas_that_changed(tmp_path, tiny_checkpoints, monkeypatch):
    """Every tab lists agents twice per rescan: an unchanged meta is stat-ed, not parsed."""
    import app.agents as agents_module

    reads: list[Path] = []
    real = agents_module.read_meta
    monkeypatch.setattr(agents_module, "read_meta", lambda d: reads.append(Path(d)) or real(d))
    runs = tmp_path / "runs"
    for name in ("a", "b", "c"):
        shutil.copytree(tiny_checkpoints / "push-objgrip-futureactual", runs / name / "checkpoint")
    old = time.time() - 60
    for meta in runs.glob("*/checkpoint/meta.json"):
        os.utime(meta, (old, old))
    agents = Agents(runs, tmp_path / "none")
    assert list(agents.list()) == ["runs/a", "runs/b", "runs/c"] and len(reads) == 3
    assert list(agents.list()) == ["runs/a", "runs/b", "runs/c"] and len(reads) == 3  # none read again
    # A checkpoint written anew (by rename, as every writer here does) is read again; the rest not.
    b = runs / "b" / "checkpoint" / "meta.json"
    tmp = b.with_suffix(".tmp")
    tmp.write_text(json.dumps({**json.loads(b.read_text()), "episodes": 12345}))
    os.replace(tmp, b)
    assert agents.list()["runs/b"]["episodes"] == 12345 and len(reads) == 4
    # Edited in place within a file-time tick of the read (same size, inode and, on coarse
    # clocks, mtime): a meta this fresh is never cached, so the edit shows at the next look.
    text = b.read_text().replace("12345", "54321")
    b.write_text(text)
    assert agents.list()["runs/b"]["episodes"] == 54321
    b.write_text(text.replace("54321", "11111"))
    assert agents.list()["runs/b"]["episodes"] == 11111
    shutil.rmtree(runs / "c")
    assert list(agents.list()) == ["runs/a", "runs/b"]
    assert all("/c/" not in str(f) for f in agents._metas)  # a deleted agent leaves the cache


def test_an_entry_this_user_may_not_enter_hides_no_other_agent(tmp_path, tiny_checkpoints, monkeypatch):
    """A shared runs/ holds other users' private runs (mode 700): Python 3.11's pathlib raises
    EACCES for what lies inside them. (Root passes every permission check, so the refusal is
    the OS's answer, played here.)"""
    runs = tmp_path / "runs"
    shutil.copytree(tiny_checkpoints / "push-objgrip-futureactual", runs / "mine" / "checkpoint")
    private = [runs / "theirs", runs / "swap.old"]  # a plain directory and a swap's leftover name
    for d in private:
        d.mkdir()

    def refused(f):
        def call(path, *args, **kwargs):
            if any(Path(path) == d or d in Path(path).parents for d in private) and (
                f is real_listdir or Path(path) not in private
            ):
                raise PermissionError(13, "Permission denied", str(path))
            return f(path, *args, **kwargs)

        return call

    real_stat, real_listdir = os.stat, os.listdir
    monkeypatch.setattr(os, "stat", refused(real_stat))
    monkeypatch.setattr(os, "listdir", refused(real_listdir))
    with pytest.raises(PermissionError):
        (runs / "theirs" / "config.json").exists()  # what the listing meets
    assert list(Agents(runs, tmp_path / "none").list()) == ["runs/mine"]


def test_jobs_panel_launches_from_the_gui_and_lists_the_new_agent(lab):
    s = session(lab)
    try:
        panel = s.jobs_panel
        panel.env.value = "reach"
        panel._env_changed()
        assert panel.goal.value == "grip"
        panel.episodes.value = 10**9
        panel._launch()
        s.wait_idle()  # the refusal is said in line with the tab's commands
        assert "Refused" in s.ui.message.content and "episodes" in s.ui.message.content
        assert panel.note.content == s.ui.message.content  # said where the button was pressed, too
        panel.episodes.value = 2
        panel.preset.value = "cpu"
        spec = panel.spec()
        # A run plays whole batches of its envs: the GUI asks for the episodes it will train.
        assert spec.env == "reach" and spec.episodes == train_config(spec).n_envs and spec.init is None
        # Keep the job tiny: the GUI launches the same JobSpec the tests build.
        name = lab.jobs.launch(JobSpec(**{**spec.__dict__, "episodes": 2, "extra_args": TINY}))
        assert wait_for(lambda: {j.name: j.status for j in lab.jobs.list()}.get(name) == "done", 120)
        panel.refresh()
        assert name in panel.status.content and "done" in panel.status.content
        assert f"The bar below: **{escape(name)}** (done)" in panel.status.content
        assert panel.curve.visible
        legend = panel.curve.series[1]["label"]  # long names keep their seed and time stamp
        assert len(legend) <= 40 and legend.endswith(name[-20:])
        # The message says how many episodes run, whatever the field shows.
        launched = []
        real_launch = lab.jobs.launch
        lab.jobs.launch = lambda spec, owner=None: launched.append(spec) or "reach-job"
        try:
            panel.episodes.value = 3
            panel._launch()
        finally:
            lab.jobs.launch = real_launch
        s.wait_idle()
        n = train_config(launched[0]).n_envs
        assert launched[0].episodes == n  # whole batches
        assert f"Started job **reach-job**: {n} episodes (whole batches of its envs; 3 asked)" in (
            s.ui.message.content
        )
        panel.episodes.value = 0  # the field no longer clamps in the browser: the launch refuses
        panel._launch()
        s.wait_idle()  # the refusal is said in line with the tab's commands
        assert (
            "**Refused:** episodes must be in \\[1, " in s.ui.message.content
            and "got 0" in s.ui.message.content
        )
        panel.episodes.value = 3
        panel.kind.value = "transfer"
        panel._kind_changed()
        assert panel.env.value == "pushandreach" and panel.source.visible
        assert list(panel.env.options) == ["pushandreach"]  # the paper's transfer, nothing else offered
        assert panel.spec().init == "push-objgrip-futureactual"
        panel.goal.value = "all"  # no Push ALL agent here: nothing to offer, and a clear refusal
        panel._refresh_sources()
        assert list(panel.source.options) == ["(none)"]
        panel._launch()
        s.wait_idle()  # the refusal is said in line with the tab's commands
        assert "Refused" in s.ui.message.content and "choose a trained Push agent" in s.ui.message.content
        panel.kind.value = "train"
        panel._kind_changed()
        assert (  # back to the env the train form had (reach), not a default
            list(panel.env.options) == list(ENVS) and panel.env.value == "reach" and not panel.source.visible
        )
    finally:
        s.close()


def test_unwritable_runs_dir_gives_a_clear_error(tmp_path, tiny_checkpoints):
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("a file where the runs directory should be")
    lab = Lab(port=free_port(), runs_dir=blocker, checkpoints_dir=tiny_checkpoints)
    try:
        with pytest.raises(ValueError, match="cannot start a job in"):
            lab.jobs.launch(JobSpec(env="reach", goal="grip", episodes=2))
        assert lab.jobs.list() == []
    finally:
        lab.stop()


def test_cli_reports_os_errors_and_public_host_warning(tmp_path):
    import subprocess
    import sys

    from tests.conftest import REPO

    blocker = tmp_path / "file"
    blocker.write_text("x")
    r = subprocess.run(
        train_command("reach", "grip", "futureactual", 0, "cpu", 2, ["--out", str(blocker / "run")]),
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2 and any(ln.startswith("error: ") for ln in r.stderr.splitlines()), r.stderr
    assert "Traceback" not in r.stderr
    port = free_port()
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "app.cli",
            "lab",
            "--host",
            "0.0.0.0",
            "--port",
            str(port),
            "--runs",
            str(tmp_path / "runs"),
        ],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        lines = []
        while not any("ProtoGE Lab at http://" in ln for ln in lines) and len(lines) < 30:
            lines.append(p.stdout.readline())  # viser prints its own banner first
        assert "ProtoGE Lab at http://" in lines[-1], lines
    finally:
        p.terminate()
        _, err = p.communicate(timeout=30)
    assert "warning: binding 0.0.0.0" in err


def test_server_restart_shows_past_and_running_jobs(tmp_path, tiny_checkpoints):
    runs = tmp_path / "runs"
    first = Lab(port=free_port(), runs_dir=runs, checkpoints_dir=tiny_checkpoints)
    done = first.jobs.launch(JobSpec(env="reach", goal="grip", episodes=2, extra_args=TINY))
    assert wait_for(lambda: {j.name: j.status for j in first.jobs.list()}[done] == "done", 120)
    running = first.jobs.launch(JobSpec(env="reach", goal="grip", episodes=5000, seed=1, extra_args=TINY))
    assert wait_for(lambda: (runs / running / "progress.json").exists(), 60)
    first.stop()  # the server goes away; its job does not
    second = Lab(port=free_port(), runs_dir=runs, checkpoints_dir=tiny_checkpoints)
    try:
        status = {j.name: j.status for j in second.jobs.list()}
        assert status == {done: "done", running: "running"}
        assert f"runs/{done}" in second.agents.names("reach")
        second.jobs.cancel(running)  # a job from the previous server can still be cancelled
        assert wait_for(lambda: {j.name: j.status for j in second.jobs.list()}[running] == "cancelled", 30)
    finally:
        second.stop()


def test_closing_a_tab_mid_rollout_leaks_nothing(lab):
    s = session(lab)
    s.enqueue(cmd.SetSpeed(0.1))  # slow playback, so the tab closes while it plays
    s.enqueue(cmd.Play())
    s.wait_idle()
    assert s.playback.playing
    s.close()
    assert wait_for(lambda: not s.worker.is_alive(), 5)
    assert s.sim is None
    t = session(lab)  # the server keeps serving new tabs
    try:
        assert t.sim is not None and t.agent_name == "push-objgrip-futureactual"
    finally:
        t.close()


def test_a_closed_tabs_queued_commands_are_dropped(lab):
    """A command that reaches the worker after its tab closed would draw on a dead connection."""
    s = session(lab)
    ran = []
    s._handler_table[cmd.RandomGoal] = ran.append
    s._run(cmd.RandomGoal(), queued=False)
    s.close()
    assert wait_for(lambda: not s.worker.is_alive(), 5)
    s._run(cmd.RandomGoal(), queued=False)
    assert len(ran) == 1


def test_a_corrupt_agent_is_refused_and_the_tab_keeps_working(lab, tiny_checkpoints):
    """Someone else's broken checkpoint in the runs dir: one clear message, nothing else breaks."""
    import shutil

    from agent.checkpoint import resolve_checkpoint

    broken = lab.runs_dir / "broken" / "checkpoint"
    shutil.copytree(resolve_checkpoint(tiny_checkpoints / "push-objgrip-futureactual"), broken)
    weights = broken / "weights.safetensors"
    weights.write_bytes(weights.read_bytes()[:100])  # truncated; meta.json still reads fine
    assert "runs/broken" in lab.agents.names("push")  # listed: only loading reveals the damage
    s = session(lab)
    try:
        s.enqueue(cmd.LoadAgent("runs/broken"))
        s.wait_idle()
        message = s.ui.message.content
        assert message.startswith("**Refused:** ") and "contents do not match the SHA-256" in message
        # file-derived text is inert, and names the file as the lab does, not where the server keeps it
        assert escape("runs/broken/checkpoint/weights.safetensors") in message, message
        s.enqueue(cmd.LoadAgent("push-objgrip-futureactual"))
        s.enqueue(cmd.RandomGoal())
        s.enqueue(cmd.Play())
        s.wait_idle()
        assert s.rollout is not None and len(s.rollout.success) == 51
        np.testing.assert_array_equal(s.rollout.goal, s.sim.goal)
    finally:
        s.close()


def test_goal_region_is_drawn_where_clicks_are_accepted(lab):
    from types import SimpleNamespace

    from scenes.markers import box_segments, rectangle_segments

    s = session(lab)
    try:
        region = {h.name: h for h in s.region._handles}
        edges = region["/region/goal_range"].points
        # The outline's corners are the goal range's: a click just inside is accepted,
        # just outside refused with the range in the message.
        np.testing.assert_allclose(edges[:, :, :2].min(axis=(0, 1)), s.sim.low[:2], atol=1e-6)
        np.testing.assert_allclose(edges[:, :, :2].max(axis=(0, 1)), s.sim.high[:2], atol=1e-6)
        start = region["/region/object_start"].points
        assert start[:, :, 0].max() - start[:, :, 0].min() == pytest.approx(0.3, abs=1e-6)  # +-obj_range
        x_in, x_out = s.sim.high[0] - 0.005, s.sim.high[0] + 0.005
        for x, ok in ((x_in, True), (x_out, False)):
            s._on_scene_click(SimpleNamespace(ray_origin=(x, 0.75, 2.0), ray_direction=(0.0, 0.0, -1.0)))
            s.wait_idle()
            assert ok == ("Refused" not in s.ui.message.content), s.ui.message.content
        assert "outside" in s.ui.message.content and f"{s.sim.high[0]:.3f}" in s.ui.message.content
        s.enqueue(cmd.LoadEnv("pickandplace"))
        s.enqueue(cmd.SetHeight(0.3))
        s.wait_idle()
        region = {h.name: h for h in s.region._handles}
        assert region["/region/goal_range"].points.shape == (12, 2, 3)  # a volume above the table
        assert s.region.plane.position[2] == pytest.approx(s.sim.low[2] + 0.002 + 0.3)
        assert s.sim.goal[2] == pytest.approx(s.sim.low[2] + 0.3)  # the height lifts the current goal
        s._on_scene_click(SimpleNamespace(ray_origin=(1.34, 0.75, 2.0), ray_direction=(0.0, 0.0, -1.0)))
        s.wait_idle()
        assert s.sim.goal[2] == pytest.approx(s.sim.low[2] + 0.3)  # the click lands on the plane's height
        z = s.sim.low[2] + 0.3
        s._on_scene_click(SimpleNamespace(ray_origin=(1.34, 0.2, 2.0), ray_direction=(0.0, 0.5, -1.0)))
        s.wait_idle()
        # An oblique click lands where its ray meets the drawn plane, not the table below it.
        np.testing.assert_allclose(s.sim.goal, [1.34, 0.2 + 0.5 * (2.0 - z), z])
    finally:
        s.close()
    assert rectangle_segments(np.zeros(3), np.ones(3), 0.0).shape == (4, 2, 3)
    assert box_segments(np.zeros(3), np.ones(3)).shape == (12, 2, 3)


def test_pushandreach_clicks_place_the_box_or_the_gripper_target_as_chosen(lab):
    from types import SimpleNamespace

    down = (0.0, 0.0, -1.0)
    s = session(lab)
    try:
        s.enqueue(cmd.LoadEnv("pushandreach"))
        s.wait_idle()
        assert s.ui.part_dd.visible and list(s.ui.part_dd.options) == ["object target", "gripper target"]
        assert not s.ui.height.visible  # the box target sits on the table
        box, grip = s.sim.goal[:3].copy(), s.sim.goal[3:].copy()
        grip_floor = s.sim.low[5]
        for cb in s.ui.part_dd._impl.update_cb:  # the user picks the gripper target
            s.ui.part_dd._impl.value = "gripper target"
            cb(SimpleNamespace(client=object(), target=s.ui.part_dd))
        s.wait_idle()
        assert s.ui.height.visible and s.click_height == pytest.approx(grip[2] - grip_floor)
        np.testing.assert_allclose(s.ui.goal_vec.value, grip)  # the typed goal shows the part placed
        s._on_scene_click(SimpleNamespace(ray_origin=(1.3, 0.8, 2.0), ray_direction=down))
        s.wait_idle()
        np.testing.assert_allclose(s.sim.goal, [*box, 1.3, 0.8, grip[2]])  # the box target stays
        s.enqueue(cmd.SetHeight(0.1))
        s.enqueue(cmd.SetGoal(np.array([1.32, 0.78, grip_floor + 0.2])))
        s.wait_idle()
        np.testing.assert_allclose(s.sim.goal, [*box, 1.32, 0.78, grip_floor + 0.2])
        s.enqueue(cmd.SetGoal(np.array([1.32, 0.78, 2.0])))  # above the gripper target's range
        s.wait_idle()
        assert "Refused" in s.ui.message.content and "outside" in s.ui.message.content
        assert s.ui.height.max == pytest.approx(0.3)  # the slider spans the gripper range's 0.3 m
        s.enqueue(cmd.SetHeight(0.4))  # above its top: refused, the plane stays where it was
        s.wait_idle()
        # The plane stays at the typed goal's height (0.2), which moved it from the slider's 0.1.
        assert "Height must be in \\[0, 0.30\\]" in s.ui.message.content and s.click_height == pytest.approx(
            0.2
        )
        s.enqueue(cmd.SetGoalPart("object"))
        s._on_scene_click(SimpleNamespace(ray_origin=(1.25, 0.7, 2.0), ray_direction=down))
        s.wait_idle()
        np.testing.assert_allclose(s.sim.goal, [1.25, 0.7, s.sim.low[2], 1.32, 0.78, grip_floor + 0.2])
        assert not s.ui.height.visible
        s.enqueue(cmd.SetGoalPart("fingers"))
        s.wait_idle()
        assert "Refused" in s.ui.message.content and "no fingers part" in s.ui.message.content
        # No height carries over to the next env: Reach's slider spans its own 0.3 m and starts at
        # its goal's height, so a click in the middle of the range lands inside it.
        s.enqueue(cmd.SetGoalPart("gripper"))
        s.enqueue(cmd.SetHeight(0.29))
        s.enqueue(cmd.LoadEnv("reach"))
        s.wait_idle()
        assert s.ui.height.visible and s.ui.height.max == pytest.approx(0.3)
        assert s.click_height == pytest.approx(s.sim.goal[2] - s.sim.low[2])
        s._on_scene_click(SimpleNamespace(ray_origin=(1.34, 0.75, 2.0), ray_direction=down))
        s.wait_idle()
        assert "Refused" not in s.ui.message.content and s.sim.goal[:2] == pytest.approx([1.34, 0.75])
    finally:
        s.close()


def test_a_new_goal_shows_the_start_state_and_keeps_its_readout_beside_messages(lab):
    s = session(lab)
    try:
        s.enqueue(cmd.SetGoal(np.array([1.3, 0.8, s.sim.low[2]])))
        s.enqueue(cmd.Play())
        s.enqueue(cmd.Seek(50))  # the rollout's last frame: the box and arm where it ended
        s.wait_idle()
        assert s.markers.achieved.visible
        s.enqueue(cmd.RandomGoal())
        s.wait_idle()
        # Without a rollout the scene is the start of this seed, not the old episode's end.
        assert s.rollout is None and not s.markers.achieved.visible and s.ui.scrub.value == 0
        start = s.sim.start_poses()
        for frame, pose in zip(s.mj_scene.frames, start, strict=True):
            np.testing.assert_allclose(frame.position, pose[:3])
        goal_text = s.ui.goal_md.content
        assert goal_text.startswith("goal [") and "Protoge (OBJGRIP)" in goal_text
        s.enqueue(cmd.SetGoal(np.array([9.0, 0.8, s.sim.low[2]])))  # refused
        s.wait_idle()
        assert "Refused" in s.ui.message.content and s.ui.goal_md.content == goal_text  # the goal still shown
        s.enqueue(cmd.SetGoal(np.array([1.3, 0.8, s.sim.low[2]])))
        s.wait_idle()
        assert "Refused" not in s.ui.message.content  # a good goal clears the old refusal
        s.enqueue(cmd.LoadEnv("pushandreach"))  # another env: no dot left at the old one's place
        s.wait_idle()
        assert not s.markers.achieved.visible
    finally:
        s.close()


def test_an_env_opens_on_the_papers_method_not_the_first_name(tmp_path, tiny_checkpoints):
    source = tiny_checkpoints / "push-objgrip-futureactual"
    agents_dir = tmp_path / "agents"
    for name, space, relabel in (
        ("push-all-futureactual", "all", "futureactual"),
        ("push-obj-futureactual", "obj", "futureactual"),
        ("push-objgrip-future", "objgrip", "future"),
    ):
        shutil.copytree(source, agents_dir / name)
        meta = json.loads((agents_dir / name / "meta.json").read_text())
        (agents_dir / name / "meta.json").write_text(
            json.dumps({**meta, "goal_space": space, "relabel": relabel})
        )
    shutil.copytree(source, tmp_path / "runs" / "mine" / "checkpoint")
    agents = Agents(tmp_path / "runs", agents_dir)
    assert agents.default_agent("push") == "push-objgrip-future"  # OBJGRIP first, shipped before runs
    shutil.copytree(source, agents_dir / "push-objgrip-futureactual")
    assert agents.default_agent("push") == "push-objgrip-futureactual"  # the lab's default
    assert agents.default_agent("slide") is None


def test_compare_two_agents_side_by_side_and_evaluate_both(lab):
    s = session(lab)
    try:
        s.enqueue(cmd.SetAgentB("push-objgrip-futureactual"))  # the same agent twice: both must agree
        s.enqueue(cmd.SetGoal(np.array([1.3, 0.8, s.sim.low[2]])))
        s.enqueue(cmd.SetSpeed(4.0))
        s.enqueue(cmd.Play())
        s.wait_idle()
        assert s.compare is not None and s.rollout_b is not None
        np.testing.assert_array_equal(s.rollout_b.poses, s.rollout.poses)  # same start seed and goal
        np.testing.assert_allclose(s.compare.frame.position, (0.0, 1.6, 0.0))
        assert wait_for(lambda: "Final:" in s.ui.result.content, 30)
        word = "success" if s.rollout.final_success else "failure"
        assert f"A {word} · B {word}" in s.ui.result.content
        assert "B: push-objgrip-futureactual" in s.compare.label_b.text
        # Agent A changed in Inspect while comparing: the label names the agent now playing.
        shutil.copytree(
            lab.agents.checkpoints_dir / "push-objgrip-futureactual", lab.runs_dir / "other" / "checkpoint"
        )
        s.enqueue(cmd.LoadAgent("runs/other"))
        s.wait_idle()
        assert s.compare.label_a.text == "A: runs/other"
        s.enqueue(cmd.Evaluate(4))
        s.wait_idle()
        assert wait_for(lambda: s.last_evaluation is not None, 60)
        ra, rb = s.last_evaluation
        assert ra == rb and ra["episodes"] == 4
        assert s.ui_b.eval_bar.value == 100.0 and f"{ra['success_rate']:.2f}" in s.ui_b.eval_md.content
        lo, hi = ra["success_ci95"]
        assert f"| {lo:.2f}-{hi:.2f} |" in s.ui_b.eval_md.content
        # One agent twice: no episode tells them apart, and the table says so.
        assert "Only A succeeded on 0, only B on 0" in s.ui_b.eval_md.content
        assert "do not tell them apart" in s.ui_b.eval_md.content
        s.enqueue(cmd.SetAgentB("(none)"))
        s.wait_idle()
        assert s.compare is None and s.rollout_b is None
        assert s.ui.result.content == "Result: comparison stopped; press Play"  # no verdict naming B
        s.enqueue(cmd.SetAgentB("pushandreach-all-futureactual"))  # another env's agent
        s.wait_idle()
        assert "Refused" in s.ui.message.content and s.compare is None
        assert s.ui_b.note_md.content == s.ui.message.content  # said in the Compare tab too
        assert f"{ra['success_rate']:.2f}" in s.ui_b.eval_md.content  # beside the last evaluation, kept
        s.ui_b.eval_n.value = 5000  # a bad count typed in Compare: refused there, not only in Inspect
        for cb in s.ui_b.eval_btn._impl.update_cb:
            cb(SimpleNamespace(client=object(), target=s.ui_b.eval_btn))
        s.wait_idle()  # the refusal is said in line with the tab's commands
        assert "Episodes must be in \\[1, 1000\\]" in s.ui_b.note_md.content, s.ui_b.note_md.content
        s.enqueue(cmd.SetAgentB("push-objgrip-futureactual"))
        s.wait_idle()
        assert s.ui_b.note_md.content == ""  # a request that went through clears the refusal
    finally:
        s.close()


def test_value_map_layer_follows_the_start_and_agent(lab):
    s = session(lab)
    try:
        s.enqueue(cmd.ShowValueMap(True))
        s.wait_idle()
        assert s.layers.value_layer is not None and s.layers.value_map.values.shape == (24, 24)
        first = s.layers.value_map.values.copy()
        assert "steps to success" in s.ui.value_md.content
        s.enqueue(cmd.Reset(9))  # a new start state: recomputed
        s.wait_idle()
        assert s.layers.value_layer is not None and not np.array_equal(s.layers.value_map.values, first)
        s.enqueue(cmd.ShowValueMap(False))
        s.wait_idle()
        assert s.layers.value_layer is None
    finally:
        s.close()


def test_export_offers_the_rollout_as_html_and_viser_files(lab, capsys):
    s = session(lab)
    try:
        s.enqueue(cmd.Export())
        s.wait_idle()
        assert "play a rollout first" in s.ui.message.content
        s.enqueue(cmd.SetAgentB("push-objgrip-futureactual"))
        s.enqueue(cmd.Play())
        s.enqueue(cmd.Export())
        s.wait_idle()
        names = sorted(s.client.downloads)
        assert names == [f"protoge-push-seed0-compare.{ext}" for ext in ("html", "viser")]
        html = s.client.downloads[names[0]].decode()
        assert "__VISER_EMBED_DATA__" in html and html.rstrip().endswith("</html>")
        # The file says what it plays (viser's page is titled "Viser").
        a = "push-objgrip-futureactual"
        assert f"<title>ProtoGE: A: {a} vs B: {a}</title>" in html
        assert len(s.client.downloads[names[1]]) > 10_000  # meshes and 51 frames of poses
        # The private server behind the export stops without telling the lab's terminal so.
        assert "Server stopped" not in capsys.readouterr().out
    finally:
        s.close()


def test_overlapping_exports_leave_the_console_as_they_found_it():
    """Tabs export from their own threads; one that stops first must not unmute the other's
    stop, and the last must not leave the process's console muted."""
    import rich

    from app.recording import _MUTED

    console = rich.get_console()
    assert not console.quiet
    _MUTED.__enter__()
    _MUTED.__enter__()  # a second tab's export, while the first one's server stops
    _MUTED.__exit__(None, None, None)
    assert console.quiet, "the second stop is still under way"
    _MUTED.__exit__(None, None, None)
    assert not console.quiet


def test_an_env_switch_draws_the_shown_value_map_once_for_the_new_agent(lab):
    s = session(lab)
    try:
        s.enqueue(cmd.ShowValueMap(True))
        s.wait_idle()
        drawn = []
        show = s.layers.show_values
        s.layers.show_values = lambda policy, *a: drawn.append(policy) or show(policy, *a)
        s.enqueue(cmd.LoadEnv("pushandreach", None))
        s.wait_idle()
        assert [p.env for p in drawn] == ["pushandreach"], "one map, of the new env's agent"
        assert s.layers.value_layer is not None and s.agent_name == "pushandreach-all-futureactual"
    finally:
        s.close()


def test_an_exported_rollout_states_its_verdict_in_the_coarse_space():
    from app.recording import verdict
    from app.simulator import Rollout

    def rollout(end: list[float], success: bool) -> Rollout:
        achieved = np.array([[1.0, 0.7, 0.42], end])
        return Rollout(
            np.zeros((2, 1, 7)), achieved, achieved, np.array([False, success]), np.array([1.3, 0.7, 0.42]), 5
        )

    assert verdict(rollout([1.3, 0.73, 0.42], True)) == "success, 0.030 m from the goal (seed 5)"
    assert verdict(rollout([1.0, 0.7, 0.42], False)) == "failure, 0.300 m from the goal (seed 5)"


def test_the_agent_card_shows_what_the_agent_is(lab):
    s = session(lab)
    try:
        card = s.ui.card_md.content
        assert "push-objgrip-futureactual" in card and "OBJGRIP-fa" in card
        assert "relabel futureactual" in card and "preset cpu" in card and "trained 2 episodes" in card
        assert s.ui.card_curve.visible  # the tiny agent's metrics.jsonl holds its evaluations
        episodes, success, low, high = s.ui.card_curve.data  # the curve and its 95 % band
        assert len(episodes) == len(success) == len(low) == len(high) > 0
        assert np.all((low <= success) & (success <= high))
    finally:
        s.close()


def test_an_agent_refused_while_its_card_is_built_leaves_no_agent_shown(lab, monkeypatch):
    import app.session

    run = lab.runs_dir / "other"
    shutil.copytree(lab.agents.checkpoints_dir / "push-objgrip-futureactual", run / "checkpoint")
    s = session(lab)
    try:
        s.enqueue(cmd.Play())
        s.wait_idle()
        assert s.rollout is not None and "push-objgrip-futureactual" in s.ui.card_md.content
        assert s.markers.ghost.visible  # OBJGRIP's Protoge: the gripper target above the object's

        def broken(*_):
            raise RuntimeError("card broke")

        monkeypatch.setattr(app.session, "agent_card", broken)
        s.enqueue(cmd.LoadAgent("runs/other"))
        s.wait_idle()
        assert s.ui.message.content.startswith("**Error:** RuntimeError: card broke")
        assert s.policy is None and s.agent_name is None and s.rollout is None
        assert s.ui.card_md.content == "" and not s.ui.card_curve.visible, "no card of the last agent"
        assert "runs/other was refused" in s.ui.space_md.content
        assert not s.markers.ghost.visible, "no Protoge without an agent: the coarse goal only"
        assert s.ui.result.content.startswith("Result: no rollout yet"), s.ui.result.content
        monkeypatch.undo()
        s.enqueue(cmd.LoadAgent("push-objgrip-futureactual"))  # the old one loads again, card and all
        s.wait_idle()
        assert s.agent_name == "push-objgrip-futureactual" and "OBJGRIP-fa" in s.ui.card_md.content
    finally:
        s.close()


def test_an_env_switch_that_fails_partway_leaves_no_env_and_later_refusals_keep_their_reason(
    lab, monkeypatch
):
    import app.session

    s = session(lab)
    try:
        real = app.session.Placement.of

        def broken(*_):
            raise RuntimeError("placement broke")

        # After the new simulator is built, before anything is placed on it: half of two envs.
        monkeypatch.setattr(app.session.Placement, "of", broken)
        s.enqueue(cmd.LoadEnv("pickandplace"))
        s.wait_idle()
        assert s.ui.message.content.startswith("**Error:** RuntimeError: placement broke")
        assert s.sim is None and s.policy is None and s.placement is None
        assert "pickandplace did not load" in s.ui.space_md.content and s.ui.card_md.content == ""
        assert list(s.ui.agent_dd.options) == ["(none)"], "the old env's agents are not offered"
        assert list(s.ui_b.agent_b_dd.options) == ["(none)"] and s.compare is None
        assert not s.markers.goal.visible and not s.markers.ghost.visible and s.region._handles == []
        # The Env menu names no env, so picking the one that failed is a new pick, not a no-op.
        assert s.ui.env_dd.value == app.session.NO_ENV_OPTION
        assert list(s.ui.env_dd.options) == [app.session.NO_ENV_OPTION, *ENVS]
        monkeypatch.setattr(app.session.Placement, "of", real)
        for command in (
            cmd.Play(),
            cmd.RandomGoal(),
            cmd.SetGoal(np.array([1.3, 0.75, 0.42])),
            cmd.LoadAgent("push-objgrip-futureactual"),
        ):
            s.enqueue(command)
            s.wait_idle()
            assert s.ui.message.content == f"**Refused:** {app.session.NO_ENV}", command
        assert s.policy is None
        s.enqueue(cmd.LoadEnv("push"))  # a switch that works brings all of it back
        s.enqueue(cmd.Play())
        s.wait_idle()
        assert s.sim.env_name == "push" and s.agent_name == "push-objgrip-futureactual"
        assert s.ui.env_dd.value == "push" and list(s.ui.env_dd.options) == list(ENVS)
        assert s.rollout is not None and "OBJGRIP-fa" in s.ui.card_md.content

        def no_card(*_):
            raise RuntimeError("card broke")

        def no_clearing():
            raise RuntimeError("clearing broke")

        # A refusal whose clearing of the view fails as well still says the refusal's reason.
        monkeypatch.setattr(app.session, "agent_card", no_card)
        monkeypatch.setattr(s, "_show_agent", no_clearing)
        shutil.copytree(
            lab.agents.checkpoints_dir / "push-objgrip-futureactual", lab.runs_dir / "b" / "checkpoint"
        )
        s.enqueue(cmd.LoadAgent("runs/b"))
        s.wait_idle()
        assert s.ui.message.content.startswith("**Error:** RuntimeError: card broke"), s.ui.message.content
    finally:
        s.close()


def test_agent_menus_follow_runs_added_and_deleted_on_disk_and_keep_the_agents_playing(
    lab, monkeypatch, caplog
):
    monkeypatch.setattr(lab.agents, "rescan_every_s", 0.05)
    shipped = lab.agents.checkpoints_dir / "push-objgrip-futureactual"
    s = session(lab)
    try:
        a_menu, b_menu = s.ui.agent_dd, s.ui_b.agent_b_dd

        def menus() -> tuple:
            return list(a_menu.options), a_menu.value, list(b_menu.options), b_menu.value

        for run in ("a", "b"):  # runs from outside the lab (the CLI): no job of this tab ends
            shutil.copytree(shipped, lab.runs_dir / run / "checkpoint")
        listed = ["push-objgrip-futureactual", "runs/a", "runs/b"]
        playing = "push-objgrip-futureactual"
        assert wait_for(lambda: menus() == (listed, playing, ["(none)", *listed], "(none)"), 10), menus()
        s.enqueue(cmd.LoadAgent("runs/a"))
        s.enqueue(cmd.SetAgentB("runs/b"))
        s.wait_idle()
        assert s.agent_name == "runs/a" and s.name_b == "runs/b"
        s.jobs_panel.kind.value = "transfer"  # (the server's assignment: the handler is called here)
        s.jobs_panel._kind_changed()
        assert list(s.jobs_panel.source.options) == listed
        shutil.copytree(shipped, lab.runs_dir / "c" / "checkpoint")
        shutil.rmtree(lab.runs_dir / "a")
        shutil.rmtree(lab.runs_dir / "b")
        # The two playing agents' weights are in memory: each stays in its own menu, shown.
        on_disk = ["push-objgrip-futureactual", "runs/c"]
        want = ([*on_disk, "runs/a"], "runs/a", ["(none)", *on_disk, "runs/b"], "runs/b")
        assert wait_for(lambda: menus() == want, 10), menus()
        # A transfer reads the source's files: gone is gone.
        assert wait_for(lambda: list(s.jobs_panel.source.options) == on_disk, 10)
        s.enqueue(cmd.SetAgentB("(none)"))
        s.enqueue(cmd.LoadAgent("(none)"))
        s.wait_idle()
        # No agent A: "(none)" leads and is shown, so picking runs/c is a change the browser reports.
        assert menus() == (["(none)", *on_disk], "(none)", ["(none)", *on_disk], "(none)")
        s.enqueue(cmd.LoadAgent("runs/c"))
        s.wait_idle()
        assert menus() == (on_disk, "runs/c", ["(none)", *on_disk], "(none)") and s.agent_name == "runs/c"
        # Picks the browser reports while the worker is busy, run in a command on the worker.
        shutil.copytree(shipped, lab.runs_dir / "d" / "checkpoint")
        seen = []

        def busy(command):
            # A pick whose load will never run (refused while the disk could not be listed, so
            # its own refresh failed): the timed look shows what plays.
            a_menu.value = "push-objgrip-futureactual"  # (as viser sets it before the pick's handler)
            s._poll_agents()
            seen.append((a_menu.value, "runs/d" in a_menu.options))
            # A pick whose load is queued behind this command: the look (one that finds a new
            # run, too) leaves the pick shown instead of flicking back to the old name.
            a_menu.value = "push-objgrip-futureactual"
            s.enqueue(cmd.LoadAgent("push-objgrip-futureactual"))
            shutil.copytree(shipped, lab.runs_dir / "e" / "checkpoint")
            s._poll_agents()
            seen.append((a_menu.value, "runs/e" in a_menu.options))

        say, s._handler_table[cmd.Say] = s._handler_table[cmd.Say], busy
        try:
            s.enqueue(cmd.Say("busy"))
            s.wait_idle()
        finally:
            s._handler_table[cmd.Say] = say
        assert seen == [("runs/c", True), ("push-objgrip-futureactual", True)]
        assert s.agent_name == "push-objgrip-futureactual" == a_menu.value  # the queued load ran
        assert s._loads_queued == {cmd.LoadAgent: 0, cmd.SetAgentB: 0}

        def unreadable(env):
            raise PermissionError("runs/ is not readable")

        s.show_message("news")  # the timed look that fails says so in the log, once, never here
        monkeypatch.setattr(lab.agents, "names", unreadable)
        with caplog.at_level("WARNING", logger="protoge.lab"):
            time.sleep(0.5)
        assert s.ui.message.content == "news"
        assert [r.message for r in caplog.records].count("looking for new or deleted agents failed") == 1
    finally:
        s.close()


def test_the_checkpoint_dot_sits_on_the_curve_or_at_its_last_tested_level():
    from app.jobs_panel import mark_dot

    xs = np.array([2.0, 4.0, 5.0])
    curve = np.array([0.25, 0.5, np.nan])  # episode 5: a checkpoint a cancel saved, untested
    np.testing.assert_array_equal(mark_dot(xs, curve, 4.0), [np.nan, 0.5, np.nan])
    np.testing.assert_array_equal(mark_dot(xs, curve, 5.0), [np.nan, np.nan, 0.5])
    np.testing.assert_array_equal(mark_dot(xs, np.full(3, np.nan), 5.0), [np.nan, np.nan, 0.0])


def test_a_running_jobs_time_left_comes_from_its_own_pace(tmp_path):
    from app.jobs import JobInfo
    from app.jobs_panel import time_left

    evals = [{"episodes": e, "test_success": 0.0, "wall_s": 2.0 * e} for e in (100, 200)]  # 0.5 episodes/s

    def job(status="running", progress=None, config=None, metrics=evals):
        progress = {"episodes": 200, "total_episodes": 1000} if progress is None else progress
        return JobInfo("j", tmp_path, status, config or {}, progress, metrics)

    assert time_left(job()) == "~27 min"  # 800 episodes at 0.5 a second
    assert job().counts == (200, 1000) and job().fraction == 0.2
    assert job(progress={}, config={"episodes": 16}).counts == (0, 16)  # before the trainer's first record
    assert job(progress={"episodes": 5, "total_episodes": 0}).fraction == 0.0  # a forged record: no division
    assert time_left(job(progress={"episodes": 200}, config={"episodes": 260})) == "~2 min"
    assert time_left(job(status="cancelled")) == "-"
    assert time_left(job(metrics=evals[:1])) == "-"  # one evaluation: nothing to measure a pace by
    # Odd files raise nothing: a count that is not one reads as none done (1,000 at 0.5 a second).
    assert time_left(job(progress={"episodes": "x", "total_episodes": 1000})) == "~33 min"
    assert (
        time_left(job(progress={"episodes": 200, "total_episodes": "many"}, config={"episodes": "?"})) == "-"
    )


def test_watch_a_job_learn_loads_each_new_checkpoint(lab):
    name = lab.jobs.launch(JobSpec(env="reach", goal="grip", episodes=5000, extra_args=TINY))
    s = session(lab)
    try:
        panel = s.jobs_panel
        assert wait_for(lambda: name in lab.jobs.running(), 30)
        panel.refresh()
        panel.cancel_dd.value = name
        for cb in panel.watch_btn._impl.update_cb:  # the user clicks "Watch job learn"
            cb(SimpleNamespace(client=object(), target=panel.watch_btn))
        ckpt_meta = lab.runs_dir / name / "checkpoint" / "meta.json"
        assert wait_for(lambda: ckpt_meta.exists(), 60)
        assert wait_for(lambda: s.agent_name == f"runs/{name}" and s.rollout is not None, 30), (
            s.ui.message.content
        )
        assert s.sim.env_name == "reach" and "Watching" in s.ui.message.content
        mark = s.jobs_panel._mark  # the curve marks the checkpoint shown
        assert mark[0] == name and mark[1] > 0
        # The job writes its next checkpoint: the tab loads it by itself, and the mark follows.
        assert wait_for(lambda: s.jobs_panel._mark is not None and s.jobs_panel._mark[1] > mark[1], 60)
        assert wait_for(lambda: s.policy is not None and s.policy.meta["episodes"] > mark[1], 10)
        for cb in panel.unwatch_btn._impl.update_cb:
            cb(SimpleNamespace(client=object(), target=panel.unwatch_btn))
        s.wait_idle()
        assert s.watching is None and s.jobs_panel._mark is None
    finally:
        s.close()
        lab.jobs.cancel(name)


def test_the_cancel_button_answers_at_once_and_the_job_records_cancelled(lab):
    """The trainer may take seconds to stop; the click must not hold viser's callback thread."""
    name = lab.jobs.launch(JobSpec(env="reach", goal="grip", episodes=5000, extra_args=TINY))
    s = session(lab)
    try:
        panel = s.jobs_panel
        assert wait_for(lambda: (lab.runs_dir / name / "progress.json").exists(), 60)
        panel.refresh()
        panel.cancel_dd.value = name
        t0 = time.monotonic()
        for cb in panel.cancel_btn._impl.update_cb:
            cb(SimpleNamespace(client=object(), target=panel.cancel_btn))
        assert time.monotonic() - t0 < 1.0
        assert wait_for(lambda: f"Cancelled {name}" in s.ui.message.content, 60), s.ui.message.content
        assert {j.name: j.status for j in lab.jobs.list(fresh=True)}[name] == "cancelled"
    finally:
        s.close()


def test_success_map_marks_reached_and_missed_goals(lab):
    s = session(lab)
    try:
        s.enqueue(cmd.SuccessMap())
        s.wait_idle(timeout=120)
        layer = s.layers.success_layer
        assert layer is not None and layer.points.shape == (25, 3)
        # Each goal is one dot, green if reached, red if missed, as the legend counts them.
        reached = np.all(layer.colors == REACHED, axis=1)
        missed = np.all(layer.colors == MISSED, axis=1)
        assert np.all(reached ^ missed), layer.colors
        hits = int(reached.sum())
        assert f"**{hits}/25** goals reached (green), {25 - hits} missed (red)" in s.ui.value_md.content
        assert s.ui.success_bar.value == 100.0
        s.enqueue(cmd.Reset(5))  # another start: the map was for the old one
        s.wait_idle()
        assert s.layers.success_layer is None
    finally:
        s.close()


def test_a_transfer_agents_card_says_what_it_started_from():
    d = Path(__file__).resolve().parents[1] / "checkpoints" / "pushandreach-objgrip-futureactual"
    meta = json.loads((d / "meta.json").read_text())
    card = agent_card(d.name, d, meta)
    assert f"started from {escape('checkpoints/push-objgrip-futureactual')}" in card.markdown
    meta["config"]["extra"] = {}  # trained from scratch: no such row
    assert "started from" not in agent_card(d.name, d, meta).markdown
    # A continuation of a shipped agent names itself as its start: say so, not "started from".
    own = "checkpoints/pushandreach-objgrip-futureactual@494b265"
    meta["config"]["extra"] = {"init": own}
    card = agent_card(d.name, d, meta).markdown
    assert f"continued from an earlier version of this agent ({escape(own)})" in card
    assert "started from" not in card
    # The eval.json's 3 digits, not 0.94, and the interval of 189 of 200 worked out from the file.
    assert "coarse success **0.945** (95 % interval 0.90-0.97) on 200 episodes" in card
    # What the trainer loaded, recorded since session 13, says which agent that path held.
    loaded = {"env": "push", "goal_space": "objgrip", "episodes": 5000, "sha256": "f9bf8351" + "0" * 56}
    meta["config"]["extra"] = {"init": "checkpoints/push-objgrip-futureactual", "init_source": loaded}
    card = agent_card(d.name, d, meta).markdown
    assert (
        f"started from {escape('checkpoints/push-objgrip-futureactual')} (weights and normalizers), which "
        "then held push/objgrip at 5000 episodes (weights sha256 f9bf83510000), so the episodes"
    ) in card


def test_the_cards_interval_comes_only_from_numbers_that_make_one(tmp_path):
    d = Path(__file__).resolve().parents[1] / "checkpoints" / "push-objgrip-futureactual"
    meta = json.loads((d / "meta.json").read_text())
    for ev, shown in [
        ({"success_rate": 0.995, "episodes": 200, "seed": 1}, "(95 % interval 0.97-1.00)"),
        ({"success_rate": 1.0, "episodes": 24, "seed": 1}, "(95 % interval 0.86-1.00)"),
        ({"success_rate": 0.5, "episodes": 3, "seed": 1}, None),  # 1.5 successes: no such score
        ({"success_rate": 1.5, "episodes": 2, "seed": 1}, None),
        ({"success_rate": 0.5, "episodes": True, "seed": 1}, None),
        ({"success_rate": 0.5, "episodes": 0, "seed": 1}, None),
        ({"success_rate": 0.5, "episodes": 10**400, "seed": 1}, None),  # no overflow either
    ]:
        (tmp_path / "eval.json").write_text(json.dumps(ev))
        card = agent_card("x", tmp_path, meta).markdown
        assert f"coarse success **{ev['success_rate']:.3g}**" in card
        assert (shown in card) if shown else ("interval" not in card), card
    # The curve's band: each point's interval over the run's test episodes (24 here); a point
    # no count of 24 makes (a hand-edited file) gets none rather than a made-up one.
    assert meta["config"]["eval_episodes"] == 24
    lines = [{"episodes": 100, "test_success": 0.5}, {"episodes": 200, "test_success": 0.51}]
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(m) + "\n" for m in lines))
    card = agent_card("x", tmp_path, meta)
    np.testing.assert_allclose([card.low[0], card.high[0]], wilson_interval(12, 24))
    assert np.isnan(card.low[1]) and np.isnan(card.high[1])
    for odd in ("24", 10**160, 10**400):
        meta["config"]["eval_episodes"] = odd
        assert np.isnan(agent_card("x", tmp_path, meta).low).all()


def test_text_from_an_agents_files_reaches_the_page_inert(lab, tiny_checkpoints):
    """viser renders markdown with raw HTML: a hostile meta.json or eval.json must not become markup."""
    import shutil

    from agent.checkpoint import resolve_checkpoint

    markup = '<img src=x onerror="alert(1)">'
    run = lab.runs_dir / "hostile"
    shutil.copytree(resolve_checkpoint(tiny_checkpoints / "push-objgrip-futureactual"), run / "checkpoint")
    meta = json.loads((run / "checkpoint" / "meta.json").read_text())
    meta["relabel"], meta["episodes"], meta["config"]["eval_episodes"] = markup, markup, markup
    loaded = {"env": markup, "goal_space": markup, "episodes": markup, "sha256": markup}
    meta["config"]["extra"] = {"init": markup, "init_source": loaded}
    (run / "checkpoint" / "meta.json").write_text(json.dumps(meta))
    (run / "eval.json").write_text(json.dumps({"success_rate": 1.0, "episodes": markup, "seed": markup}))
    (run / "metrics.jsonl").write_text(json.dumps({"episodes": 1, "test_success": 0.5}) + "\n")
    bad_space = lab.runs_dir / markup.replace("/", "") / "checkpoint"
    shutil.copytree(run / "checkpoint", bad_space)
    meta["goal_space"] = markup  # refused, and the refusal quotes it
    (bad_space / "meta.json").write_text(json.dumps(meta))
    s = session(lab)
    try:
        s.enqueue(cmd.LoadAgent("runs/hostile"))
        s.wait_idle()
        assert s.agent_name == "runs/hostile", s.ui.message.content
        shown = [s.ui.card_md.content, s.ui.space_md.content]
        s.enqueue(cmd.LoadAgent(f"runs/{markup.replace('/', '')}"))
        s.wait_idle()
        assert s.ui.message.content.startswith("**Refused:**")
        for text in (*shown, s.ui.space_md.content, s.ui.message.content):
            assert "<img" not in text and "&lt;img" in text, text
    finally:
        s.close()


def test_watching_a_job_with_no_checkpoint_says_so_once_and_a_deleted_run_ends_the_watch(lab, monkeypatch):
    import app.session

    monkeypatch.setattr(app.session, "WATCH_EVERY_S", 0.05)
    run = lab.runs_dir / "pending"
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({"env": "push", "episodes": 100}))
    s = session(lab)
    polls = []
    watch = s._watch
    monkeypatch.setattr(s, "_watch", lambda r: polls.append(r) or watch(r))
    try:
        s.enqueue(cmd.Watch("pending"))
        s.wait_idle()
        assert "Watching **pending**: no checkpoint yet" in s.ui.message.content
        s.enqueue(cmd.SetGoal(np.array([9.0, 0.75, 0.42])))  # refused while the watch polls
        s.wait_idle()
        seen = len(polls)
        assert wait_for(lambda: len(polls) >= seen + 3, 10), "the worker polls the watched run"
        assert s.ui.message.content.startswith("**Refused:** goal x=9.000"), s.ui.message.content
        shutil.rmtree(run)
        gone = "Stopped watching **pending**: its run directory is gone."
        assert wait_for(lambda: s.ui.message.content == gone, 10), s.ui.message.content
        assert s.watching is None
    finally:
        s.close()


def test_a_typed_goal_in_the_air_moves_the_click_plane_and_a_reset_clears_old_news(lab):
    s = session(lab)
    try:
        s.enqueue(cmd.LoadEnv("pickandplace"))
        s.enqueue(cmd.SetGoal(np.array([1.3, 0.75, 0.7])))
        s.wait_idle()
        lifted = 0.7 - s.placement.low[2]
        assert s.click_height == pytest.approx(lifted) and s.ui.height.value == round(lifted, 2)
        s.enqueue(cmd.ClickGoal(np.array([1.35, 0.8, 2.0]), np.array([0.0, 0.0, -1.0])))
        s.wait_idle()
        np.testing.assert_allclose(s.sim.goal, [1.35, 0.8, 0.7], atol=1e-9)  # the click kept the height
        s.ui.height.value = 0.3  # mid-drag the browser is already past the move queued below
        s.enqueue(cmd.SetHeight(0.2))
        s.wait_idle()
        assert s.ui.height.value == 0.3, "a slider move is not written back to the slider"
        assert s.sim.goal[2] == pytest.approx(s.placement.low[2] + 0.2)
        s.enqueue(cmd.SetGoal(np.array([9.0, 0.75, 0.7])))
        s.wait_idle()
        assert s.ui.message.content.startswith("**Refused:**")
        s.enqueue(cmd.Reset(7))  # a new start state and goal: the refusal was about the last one
        s.wait_idle()
        assert s.ui.message.content == GOAL_HINT
    finally:
        s.close()


def test_an_evaluation_stops_when_its_agents_change_and_a_stale_result_is_dropped(lab):
    s = session(lab)
    try:
        s.enqueue(cmd.SetAgentB("push-objgrip-futureactual"))
        s.enqueue(cmd.Evaluate(1000))
        s.wait_idle()
        assert s.evaluation.open and s.ui_b.eval_bar.visible
        s.enqueue(cmd.SetAgentB("(none)"))
        s.wait_idle()
        assert not s.evaluation.open and not s.ui_b.eval_bar.visible
        assert s.ui_b.eval_md.content == "Evaluation stopped: agent B changed."
        s.enqueue(cmd.SetAgentB("push-objgrip-futureactual"))
        s.enqueue(cmd.Evaluate(3))  # not refused as "already running"
        s.wait_idle()
        assert wait_for(lambda: s.last_evaluation is not None, 60), s.ui_b.note_md.content
        assert s.last_evaluation[0]["episodes"] == 3 and "3 episodes" in s.ui_b.eval_md.content
        assert not s.ui_b.eval_bar.visible  # the bar goes with its evaluation
        table = s.ui_b.eval_md.content
        s.enqueue(cmd.EvaluationDone(s.evaluation.ticket - 1, "a", "b", {}, {}, 0))  # stopped meanwhile
        s.wait_idle()
        assert s.ui_b.eval_md.content == table
        s.enqueue(cmd.SetAgentB("push-objgrip-futureactual"))
        s.enqueue(cmd.Evaluate(1000))
        s.enqueue(cmd.LoadEnv("push"))
        s.wait_idle()
        assert s.ui_b.eval_md.content == "Evaluation stopped: the env changed."
    finally:
        s.close()
    # Closing waits for every evaluation it stopped: a thread left inside MuJoCo when the
    # interpreter exits crashes the process after the last test passed.
    assert not [t for t in threading.enumerate() if t.name == "evaluate-pair"]


def test_a_live_job_whose_files_are_deleted_or_broken_still_counts_and_can_be_cancelled(lab):
    import subprocess

    from app.jobs import GONE

    jobs = lab.jobs
    broken = lab.runs_dir / "broken"
    broken.mkdir(parents=True)
    (broken / "config.json").write_text("{broken")
    for name in ("gone", "broken"):  # children of this lab, as _start makes them
        jobs.procs[name] = subprocess.Popen(["sleep", "60"], start_new_session=True)
    try:
        listed = {j.name: j for j in jobs.list(fresh=True)}
        assert listed["gone"].status == "running" and listed["gone"].error == GONE
        assert listed["broken"].status == "running" and "config.json: not JSON" in listed["broken"].error
        with pytest.raises(ValueError, match="at most 2 jobs run at once"):
            jobs.launch(JobSpec(env="reach", goal="grip", episodes=10, extra_args=TINY))
        for name in ("gone", "broken"):
            jobs.cancel(name)
            assert jobs.procs[name].poll() is not None
        listed = {j.name: j.status for j in jobs.list(fresh=True)}
        assert "gone" not in listed and listed["broken"] != "running"
    finally:
        for proc in jobs.procs.values():
            proc.kill()


def test_a_refused_agent_b_stops_the_comparison_whole(lab):
    from app import views

    s = session(lab)
    try:
        s.enqueue(cmd.SetAgentB("push-objgrip-futureactual"))
        s.enqueue(cmd.Play())
        s.wait_idle()
        assert wait_for(lambda: "Final:" in s.ui.result.content, 30)
        s.enqueue(cmd.SetAgentB("runs/missing"))
        s.wait_idle()
        assert s.ui.message.content.startswith("**Refused:**") and s.compare is None
        assert s.ui.result.content == "Result: comparison stopped; press Play", "no verdict naming B"
        assert s.ui_b.agent_b_dd.value == "(none)"
        np.testing.assert_allclose(s.client.camera.position, views.DEFAULT["position"])
    finally:
        s.close()


def test_a_job_shows_the_episodes_it_asked_for_before_its_trainer_writes(lab):
    run = lab.runs_dir / "starting"
    run.mkdir(parents=True)
    (run / "job.json").write_text(json.dumps({"kind": "train", "spec": {"episodes": 40}}))
    assert {j.name: j.counts for j in lab.jobs.list(fresh=True)}["starting"] == (0, 40)


def test_a_refusal_names_the_agent_as_the_lab_does_not_the_servers_directories(lab):
    s = session(lab)
    try:
        s.enqueue(cmd.LoadAgent("nonexistent"))
        s.wait_idle()
        text = s.ui.message.content
        assert text.startswith("**Refused:**") and "checkpoints/nonexistent" in text, text
        assert str(lab.agents.checkpoints_dir.resolve()) not in text
    finally:
        s.close()
    nested = Agents(lab.runs_dir, lab.runs_dir / "ckpt")  # one root inside the other
    assert nested.public(f"{lab.runs_dir.resolve()}/ckpt/a and {lab.runs_dir.resolve()}/b") == (
        "checkpoints/a and runs/b"
    )


def test_a_broken_default_agent_is_refused_and_its_env_stays_loaded(tmp_path, tiny_checkpoints):
    from agent.checkpoint import resolve_checkpoint

    checkpoints = tmp_path / "checkpoints"
    shutil.copytree(tiny_checkpoints, checkpoints)
    weights = resolve_checkpoint(checkpoints / "push-objgrip-futureactual") / "weights.safetensors"
    weights.write_bytes(weights.read_bytes()[:100])  # listed (meta.json reads), refused on loading
    lab = Lab(port=free_port(), runs_dir=tmp_path / "runs", checkpoints_dir=checkpoints)
    try:
        s = session(lab)
        try:
            assert s.ui.message.content.startswith("**Refused:**") and "SHA-256" in s.ui.message.content
            assert s.sim is not None and s.sim.env_name == "push" and s.policy is None
            assert "push-objgrip-futureactual was refused" in s.ui.space_md.content
            s.enqueue(cmd.RandomGoal())  # the env is there to act on
            s.wait_idle()
            assert s.ui.message.content == GOAL_HINT
        finally:
            s.close()
    finally:
        lab.stop()


def test_an_evaluation_stopped_with_its_result_on_the_way_is_said_stopped(monkeypatch):
    import app.compare
    from app.compare import PairEvaluation

    monkeypatch.setattr(app.compare, "evaluate_pair", lambda *a: ({"episodes": 1}, {"episodes": 1}))
    bar = SimpleNamespace(visible=False, value=0.0)
    evaluation, delivered = PairEvaluation(bar, threading.Event()), []
    evaluation.start(None, None, 1, 0, done=lambda *r: delivered.append(r), failed=lambda *f: None)
    evaluation.thread.join(10)
    assert delivered and bar.visible  # finished, its result queued for the worker, not yet shown
    ticket = delivered[0][0]
    assert evaluation.cancel(), "a result on its way is an evaluation still open"
    assert not bar.visible and not evaluation.finish(ticket)  # and the result is dropped
    evaluation.start(None, None, 1, 0, done=lambda *r: delivered.append(r), failed=lambda *f: None)
    evaluation.thread.join(10)
    assert evaluation.finish(delivered[1][0]) and not bar.visible and not evaluation.cancel()


@pytest.mark.filterwarnings("ignore:Queued a:UserWarning")  # (its scene goes to a stopped server)
def test_a_tab_still_being_built_when_the_lab_stops_closes_itself(tmp_path, tiny_checkpoints):
    lab = Lab(port=free_port(), runs_dir=tmp_path / "runs", checkpoints_dir=tiny_checkpoints)
    built = []

    def build_then_stop(client):
        built.append(Session(client, lab.scenes, lab.agents, lab.jobs, lab.help_text))
        lab.stop()  # between the tab's build and its registration
        return built[-1]

    lab.new_session = build_then_stop
    lab._connect(HeadlessClient(lab.server))
    assert built and built[0].closed.is_set() and not built[0].worker.is_alive()
    assert lab.sessions == {}, "nothing is left for a stopped lab to close"
