"""Attacks on the lab as a service: launch races, stale pids, hostile runs dirs, GUI messages."""

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agent import rundir
from app import commands as cmd
from app.jobs import JobSpec
from app.markdown import code_block, escape
from app.playback import Playback
from app.server import Lab
from app.widgets import finite_number, on_user_update
from tests.conftest import TINY_ARGS, HeadlessClient, free_port, wait_for


@pytest.fixture
def lab(tmp_path, tiny_checkpoints):
    lab = Lab(port=free_port(), runs_dir=tmp_path / "runs", checkpoints_dir=tiny_checkpoints, max_jobs=2)
    yield lab
    for p in list(lab.jobs.procs.values()):
        p.kill()
    lab.stop()


def _fake_run(runs, name, progress=None, config=None, metrics=None):
    d = runs / name
    d.mkdir(parents=True)
    (d / "config.json").write_text(
        json.dumps(config if config is not None else {"env": "reach", "episodes": 4})
    )
    if progress is not None:
        (d / "progress.json").write_text(progress if isinstance(progress, str) else json.dumps(progress))
    if metrics is not None:
        (d / "metrics.jsonl").write_text(metrics)
    return d


def test_simultaneous_launches_never_exceed_the_limit(lab):
    spec = JobSpec(env="reach", goal="grip", episodes=5000, extra_args=TINY_ARGS)
    results, barrier = [], threading.Barrier(12)

    def click():
        barrier.wait()
        try:
            results.append(lab.jobs.launch(spec))
        except ValueError as e:
            results.append(e)

    threads = [threading.Thread(target=click) for _ in range(12)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    started = [r for r in results if isinstance(r, str)]
    refused = [r for r in results if isinstance(r, ValueError)]
    assert len(started) == 2 and len(refused) == 10
    assert all("at most 2 jobs" in str(e) for e in refused)
    assert len(lab.jobs.procs) == 2


def test_stale_running_record_is_stopped_and_cancel_never_signals_a_stranger(lab):
    stranger = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        # What SIGKILL leaves behind, once the pid was reused by an unrelated process.
        for name, progress in (
            ("reused-pid", {"status": "running", "pid": stranger.pid, "pid_start": 1}),
            ("old-format", {"status": "running", "pid": stranger.pid}),
            ("pid-string", {"status": "running", "pid": str(stranger.pid)}),
        ):
            _fake_run(lab.runs_dir, name, progress)
        status = {j.name: j.status for j in lab.jobs.list(fresh=True)}
        assert status == {"reused-pid": "stopped", "old-format": "stopped", "pid-string": "stopped"}
        for name in status:
            with pytest.raises(ValueError, match="not running"):
                lab.jobs.cancel(name)
        time.sleep(0.2)
        assert stranger.poll() is None, "the unrelated process was signalled"
        # Stale records do not count against the limit either.
        name = lab.jobs.launch(JobSpec(env="reach", goal="grip", episodes=2, extra_args=TINY_ARGS))
        assert name in lab.jobs.procs
    finally:
        stranger.kill()


def test_a_live_record_names_its_trainer_by_pid_start_time_and_command(tmp_path):
    run, other = tmp_path / "run", tmp_path / "other"
    run.mkdir()
    other.mkdir()
    # Stands in for `protoge train --out RUN`: what /proc shows of a trainer.
    fake = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)", "train", "--out", str(run)])
    try:
        # Until the child has exec'd, /proc shows the forked pytest's command line, not a trainer's.
        cmdline = Path(f"/proc/{fake.pid}/cmdline")
        assert wait_for(lambda: b"\0train\0" in cmdline.read_bytes(), 5)
        record = rundir.progress_record("running", fake.pid)
        assert rundir.owner_alive(record, run)
        assert not rundir.owner_alive(record, other)  # a forged record copying its start time
        assert not rundir.owner_alive({**record, "pid_start": record["pid_start"] + 1}, run)
        assert not rundir.owner_alive({"pid": True, "pid_start": 0}, run)
        me = rundir.progress_record("running", os.getpid())  # live, ours, but not a trainer
        assert not rundir.owner_alive(me, run)
    finally:
        fake.kill()


def test_a_forged_record_with_a_real_start_time_cannot_aim_cancel(lab):
    stranger = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        assert wait_for(lambda: rundir.process_start_ticks(stranger.pid) is not None, 5)
        forged = {
            "status": "running",
            "pid": stranger.pid,
            "pid_start": rundir.process_start_ticks(stranger.pid),
        }
        _fake_run(lab.runs_dir, "forged", forged)
        assert {j.name: j.status for j in lab.jobs.list(fresh=True)}["forged"] == "stopped"
        with pytest.raises(ValueError, match="not running"):
            lab.jobs.cancel("forged")
        time.sleep(0.2)
        assert stranger.poll() is None
    finally:
        stranger.kill()


