"""Sweeps: spec expansion, resume-or-skip, and the same tiny grid on local and Ray."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

import app.sweep
import app.sweep_spec
from agent import rundir, runstate
from agent.labels import paper_label, parse_label
from app.cli import main
from app.plot import load_curves, plot
from app.sweep import run_sweep
from app.sweep_spec import load_spec
from tests.conftest import REPO

TINY = {
    "eval_every": 2,
    "eval_episodes": 1,
    "hidden": 16,
    "batch_size": 32,
    "n_envs": 2,
    "warmup_transitions": 100,
    "threads": 1,
}


def write_spec(tmp_path, out, seeds=(0, 1), episodes=4):
    spec = {
        "out": str(out),
        "groups": [
            {
                "env": "reach",
                "goal": "grip",
                "relabel": "futureactual",
                "seed": list(seeds),
                "preset": "cpu",
                "episodes": episodes,
                "overrides": TINY,
            }
        ],
    }
    path = tmp_path / f"spec-{out.name}.json"
    path.write_text(json.dumps(spec))
    return path


def test_spec_expands_to_the_grid(tmp_path):
    spec = {
        "out": str(tmp_path / "o"),
        "groups": [
            {
                "env": "push",
                "goal": ["obj", "objgrip", "all"],
                "relabel": ["future", "futureactual"],
                "seed": [0, 1, 2],
                "preset": "paper",
                "episodes": 10,
            },
            {
                "env": "pushandreach",
                "goal": "all",
                "relabel": "futureactual",
                "seed": 0,
                "episodes": 5,
                "init": str(tmp_path / "o" / "push-all-futureactual-s0"),  # the first group's run
            },
        ],
    }
    (tmp_path / "s.json").write_text(json.dumps(spec))
    groups = load_spec(tmp_path / "s.json")
    assert [len(g) for g in groups] == [18, 1]
    assert len({r.name for r in groups[0]}) == 18
    assert groups[1][0].name == "pushandreach-all-futureactual-s0-from-push-all-futureactual-s0"
    assert "--init" in groups[1][0].command()
    bad = dict(spec, groups=[{"env": "push", "goal": "nope", "relabel": "future", "seed": 0, "episodes": 1}])
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    with pytest.raises(ValueError, match="nope"):
        load_spec(tmp_path / "bad.json")


def test_a_larger_budget_grows_finished_runs_where_they_stopped(tmp_path):
    """Raise a spec's episodes and run it again: done runs resume, as if trained straight through."""
    grown, straight = tmp_path / "grown", tmp_path / "straight"
    run_sweep(load_spec(write_spec(tmp_path, grown, seeds=(0,), episodes=4)), "local", workers=1)
    first = (grown / "reach-grip-futureactual-s0" / "metrics.jsonl").read_text().splitlines()
    results = run_sweep(load_spec(write_spec(tmp_path, grown, seeds=(0,), episodes=8)), "local", workers=1)
    assert [r["status"] for r in results] == ["done"]
    run_sweep(load_spec(write_spec(tmp_path, straight, seeds=(0,), episodes=8)), "local", workers=1)

    def rows(out):
        text = (out / "reach-grip-futureactual-s0" / "metrics.jsonl").read_text()
        return [{k: v for k, v in json.loads(x).items() if not k.endswith("_s")} for x in text.splitlines()]

    got = rows(grown)
    assert [r["episodes"] for r in got] == [2, 4, 6, 8]
    assert (grown / "reach-grip-futureactual-s0" / "metrics.jsonl").read_text().splitlines()[:2] == first
    assert got == rows(straight)


def test_a_spec_edited_beyond_its_budget_is_refused_for_existing_runs(tmp_path):
    """--resume would go on with the run's own config: an edited override must not be ignored."""
    out = tmp_path / "edited"
    run_sweep(load_spec(write_spec(tmp_path, out, seeds=(0,), episodes=2)), "local", workers=1)
    spec = json.loads(write_spec(tmp_path, out, seeds=(0,), episodes=4).read_text())
    spec["groups"][0]["overrides"]["hidden"] = 32
    (tmp_path / "edited.json").write_text(json.dumps(spec))
    with pytest.raises(ValueError, match=r"exists with another config \(hidden: run has 16, spec 32\)"):
        load_spec(tmp_path / "edited.json")
    # How fast it computes is not what it learns: those fields may differ (the run keeps its own).
    spec["groups"][0]["overrides"].update(hidden=16, threads=2, actor_thread=True)
    (tmp_path / "edited.json").write_text(json.dumps(spec))
    assert load_spec(tmp_path / "edited.json")


def _final_metrics(out):
    return {d.name: (d / "metrics.jsonl").read_text() for d in sorted(out.iterdir()) if d.is_dir()}


