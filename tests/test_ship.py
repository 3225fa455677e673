"""`protoge ship`: a run becomes a self-contained agent, or nothing changes."""

import json
import shutil

import numpy as np
import pytest

from agent import checkpoint as ckpt
from agent import rundir
from agent import ship as shipping
from agent.evaluate import evaluate_policy
from agent.policy import load_policy
from app.agents import Agents
from app.cli import main
from tests.conftest import snapshot

NAME = "reach-grip-futureactual"


def test_a_shipped_run_is_the_checkpoint_its_curve_so_far_and_an_eval_of_those_files(run, tmp_path):
    # A live run's metrics run ahead of its last checkpoint: that line must not be shipped.
    with open(run / rundir.METRICS, "a") as f:
        f.write(json.dumps({"episodes": 10_000, "test_success": 1.0}) + "\n")
    into = tmp_path / "checkpoints"
    result = shipping.ship(run, into, episodes=3, seed=7)

    dest = into / NAME
    assert result["shipped"] == str(dest) and result["previous"] == {}
    assert sorted(p.name for p in into.iterdir()) == [NAME]  # no builder's temp left
    assert sorted(p.name for p in dest.iterdir()) == sorted(
        [ckpt.META, ckpt.WEIGHTS, rundir.CONFIG, rundir.METRICS, shipping.EVAL]
    )
    assert all(p.stat().st_mode & 0o777 == 0o644 for p in dest.iterdir())
    assert dest.stat().st_mode & 0o777 == 0o755
    assert (dest / ckpt.WEIGHTS).read_bytes() == (run / "checkpoint" / ckpt.WEIGHTS).read_bytes()
    recorded = json.loads((dest / shipping.EVAL).read_text())
    assert recorded == {k: v for k, v in result.items() if k not in ("shipped", "curve_points", "previous")}
    assert evaluate_policy(load_policy(dest), episodes=3, seed=7) == recorded
    paired = evaluate_policy(load_policy(dest), episodes=3, seed=7, per_episode=True)
    assert {k: v for k, v in paired.items() if k != "successes"} == recorded  # the same episodes
    assert len(paired["successes"]) == 3 and np.mean(paired["successes"]) == recorded["success_rate"]
    trained_episodes = ckpt.read_meta(dest)["episodes"]
    curve = rundir.read_metrics(dest / rundir.METRICS)
    assert curve == rundir.read_metrics(run / rundir.METRICS)[:-1]  # all but the line ahead of it
    assert max(m["episodes"] for m in curve) == trained_episodes and result["curve_points"] == len(curve)
    assert json.loads((dest / rundir.CONFIG).read_text()) == ckpt.read_meta(dest)["config"]
    assert ckpt.read_meta(dest)["shipped_from"] == str(run)
    assert list(Agents(tmp_path / "none", into).list()) == [NAME]


def test_an_existing_agent_stays_unless_replace_is_asked_for(run, tmp_path):
    into = tmp_path / "checkpoints"
    first = shipping.ship(run, into, episodes=2, seed=1)
    before = snapshot(into)
    with pytest.raises(shipping.ShipError, match="already holds an agent; pass --replace"):
        shipping.ship(run, into, episodes=2, seed=2)
    assert snapshot(into) == before
    second = shipping.ship(run, into, episodes=2, seed=2, replace=True)
    assert second["previous"]["seed"] == first["seed"] == 1
    assert json.loads((into / NAME / shipping.EVAL).read_text())["seed"] == 2
    assert sorted(p.name for p in into.iterdir()) == [NAME]  # the old one is gone, not set aside


def test_a_failed_evaluation_leaves_the_old_agent_and_no_temp(run, tmp_path, monkeypatch):
    into = tmp_path / "checkpoints"
    shipping.ship(run, into, episodes=2)
    before = snapshot(into)

    def broken(*args, **kwargs):
        raise RuntimeError("simulated crash mid-evaluation")

    monkeypatch.setattr(shipping, "evaluate_policy", broken)
    with pytest.raises(RuntimeError, match="simulated"):
        shipping.ship(run, into, episodes=2, replace=True)
    assert snapshot(into) == before
    assert sorted(p.name for p in into.iterdir()) == [NAME]