def test_fifo_and_malformed_files_mark_one_run_unreadable_and_block_nothing(lab):
    runs = lab.runs_dir
    good = _fake_run(runs, "good", {"status": "done"}, metrics='{"episodes": 2, "test_success": 0.5}\n')
    fifo = runs / "fifo"
    fifo.mkdir(parents=True)
    os.mkfifo(fifo / "config.json")  # nobody ever writes to it: a blocking read would hang forever
    _fake_run(runs, "list-progress", "[1, 2, 3]")
    _fake_run(runs, "not-json", "{tor")
    _fake_run(runs, "bad-metrics", {"status": "done"}, metrics='[1]\n"x"\n{"episodes": "a"}\nnope\n')
    big = _fake_run(runs, "huge-config", {"status": "done"})
    (big / "config.json").write_bytes(b" " * (rundir.MAX_JSON_BYTES + 1))
    (runs / "escape").symlink_to(good)  # a symlinked run dir may point anywhere: not listed
    t0 = time.monotonic()
    jobs = {j.name: j for j in lab.jobs.list(fresh=True)}
    assert time.monotonic() - t0 < 5
    assert "escape" not in jobs
    assert jobs["good"].status == "done" and jobs["good"].metrics[0]["test_success"] == 0.5
    assert jobs["fifo"].status == "unreadable (config.json: not a regular file)"
    assert jobs["list-progress"].status.startswith("unreadable (progress.json: a JSON list")
    assert jobs["not-json"].status.startswith("unreadable (progress.json: not JSON")
    assert jobs["huge-config"].status.startswith("unreadable (config.json:")
    assert jobs["bad-metrics"].status == "done" and jobs["bad-metrics"].metrics == []
    # A tab's Jobs panel renders all of it, and launching still works beside it.
    s = lab.new_session(HeadlessClient(lab.server))
    try:
        s.wait_idle()
        s.jobs_panel.refresh()
        assert "good" in s.jobs_panel.status.content and "unreadable" in s.jobs_panel.status.content
        assert lab.jobs.launch(JobSpec(env="reach", goal="grip", episodes=2, extra_args=TINY_ARGS))
    finally:
        s.close()


def test_the_index_rereads_only_runs_whose_files_changed(lab, monkeypatch):
    for k in range(5):
        _fake_run(lab.runs_dir, f"run{k}", {"status": "done"}, metrics='{"episodes": 2, "test_success": 1}\n')
    lab.jobs.list(fresh=True)
    reads = []
    real = rundir.read_metrics
    monkeypatch.setattr(rundir, "read_metrics", lambda p: reads.append(p.parent.name) or real(p))
    lab.jobs.list(fresh=True)
    assert reads == []  # nothing changed: nothing read
    time.sleep(0.01)
    with open(lab.runs_dir / "run3" / "metrics.jsonl", "a") as f:
        f.write('{"episodes": 4, "test_success": 1}\n')
    jobs = {j.name: j for j in lab.jobs.list(fresh=True)}
    assert reads == ["run3"] and len(jobs["run3"].metrics) == 2


def test_names_and_logs_cannot_inject_markup():
    assert "<img" not in escape('<img src=x onerror="alert(1)">')
    assert escape("a|b*c_d`e[f]") == r"a\|b\*c\_d\`e\[f\]"
    block = code_block("before\n```\n<script>x</script>\n````\nafter")
    fence = block.splitlines()[0]
    assert set(fence) == {"`"} and len(fence) == 5 and block.endswith("\n" + fence)
    assert block.count(fence + "\n") == 1  # no line inside closes it


def test_server_assignments_do_not_retrigger_handlers_the_env_switch_loop(lab):
    s = lab.new_session(HeadlessClient(lab.server))
    try:
        s.wait_idle()
        seen = []
        on_user_update(s.ui.env_dd, seen.append)
        for _ in range(20):  # the worker sets the dropdown on every env load
            s.enqueue(cmd.LoadEnv("reach"))
            s.enqueue(cmd.LoadEnv("push"))
        s.wait_idle(timeout=120)
        assert seen == [] and s.commands.unfinished_tasks == 0
        assert s.sim.env_name == "push" and s.ui.env_dd.value == "push"
        # A browser's change is a user event, with its client.
        for cb in s.ui.env_dd._impl.update_cb:
            cb(SimpleNamespace(client=object(), target=s.ui.env_dd))
        assert seen == ["push"]
    finally:
        s.close()


def test_playback_clock():
    p = Playback()
    p.play()
    assert not p.playing  # nothing to play
    p.load(51)
    p.play()
    assert p.advance(0.2) and p.frame == 5  # 25 frames a second at speed 1
    p.speed = 4.0
    p.advance(1.0)
    assert p.frame == 50 and not p.playing  # stops on the last frame
    p.play()
    assert p.frame == 0 and p.playing  # Play at the end starts over
    assert p.step() == 1 and not p.playing
    assert p.seek(99) == 50 and p.seek(-3) == 0


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), "1e999", None, "fast", [1], 9.0, -1])
def test_numbers_from_a_client_are_checked(bad):
    with pytest.raises(ValueError, match="Speed"):
        finite_number(bad, "Speed", 0.1, 4.0)