def test_local_and_ray_give_the_same_runs(tmp_path):
    local_out, ray_out = tmp_path / "local", tmp_path / "ray"
    results = run_sweep(load_spec(write_spec(tmp_path, local_out)), "local", workers=2)
    assert [r["status"] for r in results] == ["done", "done"]
    again = run_sweep(load_spec(write_spec(tmp_path, local_out)), "local", workers=2)
    assert [r["status"] for r in again] == ["done (skipped)", "done (skipped)"]

    pytest.importorskip("ray")
    results = run_sweep(load_spec(write_spec(tmp_path, ray_out)), "ray", workers=2)
    assert [r["status"] for r in results] == ["done", "done"]
    a, b = _final_metrics(local_out), _final_metrics(ray_out)
    assert a.keys() == b.keys() and len(a) == 2

    def strip(text):  # wall-clock fields differ between any two runs
        rows = [json.loads(x) for x in text.splitlines()]
        return [{k: v for k, v in r.items() if not k.endswith("_s") and k != "wall_s"} for r in rows]

    for name in a:
        assert strip(a[name]) == strip(b[name])
    summary = plot(sorted(p for p in local_out.iterdir() if p.is_dir()), tmp_path / "fig.png")
    assert (tmp_path / "fig.png").stat().st_size > 1000
    assert summary["reach GRIP-fa"]["seeds"] == 2
    assert len(load_curves([local_out / "reach-grip-futureactual-s0"])["reach GRIP-fa"]) == 1


def test_paper_labels_map_one_to_one():
    assert paper_label("push", "objgrip", "futureactual") == "OBJGRIP-fa"
    assert paper_label("push", "obj", "future") == "OBJ-f"
    assert paper_label("slide", "obj", "futureactual") == "OBJ-0.05-fa"
    assert paper_label("slide", "obj-0.03", "future") == "OBJ-0.03-f"
    for env, label in (("push", "ALL-fa"), ("slide", "OBJ-0.03-fa"), ("slide", "OBJ-0.05-f")):
        space, relabel = parse_label(env, label)
        assert paper_label(env, space, relabel) == label
    with pytest.raises(ValueError, match="-fa"):
        parse_label("push", "OBJGRIP")


SPECS = sorted((Path(__file__).parent.parent / "experiments").glob("*.json"))


@pytest.mark.parametrize("spec", SPECS, ids=lambda p: p.name)
def test_every_shipped_experiment_spec_expands_to_valid_runs(spec, monkeypatch):
    # The figure commands in docs/RESULTS.md name these specs; a typo in one would only
    # surface hours into a sweep. load_spec builds (and so validates) every run's config.
    # A transfer starts from a checkpoint that exists, a run of an earlier group (load_spec
    # checks both), or a run of another shipped spec, which a fresh clone has not trained:
    # those count as present here, and nothing else does.
    real, runs = app.sweep_spec.ckpt.resolve_checkpoint, REPO / "runs"
    untrained = lambda p: p if p.is_relative_to(runs) else real(p)  # noqa: E731
    monkeypatch.setattr(app.sweep_spec.ckpt, "resolve_checkpoint", untrained)
    others = {r.run_dir for other in SPECS if other != spec for g in load_spec(other) for r in g}
    monkeypatch.setattr(app.sweep_spec.ckpt, "resolve_checkpoint", lambda p: p if p in others else real(p))
    groups = load_spec(spec)
    runs_here = [r for g in groups for r in g]
    assert runs_here and len({r.run_dir for r in runs_here}) == len(runs_here)


def test_a_spec_whose_transfer_source_is_missing_fails_on_load(tmp_path):
    group = {"env": "pushandreach", "goal": "all", "relabel": "futureactual", "seed": 0, "episodes": 5}
    spec = {"out": str(tmp_path / "o"), "groups": [{**group, "init": str(tmp_path / "nope")}]}
    (tmp_path / "s.json").write_text(json.dumps(spec))
    with pytest.raises(ValueError, match=r"group 0.*'init' .*nope.* is not a checkpoint"):
        load_spec(tmp_path / "s.json")


def test_each_seed_band_has_its_own_line_colour():
    # A one-seed configuration draws no band; the bands after it must not shift colours.
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import to_rgb

    from app.plot import draw

    x = np.array([100, 200])
    groups = {"A": [(x, np.array([0.0, 0.5]))], "B": [(x, np.array([0.1, 0.2])), (x, np.array([0.4, 0.3]))]}
    fig, ax = plt.subplots()
    summary = draw(ax, groups)
    (band,) = ax.collections
    assert tuple(band.get_facecolor()[0][:3]) == pytest.approx(to_rgb(ax.lines[1].get_color()))
    assert summary["B"]["seeds"] == 2 and summary["A"]["episodes_to_0.5"] == [200]
    # A claim like "scratch never exceeds 0.17" needs each seed's best, not only its last test.
    assert summary["B"]["best"] == [0.2, 0.4] and summary["B"]["final"] == pytest.approx([0.2, 0.3])
    plt.close(fig)


def test_relative_paths_in_a_spec_mean_the_callers_directory_for_every_child(tmp_path, monkeypatch):
    # Children run in the repository (and under Ray wherever a worker starts): a relative
    # path handed on as it is would put their runs somewhere the parent never looks.
    monkeypatch.chdir(tmp_path)
    spec = write_spec(tmp_path, Path("rel-out"), seeds=(0,))
    (run,) = load_spec(spec)[0]
    assert run.run_dir == tmp_path / "rel-out" / run.name
    command = run.command()
    assert command[command.index("--out") + 1] == str(tmp_path / "rel-out" / run.name)