def test_a_crash_between_the_swaps_renames_leaves_an_agent_the_lab_and_the_next_ship_see(run, tmp_path):
    into = tmp_path / "checkpoints"
    shipping.ship(run, into, episodes=2)
    (into / NAME).rename(into / f"{NAME}.old")  # what a crash after `live -> old` leaves
    assert list(Agents(tmp_path / "none", into).list()) == [NAME]
    shutil.copytree(into / f"{NAME}.old", tmp_path / "elsewhere")
    (into / "evil.old").symlink_to(tmp_path / "elsewhere")  # a link out, not a swap's leftover
    assert list(Agents(tmp_path / "none", into).list()) == [NAME]
    with pytest.raises(ckpt.CheckpointError, match="evil: no such file or directory"):
        ckpt.resolve_checkpoint(into / "evil")  # the fallback to `.old` does not follow the link
    (into / "evil.old").unlink()
    with pytest.raises(shipping.ShipError, match=f"{NAME}.old already holds an agent"):
        shipping.ship(run, into, episodes=2)
    shipping.ship(run, into, episodes=2, replace=True)
    assert sorted(p.name for p in into.iterdir()) == [NAME]


def test_a_directory_that_is_not_an_agent_is_never_replaced(run, tmp_path):
    into = tmp_path / "checkpoints"
    (into / NAME).mkdir(parents=True)
    (into / NAME / "notes.txt").write_text("mine")
    for replace in (False, True):
        with pytest.raises(shipping.ShipError, match="holds something that is not an agent"):
            shipping.ship(run, into, episodes=2, replace=replace)
    assert (into / NAME / "notes.txt").read_text() == "mine"


def test_a_damaged_eval_json_does_not_block_its_own_repair(run, tmp_path):
    into = tmp_path / "checkpoints"
    shipping.ship(run, into, episodes=2)
    (into / NAME / shipping.EVAL).write_text("{half")
    result = shipping.ship(run, into, episodes=2, replace=True)
    assert "not JSON" in result["previous"]["unreadable"]
    assert json.loads((into / NAME / shipping.EVAL).read_text())["episodes"] == 2


def test_a_killed_ships_build_is_swept_and_a_concurrent_ship_is_refused(run, tmp_path):
    import fcntl
    import os

    into = tmp_path / "checkpoints"
    stale = into / f".{NAME}.new.abcd1234"  # what SIGKILL mid-evaluation leaves
    stale.mkdir(parents=True)
    shipping.ship(run, into, episodes=2)
    assert sorted(p.name for p in into.iterdir()) == [NAME]

    fd = os.open(into, os.O_RDONLY)  # another ship holds the directory
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        before = snapshot(into)
        with pytest.raises(shipping.ShipError, match="another `protoge ship` is writing here now"):
            shipping.ship(run, into, episodes=2, replace=True)
        assert snapshot(into) == before
    finally:
        os.close(fd)


def test_a_read_that_straddles_a_live_runs_checkpoint_swap_is_read_again(run, tmp_path, monkeypatch):
    real, calls = ckpt.read_tensor_dir, []

    def straddled(directory):
        calls.append(directory)
        if len(calls) == 1:
            raise ckpt.CheckpointError("contents do not match the SHA-256 in meta.json")
        return real(directory)

    monkeypatch.setattr(shipping.ckpt, "read_tensor_dir", straddled)
    monkeypatch.setattr(shipping, "READ_PAUSE_S", 0.0)
    shipping.ship(run, tmp_path / "checkpoints", episodes=2)
    assert len(calls) >= 2 and (tmp_path / "checkpoints" / NAME / ckpt.META).is_file()