_gui_value = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(2**62), 2**62),
    st.text(max_size=20),
    st.none(),
    st.lists(st.floats(allow_nan=True), max_size=5),
)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    values=st.lists(
        st.tuples(st.sampled_from(["env", "agent", "seed", "scrub", "speed", "goal", "click"]), _gui_value),
        max_size=6,
    )
)
def test_random_gui_values_never_break_a_tab(shared_tab, values):
    """Whatever a raw client sends to any widget, the tab keeps answering."""
    s = shared_tab
    handles = {
        "env": s.ui.env_dd,
        "agent": s.ui.agent_dd,
        "seed": s.ui.seed_num,
        "scrub": s.ui.scrub,
        "speed": s.ui.speed,
        "goal": s.ui.goal_vec,
    }
    for widget, value in values:
        if widget == "click":
            s._on_scene_click(SimpleNamespace(ray_origin=(value, 0.7, 1.0), ray_direction=(0.0, 0.0, -1.0)))
            continue
        handle = handles[widget]
        if not _client_sends(handle, value):
            continue  # viser itself drops a message it cannot cast
        for cb in handle._impl.update_cb:
            cb(SimpleNamespace(client=object(), target=handle))
        if widget == "goal":
            for cb in s.ui.set_goal_btn._impl.update_cb:
                cb(SimpleNamespace(client=object(), target=s.ui.set_goal_btn))
    s.wait_idle(timeout=60)
    assert s.worker.is_alive()
    # It still does what it is asked: this env and agent, this goal, this speed, a rollout.
    s.enqueue(cmd.LoadEnv("push", "push-objgrip-futureactual"))
    s.wait_idle(timeout=60)
    assert s.sim.env_name == "push" and s.agent_name == "push-objgrip-futureactual"
    goal = np.array([1.3, 0.75, s.sim.low[2]])  # on the table top
    s.enqueue(cmd.SetGoal(goal))
    s.enqueue(cmd.SetSpeed(4.0))
    s.enqueue(cmd.Play())
    s.wait_idle(timeout=60)
    np.testing.assert_array_equal(s.sim.goal, goal)
    assert s.rollout is not None and len(s.rollout.success) == 51
    np.testing.assert_array_equal(s.rollout.goal, goal)
    assert s.playback.speed == 4.0


def _client_sends(handle, value) -> bool:
    """Store `value` as viser's message handler does: cast to the widget's current type."""
    current = handle._impl.value
    try:
        if isinstance(current, tuple):  # a vector: an earlier message may have left it empty
            value = tuple((type(current[0]) if current else float)(v) for v in value)
        else:
            value = type(current)(value)
    except (TypeError, ValueError, OverflowError):
        return False
    handle._impl.value = value
    return True


@pytest.fixture(scope="module")
def shared_tab(tmp_path_factory, tiny_checkpoints):
    lab = Lab(port=free_port(), runs_dir=tmp_path_factory.mktemp("runs"), checkpoints_dir=tiny_checkpoints)
    s = lab.new_session(HeadlessClient(lab.server))
    s.wait_idle()
    yield s
    s.close()
    lab.stop()


def test_cancel_of_a_running_job_is_recorded_by_the_trainer(lab):
    name = lab.jobs.launch(JobSpec(env="reach", goal="grip", episodes=5000, extra_args=TINY_ARGS))
    progress = lab.runs_dir / name / "progress.json"
    assert wait_for(lambda: progress.exists(), 60)  # the trainer runs (its handler is set)
    lab.jobs.cancel(name)
    assert json.loads(progress.read_text())["status"] == "cancelled"
    assert {j.name: j.status for j in lab.jobs.list(fresh=True)}[name] == "cancelled"


def test_a_job_cancelled_before_its_trainer_started_stays_cancelled_for_the_next_server(lab):
    from app.jobs import JobManager

    name = lab.jobs.launch(JobSpec(env="reach", goal="grip", episodes=5000, extra_args=TINY_ARGS))
    lab.jobs.cancel(name)  # at once: the child is still importing, with no handler to record it
    assert {j.name: j.status for j in lab.jobs.list(fresh=True)}[name] == "cancelled"
    later = JobManager(lab.runs_dir, lab.agents)  # a restarted lab knows only the files
    assert {j.name: j.status for j in later.list(fresh=True)}[name] == "cancelled"


def test_a_second_cancel_while_the_first_saves_is_refused(lab, monkeypatch):
    """A second SIGTERM makes a trainer stop at once, from its last save: while the first
    cancel's save is under way, the lab sends none."""
    import app.jobs

    sent, stopping = [], threading.Event()

    class Saving:  # a child that takes its time to save and exit
        pid = 4242

        def poll(self):
            return None if not stopping.is_set() else 143

        def wait(self, timeout=None):
            stopping.wait(timeout)
            return 143

        def kill(self):
            stopping.set()

    (lab.runs_dir / "job").mkdir(parents=True)
    lab.jobs.procs["job"] = Saving()
    monkeypatch.setattr(app.jobs.os, "killpg", lambda pid, sig: sent.append((pid, sig)))
    first = threading.Thread(target=lab.jobs.cancel, args=("job",))
    first.start()
    assert wait_for(lambda: sent, 10)
    with pytest.raises(ValueError, match="already stopping"):
        lab.jobs.cancel("job")
    stopping.set()
    first.join(10)
    assert len(sent) == 1