def test_a_started_transfer_goes_on_when_its_source_is_gone(tmp_path):
    # Only a new run reads `init`; one with a resume state continues without it.
    import shutil

    source = tmp_path / "source"
    run_sweep(load_spec(write_spec(tmp_path, source, seeds=(0,), episodes=2)), "local", workers=1)
    (src,) = load_spec(tmp_path / "spec-source.json")[0]
    spec = json.loads(write_spec(tmp_path, tmp_path / "t", seeds=(0,), episodes=2).read_text())
    spec["groups"][0]["init"] = str(src.run_dir)
    (tmp_path / "t.json").write_text(json.dumps(spec))
    assert run_sweep(load_spec(tmp_path / "t.json"), "local", workers=1)[0]["status"] == "done"
    shutil.rmtree(source)
    spec["groups"][0]["episodes"] = 4  # grow it: a resume, which never reads the source
    (tmp_path / "t.json").write_text(json.dumps(spec))
    (grown,) = load_spec(tmp_path / "t.json")[0]
    assert "--resume" in grown.command()
    spec["groups"][0]["seed"] = 1  # a new run from the missing source is refused on load
    (tmp_path / "t.json").write_text(json.dumps(spec))
    with pytest.raises(ValueError, match="'init' .* is not a checkpoint"):
        load_spec(tmp_path / "t.json")


def test_runs_that_share_the_machine_keep_to_one_thread(tmp_path):
    """Two workers, or Ray: each run leaves the actor thread off (the cores are the runs')."""
    out = tmp_path / "shared"
    (fresh,) = load_spec(write_spec(tmp_path, out, seeds=(0,), episodes=2))[0]
    assert "--actor-thread" not in fresh.command()
    new = fresh.command(cores=1)
    assert new[new.index("--actor-thread") + 1] == "false"
    assert new.count("--threads") == 1  # the spec's own (one); no share added to it
    run_sweep([[fresh]], "local", workers=1)
    grown, beside = load_spec(write_spec(tmp_path, out, seeds=(0, 1), episodes=4))[0]
    resumed = grown.command(cores=1)
    assert "--resume" in resumed and resumed[resumed.index("--actor-thread") + 1] == "false"
    # ...and `--resume` takes it: the flag is an execution field, not a change to the run. Two
    # runs at once on two workers, so the sweep does pass it.
    assert [r["status"] for r in run_sweep([[grown, beside]], "local", workers=2)] == ["done", "done"]


def _fake_run(tmp_path, name, init=None):
    """What run_sweep reads of a run when `_run_local` is faked: its name, source and budget."""
    from types import SimpleNamespace

    return SimpleNamespace(name=name, init=init, episodes=1, run_dir=tmp_path / name, done=lambda: False)


def test_a_free_worker_takes_the_next_groups_run_but_a_transfer_waits(monkeypatch, tmp_path):
    import threading

    events, c_started = [], threading.Event()

    def fake(run, cores=None, kept=None):
        events.append(("start", run.name))
        if run.name == "a":  # still running when the second group's run starts
            assert c_started.wait(30), "the second group waited for the first"
        if run.name == "c":
            c_started.set()
        events.append(("end", run.name))
        return {"run": run.name, "status": "done", "cores": cores}

    monkeypatch.setattr(app.sweep, "_run_local", fake)
    monkeypatch.setattr(app.sweep, "machine_cores", lambda: 8)
    a, b, c = (_fake_run(tmp_path, n) for n in "abc")
    t = _fake_run(tmp_path, "t", init="runs/x/c")  # starts from a run before it
    results = run_sweep([[a, b], [c], [t]], "local", workers=2)
    assert [r["run"] for r in results] == ["a", "b", "c", "t"]  # reported in the spec's order
    assert all(r["cores"] == 4 for r in results)  # 8 cores, 2 workers
    assert events.index(("start", "t")) > max(events.index(("end", n)) for n in "abc")


def test_runs_a_stop_cut_off_go_on_before_fresh_ones_but_never_past_a_transfer(monkeypatch, tmp_path):
    started = []

    def fake(run, cores=None, kept=None):
        started.append(run.name)
        return {"run": run.name, "status": "done"}

    monkeypatch.setattr(app.sweep, "_run_local", fake)
    a, b, c, d = (_fake_run(tmp_path, n) for n in "abcd")
    t, u = _fake_run(tmp_path, "t", init="runs/x/a"), _fake_run(tmp_path, "u")
    for cut_off in (c, u):  # saved state, as a sitting's stop leaves it
        (cut_off.run_dir / rundir.RESUME).mkdir(parents=True)
    results = run_sweep([[a, b], [c, d], [t], [u]], "local", workers=1)
    assert started == ["c", "a", "b", "d", "u", "t"]  # u waits for the transfer's barrier
    assert [r["run"] for r in results] == ["a", "b", "c", "d", "t", "u"]  # reported in the spec's order