@pytest.mark.parametrize(
    "field, value, words",
    [
        ("relabel", None, "field 'relabel' must be a str"),
        ("relabel", "her", "relabel 'her' is not one of"),
        ("episodes", float("inf"), "field 'episodes' must be a int"),
        ("config", "x", "field 'config' must be a dict"),
    ],
)
def test_a_meta_json_missing_what_shipping_reads_is_named(run, tmp_path, field, value, words, capsys):
    meta_file = run / "checkpoint" / ckpt.META
    meta = json.loads(meta_file.read_text())
    if value is None:
        del meta[field]
    else:
        meta[field] = value
    meta_file.write_text(json.dumps(meta))
    assert main(["ship", str(run), "--into", str(tmp_path / "ck"), "--episodes", "2"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {meta_file}: ") and words in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "name, words",
    [
        ("../x", "one plain file name"),
        (".hidden", "one plain file name"),
        ("reach-grip-x\n", "one plain file name"),
        ("reach-grip-x.old", "one plain file name"),
        ("push-objgrip-futureactual", "starts with 'reach-grip-'"),
    ],
)
def test_a_name_the_lab_could_not_read_back_is_refused_before_anything_is_written(run, tmp_path, name, words):
    into = tmp_path / "checkpoints"
    with pytest.raises(shipping.ShipError, match=words):
        shipping.ship(run, into, name=name, episodes=2)
    assert not into.exists()


def test_a_damaged_checkpoint_is_named_and_nothing_is_shipped(run, tmp_path):
    weights = run / "checkpoint" / ckpt.WEIGHTS
    weights.write_bytes(weights.read_bytes()[:-10])
    into = tmp_path / "checkpoints"
    with pytest.raises(ckpt.CheckpointError, match="weights.safetensors"):
        shipping.ship(run, into, episodes=2)
    assert not into.exists()


def test_a_continuation_of_the_agent_it_replaces_names_which_one_it_started_from(run, tmp_path):
    into = tmp_path / "checkpoints"
    shipping.ship(run, into, episodes=2)
    old_sha = ckpt.read_meta(into / NAME)["sha256"]
    meta = json.loads((run / "checkpoint" / ckpt.META).read_text())
    meta["config"]["extra"] = {"init": str(into / NAME)}  # as `protoge train --init checkpoints/NAME`
    (run / "checkpoint" / ckpt.META).write_text(json.dumps(meta))
    shipping.ship(run, into, episodes=2, replace=True)
    init = json.loads((into / NAME / rundir.CONFIG).read_text())["extra"]["init"]
    assert init == f"{into / NAME} (the agent shipped there before, weights sha256 {old_sha[:12]})"
    assert ckpt.read_meta(into / NAME)["config"]["extra"]["init"] == init
    # A run that recorded what it loaded names that, even if another agent was shipped since.
    loaded = {"checkpoint": str(into / NAME), "sha256": "ab" * 32}
    meta["config"]["extra"] = {"init": str(into / NAME), "init_source": loaded}
    (run / "checkpoint" / ckpt.META).write_text(json.dumps(meta))
    shipping.ship(run, into, episodes=2, replace=True)
    init = json.loads((into / NAME / rundir.CONFIG).read_text())["extra"]["init"]
    assert init == f"{into / NAME} (the agent it loaded from there, weights sha256 {'ab' * 6})"


def test_the_command_line_prints_the_result_and_refuses_in_one_line(run, tmp_path, capsys):
    into = tmp_path / "checkpoints"
    assert main(["ship", str(run), "--into", str(into), "--episodes", "2", "--seed", "5"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["shipped"] == str(into / NAME) and printed["episodes"] == 2 and printed["seed"] == 5
    assert main(["ship", str(run), "--into", str(into), "--episodes", "2"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "--replace" in err and len(err.strip().splitlines()) == 1