def test_a_failed_launch_starts_no_further_runs(monkeypatch, tmp_path):
    import time

    started = []

    def fake(run, cores=None, kept=None):
        started.append(run.name)
        if run.name == "a":
            raise OSError("cannot start a trainer")
        time.sleep(0.2)
        return {"run": run.name, "status": "done"}

    monkeypatch.setattr(app.sweep, "_run_local", fake)
    groups = [[_fake_run(tmp_path, n) for n in "ab"], [_fake_run(tmp_path, n) for n in "cdef"]]
    with pytest.raises(OSError, match="cannot start"):
        run_sweep(groups, "local", workers=2)
    assert len(started) <= 3, started  # a, and what the two workers had already begun


def test_a_resumed_run_whose_launch_fails_stops_the_sweep_before_the_runs_ahead_of_it(monkeypatch, tmp_path):
    import time

    started = []

    def fake(run, cores=None, kept=None):
        started.append(run.name)
        if run.name == "c":
            raise OSError("cannot start a trainer")
        time.sleep(0.2)  # the worker may begin a before the failure is seen; never b after it
        return {"run": run.name, "status": "done"}

    monkeypatch.setattr(app.sweep, "_run_local", fake)
    groups = [[_fake_run(tmp_path, n) for n in "ab"], [_fake_run(tmp_path, n) for n in "cd"]]
    (groups[1][0].run_dir / rundir.RESUME).mkdir(parents=True)  # c goes first; its launch fails
    with pytest.raises(OSError, match="cannot start"):
        run_sweep(groups, "local", workers=1)
    assert started[0] == "c" and "b" not in started, f"runs ahead of c started after its failure: {started}"


def test_each_run_shares_the_cores_with_the_runs_training_at_once():
    from app.sweep import core_share

    assert core_share(16, 16, 2) == 8  # two runs on a 16-core box: not 16 // 16
    assert core_share(2, 2, 6) == 1 and core_share(16, 2, 5) == 8
    assert core_share(2, 2, 1) is None and core_share(8, 1, 5) is None  # one at a time
    assert core_share(3, 2, 2) == 1
    assert core_share(16, 4, 3, "ray") == 1 and core_share(16, 4, 1, "ray") is None


def test_a_run_that_leaves_torch_its_default_threads_takes_its_share_of_the_cores(tmp_path):
    """Two `paper`-preset runs on two workers would each spread over every core otherwise."""

    def with_threads(out, threads):
        spec = json.loads(write_spec(tmp_path, out, seeds=(0,), episodes=2).read_text())
        spec["groups"][0]["overrides"]["threads"] = threads
        (tmp_path / f"{out.name}.json").write_text(json.dumps(spec))
        return load_spec(tmp_path / f"{out.name}.json")[0][0]

    def flags(command):
        return [command[i + 1] for i, a in enumerate(command) if a == "--threads"]

    default = with_threads(tmp_path / "default", 0)
    assert flags(default.command(cores=3))[-1] == "3" and flags(default.command()) == ["0"]
    assert flags(with_threads(tmp_path / "own", 2).command(cores=3)) == ["2"]  # its own stays
    paper = dataclasses.replace(default, preset="paper", overrides={})
    assert flags(paper.command(cores=2)) == ["2"] and flags(paper.command()) == []
    run_sweep([[default]], "local", workers=1)
    # As an earlier sweep on more cores leaves it: its config.json says 8, the spec still 0.
    config = json.loads((default.run_dir / rundir.CONFIG).read_text())
    (default.run_dir / rundir.CONFIG).write_text(json.dumps({**config, "threads": 8}))
    grown = dataclasses.replace(default, episodes=4)
    assert flags(grown.command(cores=2))[-1] == "2" and flags(grown.command())[-1] == "0"
    assert run_sweep([[grown]], "local", workers=1)[0]["status"] == "done"  # --resume takes it
    assert json.loads((default.run_dir / rundir.CONFIG).read_text())["threads"] == 0


def test_the_shared_flag_wins_over_a_specs_own_override(tmp_path):
    spec = json.loads(write_spec(tmp_path, tmp_path / "o", seeds=(0,), episodes=2).read_text())
    spec["groups"][0]["overrides"]["actor_thread"] = True
    (tmp_path / "o.json").write_text(json.dumps(spec))
    ((run,),) = load_spec(tmp_path / "o.json")
    command = run.command(cores=1)
    flags = [command[i + 1] for i, a in enumerate(command) if a == "--actor-thread"]
    assert flags[-1] == "false"  # argparse takes the last


def test_status_says_where_each_run_stands_and_starts_nothing(tmp_path):
    from app.sweep import status_lines

    out = tmp_path / "o"
    groups = load_spec(write_spec(tmp_path, out, seeds=(0, 1, 2, 3, 4), episodes=4))
    states = {0: ("done", 4), 1: ("cancelled", 2), 2: ("running", 2), 3: ("failed", 2)}
    for seed, (status, episodes) in states.items():
        run = groups[0][seed]
        d = run.run_dir
        (d / "resume").mkdir(parents=True)
        runstate.write_config(d, run.config())
        # seed 2's process is gone (a pid no process has): a killed run still says "running"
        progress = {"status": status, "episodes": episodes, "pid": 2**22 + 1, "pid_start": 1}
        (d / "progress.json").write_text(json.dumps(progress))
        evals = [{"episodes": e, "test_success": 0.25, "wall_s": 10.0 * e} for e in (episodes - 1, episodes)]
        (d / "metrics.jsonl").write_text("".join(json.dumps(m) + "\n" for m in evals))  # 0.1 episodes/s
    lines = status_lines(groups)
    got = {line.split()[0]: line.split()[1:3] for line in lines[1:-1]}
    assert got == {
        "reach-grip-futureactual-s0": ["done", "4"],
        "reach-grip-futureactual-s1": ["stopped", "2"],
        "reach-grip-futureactual-s2": ["stopped", "2"],
        "reach-grip-futureactual-s3": ["failed", "2"],
        "reach-grip-futureactual-s4": ["not", "started"],
    }
    assert lines[1].split()[-2:] == ["0.25", "-"]  # done: no time left
    assert lines[2].endswith("0.25  20 s")  # stopped at 2 of 4, at 0.1 episodes/s
    assert lines[-2].split()[-2:] == ["-", "-"]  # not started: no test, no pace
    # none running: the rest priced one run at a time at the measured mean pace, 10 episodes at 0.1/s
    assert lines[-1] == (
        "1 of 5 runs done; 10 episodes to go, "
        "about 2 min at one run at a time at the runs' mean pace (6 episodes/min)"
    )
    assert not (out / "reach-grip-futureactual-s4").exists()
    assert main(["sweep", str(write_spec(tmp_path, out, seeds=(0, 1, 2, 3, 4), episodes=4)), "--status"]) == 0


def test_the_time_left_is_priced_at_the_running_runs_summed_pace():
    from app.sweep import sweep_eta

    rows = [
        {"state": "running", "pace": 1.0, "episodes": 0, "of": 5400},
        {"state": "running", "pace": 0.5, "episodes": 0, "of": 5400},
        {"state": "stopped", "pace": 0.01, "episodes": 0, "of": 5400},  # not part of the present throughput
        {"state": "not started", "pace": None, "episodes": 0, "of": 0},
    ]
    assert sweep_eta(rows, 16200) == ", about 3.0 h at the pace of the 2 running runs (90 episodes/min)"
    # The last runs of a queue: the slow one's 5,400 episodes at 0.5 a second set the end, not the sum.
    assert sweep_eta(rows[:2], 10800) == ", about 3.0 h at the pace of the 2 running runs (90 episodes/min)"
    assert sweep_eta(rows, 0) == ""
    # A run too new to have a pace runs at the others' mean (here 1.0), not at none: the queue's
    # two workers are still two (10,800 episodes at 2.0 a second).
    fresh = [rows[0], {"state": "running", "pace": None, "episodes": 0, "of": 5400}]
    assert sweep_eta(fresh, 10800) == ", about 1.5 h at the pace of the 2 running runs (120 episodes/min)"
    assert sweep_eta([{"state": "not started", "pace": None}], 10) == ""


def test_pace_is_measured_on_the_runs_own_wall_time_over_its_last_evaluations():
    evals = [
        {"episodes": e, "test_success": 0.0, "wall_s": w} for e, w in [(0, 0.0), (100, 1000.0), (200, 1100.0)]
    ]
    assert rundir.pace(evals) == 200 / 1100.0
    assert rundir.pace(evals, points=2) == 1.0  # the last two only: a run that sped up
    assert rundir.pace(evals[:1]) is None
    assert rundir.pace([{"episodes": 5, "test_success": 0.0}, {"episodes": 6, "test_success": 0.0}]) is None
    assert rundir.pace([dict(evals[1]), dict(evals[1])]) is None  # no time passed: no estimate
    now = {"status": "running", "episodes": 150, "wall_s": 1100.0}  # progress.json, after every batch
    assert rundir.pace(evals[:2], now, points=1) == 0.5  # one evaluation and now
    assert rundir.pace([], now) is None  # from episode 0 the warm-up would count: no estimate
    assert [rundir.duration(s) for s in (40, 720, 12600)] == ["40 s", "12 min", "3.5 h"]


def test_several_specs_run_as_one_queue_checked_before_anything_starts(tmp_path, capsys):
    first, second = (
        write_spec(tmp_path, tmp_path / "a", seeds=(0,), episodes=2),
        write_spec(tmp_path, tmp_path / "b", seeds=(1,), episodes=2),
    )
    broken = tmp_path / "broken.json"
    broken.write_text(json.dumps({"out": str(tmp_path / "c"), "groups": [{"env": "pusj"}]}))
    assert main(["sweep", str(first), str(broken)]) == 2  # the last spec's typo, before any run
    assert "broken.json" in capsys.readouterr().err and not (tmp_path / "a").exists()
    with pytest.raises(ValueError, match="appears twice in the queue"):
        app.sweep_spec.load_specs([first, first])
    assert main(["sweep", str(first), str(second), "--workers", "1"]) == 0
    assert [
        rundir.read_progress(d).finished(2)
        for d in (tmp_path / "a/reach-grip-futureactual-s0", tmp_path / "b/reach-grip-futureactual-s1")
    ] == [True, True]
    capsys.readouterr()  # the sweep's own report
    assert main(["sweep", str(first), str(second), "--status"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[-1] == "2 of 2 runs done; 0 episodes to go"
    assert [line.split()[0] for line in lines[1:-1]] == [
        "a/reach-grip-futureactual-s0",
        "b/reach-grip-futureactual-s1",
    ]


def test_a_label_names_the_precision_only_where_runs_of_one_configuration_differ_in_it(tmp_path):
    def run(name, amp, preset="cpu"):
        d = tmp_path / name
        d.mkdir()
        config = {"env": "push", "goal": "objgrip", "relabel": "futureactual", "preset": preset, "amp": amp}
        (d / "config.json").write_text(json.dumps(config))
        (d / "metrics.jsonl").write_text(json.dumps({"episodes": 100, "test_success": 0.5}) + "\n")
        return d

    bf16, fp32, fp32_b = run("a", "bf16"), run("b", "none"), run("c", "none")
    # The cpu preset's precision follows the machine: two fp32 seeds are one curve wherever drawn.
    assert set(load_curves([fp32, fp32_b])) == {"push OBJGRIP-fa"}
    assert set(load_curves([bf16])) == {"push OBJGRIP-fa"}
    mixed = load_curves([bf16, fp32, fp32_b])
    assert {k: len(v) for k, v in mixed.items()} == {
        "push OBJGRIP-fa [amp=bf16]": 1,
        "push OBJGRIP-fa [amp=none]": 2,
    }


def test_a_run_whose_dir_is_gone_but_whose_finished_curve_is_kept_is_not_trained_again(tmp_path, monkeypatch):
    out = tmp_path / "panel"
    ((first, second),) = load_spec(write_spec(tmp_path, out))
    kept = tmp_path / "curves"

    def keep(run, **changes):  # what bench/figures.py leaves: config, curve, progress
        d = app.sweep_spec.kept_curve(run, kept)
        d.mkdir(parents=True)
        (d / rundir.CONFIG).write_text(json.dumps({**run.config().to_json(), **changes}))
        (d / rundir.METRICS).write_text(json.dumps({"episodes": 4, "test_success": 1.0}) + "\n")
        (d / rundir.PROGRESS).write_text(json.dumps({"status": "done", "episodes": 4, "total_episodes": 4}))

    keep(first)
    keep(second, gamma=0.9)  # another config (a spec edited since): not this run
    assert app.sweep_spec.kept_done(first, kept) and not app.sweep_spec.kept_done(second, kept)
    assert not app.sweep_spec.kept_done(first, None)  # only when asked
    lines = app.sweep.status_lines([[first, second]], kept)
    assert "done (kept)" in lines[1] and "not started" in lines[2]
    assert lines[-1].startswith("1 of 2 runs done; 4 episodes to go")

    launched = []

    class Launched:  # a child that trains at once and exits 0
        def __init__(self, cmd, **kw):
            launched.append(cmd)
            self.pid = 0

        def wait(self):
            return 0

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False

    monkeypatch.setattr(app.sweep.subprocess, "Popen", Launched)
    results = run_sweep([[first, second]], "local", workers=1, kept=kept)
    assert results[0]["status"].startswith("done (skipped: curve kept in")
    assert len(launched) == 1 and str(second.run_dir) in launched[0]

    first.run_dir.mkdir(parents=True)  # a run dir that holds anything wins: it may be growing
    (first.run_dir / rundir.PROGRESS).write_text(json.dumps({"status": "running", "episodes": 2}))
    assert not app.sweep_spec.kept_done(first, kept)


def test_a_run_begun_in_bf16_elsewhere_goes_on_here_unless_the_spec_names_a_precision(tmp_path, monkeypatch):
    import agent.precision

    monkeypatch.setattr(agent.precision, "native_bf16", lambda device="cpu": False)  # this box: fp32
    out = tmp_path / "moved"
    ((run,),) = load_spec(write_spec(tmp_path, out, seeds=(0,)))
    assert run.config().amp == "none"
    run.run_dir.mkdir(parents=True)  # as an AMX machine left it: bf16, with its resume state
    (run.run_dir / rundir.CONFIG).write_text(json.dumps({**run.config().to_json(), "amp": "bf16"}))
    (run.run_dir / rundir.RESUME).mkdir()
    ((again,),) = load_spec(write_spec(tmp_path, out, seeds=(0,)))  # checked: no refusal
    assert again.precision_free

    spec = json.loads(write_spec(tmp_path, out, seeds=(0,)).read_text())
    spec["groups"][0]["overrides"]["amp"] = "none"  # asked for by name: the run is not that
    (tmp_path / "named.json").write_text(json.dumps(spec))
    with pytest.raises(ValueError, match=r"amp: run has 'bf16', spec 'none'"):
        load_spec(tmp_path / "named.json")


def _curve_run(root, name, metrics, **config):
    d = root / name
    d.mkdir()
    base = {"env": "push", "goal": "objgrip", "relabel": "futureactual", "preset": "cpu", "amp": "none"}
    (d / "config.json").write_text(json.dumps({**base, **config}))
    (d / "metrics.jsonl").write_text(
        "".join(json.dumps({"episodes": e, "test_success": y}) + "\n" for e, y in metrics)
    )
    return d


def test_seeds_are_averaged_at_equal_episodes_not_at_equal_positions(tmp_path):
    # One run tested every 100 episodes to 400, one (still training) every 200 to 200.
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from app.plot import draw

    every_100 = _curve_run(tmp_path, "a", [(100, 0.1), (200, 0.2), (300, 0.3), (400, 0.4)], seed=0)
    every_200 = _curve_run(tmp_path, "b", [(200, 0.6)], seed=1)
    fig, ax = plt.subplots()
    summary = draw(ax, load_curves([every_100, every_200]))
    (line,) = ax.lines
    np.testing.assert_allclose(line.get_xdata(), [200])
    np.testing.assert_allclose(line.get_ydata(), [0.4])  # (0.2 + 0.6) / 2, not (0.1 + 0.6) / 2
    assert line.get_label() == "push OBJGRIP-fa (2 seeds, to 200 episodes)"
    assert summary["push OBJGRIP-fa"]["drawn_to"] == 200 and summary["push OBJGRIP-fa"]["final"] == [0.4, 0.6]
    plt.close(fig)
    odd = _curve_run(tmp_path, "c", [(150, 0.5)], seed=2)
    with pytest.raises(ValueError, match="share no evaluated episode count"):
        draw(plt.subplots()[1], load_curves([every_100, odd]))
    plt.close("all")


def test_runs_that_differ_in_what_they_learn_are_two_curves_named_by_that(tmp_path):
    points = [(100, 0.5)]
    cpu0 = _curve_run(tmp_path, "cpu0", points, seed=0, hidden=256, batch_size=1024)
    cpu1 = _curve_run(tmp_path, "cpu1", points, seed=1, hidden=256, batch_size=1024, threads=2)
    paper0 = _curve_run(tmp_path, "paper0", points, seed=0, preset="paper", hidden=512, batch_size=1000)
    # The preset explains the widths, so the label names the preset alone; threads make no new curve.
    assert {k: len(v) for k, v in load_curves([cpu0, cpu1, paper0]).items()} == {
        "push OBJGRIP-fa [preset=cpu]": 2,
        "push OBJGRIP-fa [preset=paper]": 1,
    }
    wide = _curve_run(tmp_path, "wide", points, seed=2, hidden=512, batch_size=1024)
    assert set(load_curves([cpu0, wide])) == {"push OBJGRIP-fa [hidden=256]", "push OBJGRIP-fa [hidden=512]"}
    # A run written before goal names had one spelling is the same curve.
    shouted = _curve_run(tmp_path, "shouted", points, seed=3, goal="OBJGRIP", hidden=256, batch_size=1024)
    assert {k: len(v) for k, v in load_curves([cpu0, shouted]).items()} == {"push OBJGRIP-fa": 2}


def test_one_seed_passed_twice_is_refused_rather_than_counted_twice(tmp_path):
    run = _curve_run(tmp_path, "run", [(100, 0.5)], seed=0)
    copy = _curve_run(tmp_path, "shipped-copy", [(100, 0.5)], seed=0)
    with pytest.raises(ValueError, match="are both seed 0 of push OBJGRIP-fa"):
        load_curves([run, copy])


def test_a_run_that_dies_before_training_is_failed_with_its_log_named(tmp_path, monkeypatch):
    import sys

    ((run,),) = load_spec(write_spec(tmp_path, tmp_path / "out", seeds=(0,)))
    monkeypatch.setattr(
        app.sweep_spec.RunSpec, "command", lambda self, cores=None: [sys.executable, "-c", "exit(3)"]
    )
    (result,) = run_sweep([[run]], workers=1)
    log = tmp_path / "out" / f"{run.name}.log"
    assert result["status"] == f"failed (exit 3; see {log})"
    assert app.sweep.run_status(run)["state"] == "failed"  # not "not started"
    assert "exited 3 before training began" in rundir.read_progress(run.run_dir).record["error"]
    runstate.check_fresh(run.run_dir)  # rerunning the sweep starts it anew there


def test_a_spec_naming_a_device_this_machine_lacks_fails_before_any_run(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr("torch.cuda.is_available", lambda: False)
    spec = json.loads(write_spec(tmp_path, tmp_path / "out").read_text())
    spec["groups"][0]["overrides"]["device"] = "cuda"
    (tmp_path / "gpu.json").write_text(json.dumps(spec))
    load_spec(tmp_path / "gpu.json")  # a spec may name a GPU that a Ray cluster's nodes have
    assert main(["sweep", str(tmp_path / "gpu.json")]) == 2  # but a local pool runs here
    err = capsys.readouterr().err
    assert (
        err.startswith("error: reach-grip-futureactual-s0: device 'cuda'")
        and "is_available() is False" in err
    )
    assert not (tmp_path / "out").exists()


def test_status_shows_a_panel_whose_transfer_sources_are_not_trained_yet(tmp_path, capsys):
    spec = json.loads(write_spec(tmp_path, tmp_path / "out", seeds=(0,)).read_text())
    spec["groups"][0]["init"] = str(tmp_path / "source-not-trained")
    (tmp_path / "transfer.json").write_text(json.dumps(spec))
    assert main(["sweep", str(tmp_path / "transfer.json"), "--status"]) == 0
    assert "not started" in capsys.readouterr().out
    assert main(["sweep", str(tmp_path / "transfer.json")]) == 2  # running it still checks the source
    assert "queue that spec first" in capsys.readouterr().err


def test_a_field_missing_from_an_old_config_or_an_integer_float_is_no_new_curve(tmp_path):
    points = [(100, 0.5)]
    full = _curve_run(tmp_path, "full", points, seed=0, overlap=False, transitions_per_update=2.0)
    old = _curve_run(tmp_path, "old", points, seed=1)  # written before overlap (and the rest) existed
    typed = _curve_run(tmp_path, "typed", points, seed=2, transitions_per_update=2)  # a spec's integer
    no_preset = _curve_run(tmp_path, "bare", points, seed=3, preset="paper")
    assert {k: len(v) for k, v in load_curves([full, old, typed]).items()} == {"push OBJGRIP-fa": 3}
    bare = tmp_path / "bare" / "config.json"  # a config with no preset is the paper's, as run_label reads it
    bare.write_text(json.dumps({k: v for k, v in json.loads(bare.read_text()).items() if k != "preset"}))
    assert set(load_curves([full, no_preset])) == {
        "push OBJGRIP-fa [preset=cpu]",
        "push OBJGRIP-fa [preset=paper]",
    }


def test_transfers_of_one_seed_from_two_agents_are_told_apart_in_the_refusal(tmp_path):
    a = _curve_run(tmp_path, "a", [(100, 0.5)], seed=4, env="pushandreach", extra={"init": "runs/src-s0"})
    b = _curve_run(tmp_path, "b", [(100, 0.5)], seed=4, env="pushandreach", extra={"init": "runs/src-s1"})
    with pytest.raises(ValueError, match="start from different agents \\(runs/src-s1, runs/src-s0\\)"):
        load_curves([a, b])


def test_an_early_failure_is_recorded_only_for_a_run_dir_the_launch_made(tmp_path, monkeypatch):
    import sys

    ((first, second, third),) = load_spec(write_spec(tmp_path, tmp_path / "out", seeds=(0, 1, 2)))
    ends = {first.name: "exit(3)", second.name: "exit(3)", third.name: "import os; os.kill(os.getpid(), 9)"}
    monkeypatch.setattr(
        app.sweep_spec.RunSpec, "command", lambda self, cores=None: [sys.executable, "-c", ends[self.name]]
    )
    second.run_dir.mkdir(parents=True)
    (second.run_dir / rundir.PROGRESS).write_text("{damaged")  # someone's record, unreadable: left alone
    results = run_sweep([[first, second, third]], workers=1)
    assert [r["status"].split(";")[0] for r in results] == [
        "failed (exit 3",
        "failed (exit 3",
        "failed (exit -9",
    ]
    assert rundir.read_progress(first.run_dir).status == rundir.FAILED
    assert (second.run_dir / rundir.PROGRESS).read_text() == "{damaged"
    assert not third.run_dir.exists()  # a signal is a stop: nothing says it failed


def test_the_device_check_skips_runs_that_will_not_train(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr("torch.cuda.is_available", lambda: False)
    spec = json.loads(write_spec(tmp_path, tmp_path / "out", seeds=(0,)).read_text())
    spec["groups"][0]["overrides"]["device"] = "cuda"
    (tmp_path / "gpu.json").write_text(json.dumps(spec))
    ((run,),) = load_spec(tmp_path / "gpu.json")
    run.run_dir.mkdir(parents=True)  # finished on a GPU machine, looked at here
    (run.run_dir / rundir.PROGRESS).write_text(
        json.dumps({"status": "done", "episodes": 4, "total_episodes": 4})
    )
    app.sweep.check_devices([[run]])  # nothing to train: no refusal


def test_a_run_dir_named_in_an_old_goal_spelling_is_pointed_out_not_retrained(tmp_path, finished):
    import shutil

    spec = json.loads(write_spec(tmp_path, tmp_path / "out", seeds=(0,)).read_text())
    spec["groups"][0]["goal"] = "GRIP"
    (tmp_path / "shout.json").write_text(json.dumps(spec))
    shutil.copytree(
        finished, tmp_path / "out" / "reach-GRIP-futureactual-s0"
    )  # as an earlier version named it
    with pytest.raises(ValueError, match="rename it to continue it \\(mv .*reach-GRIP-futureactual-s0 "):
        load_spec(tmp_path / "shout.json")
