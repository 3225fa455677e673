"""A run directory is someone's data: a careless flag or a second trainer must not damage it."""

import json
import os
import shutil
import threading

import pytest

from agent import checkpoint as ckpt
from agent import rundir, runstate
from agent.train import Trainer
from app.cli import main
from tests.conftest import snapshot, tiny_config


def tiny(episodes=4):
    return tiny_config(episodes=episodes)


@pytest.mark.parametrize(
    "flags, word",
    [
        (["--goal", "obj"], "--goal 'obj' would need a new run"),
        (["--seed", "3"], "--seed 3 would need a new run"),
        (["--n-envs", "4"], "--n-envs would change what it learns"),
        (["--lr-actor", "0.01"], "--lr-actor would change what it learns"),
        (["--episodes", "2"], "has trained 4 episodes already"),
        (["--out", "elsewhere"], "--out applies only to a new run"),
    ],
)
def test_resume_refuses_a_flag_that_would_change_the_run(run, flags, word, capsys):
    before = snapshot(run)
    assert main(["train", "--resume", str(run), "--no-progress", *flags]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and word in err, err
    assert snapshot(run) == before  # config.json and metrics.jsonl as they were


def test_a_new_run_into_a_run_dir_is_refused_and_points_at_resume(run, capsys):
    before = snapshot(run)
    assert main(["train", "--env", "reach", "--no-progress", "--out", str(run)]) == 2
    err = capsys.readouterr().err
    assert err == f"error: {run} already holds a run; use --resume {run} or another --out\n", err
    assert snapshot(run) == before


def test_resume_offers_init_only_where_the_networks_would_fit(run, capsys):
    # --init carries the weights over: fine for another seed, not for the paper's wider nets.
    assert main(["train", "--resume", str(run), "--no-progress", "--seed", "3"]) == 2
    assert f"--init {run} starts one from it" in capsys.readouterr().err
    assert main(["train", "--resume", str(run), "--no-progress", "--preset", "paper"]) == 2
    err = capsys.readouterr().err
    assert "--preset 'paper' would need a new run" in err and "--init" not in err, err


def test_resume_may_change_threads_and_repeat_its_own_flags(run, capsys):
    argv = [
        "train",
        "--resume",
        str(run),
        "--no-progress",
        "--threads",
        "1",
        "--env",
        "reach",
        "--goal",
        "GRIP",  # the run's own space in another spelling
    ]
    assert main([*argv, "--episodes", "6"]) == 0, capsys.readouterr().err
    assert json.loads((run / "progress.json").read_text())["episodes"] == 6


def test_a_new_run_refuses_a_directory_of_someone_elses_files(tmp_path, capsys):
    d = tmp_path / "home"
    (d / ".thesis.new.draft").mkdir(parents=True)
    (d / ".thesis.new.draft" / "ch1.tex").write_text("years of work")
    (d / "metrics.jsonl").write_text('{"episodes": 1, "test_success": 0.5}\n')
    (d / ".bashrc.tmp.orig").write_text("alias ll='ls -l'")
    before = snapshot(d)
    assert main(["train", "--env", "reach", "--goal", "grip", "--episodes", "2", "--out", str(d)]) == 2
    err = capsys.readouterr().err
    assert "holds files that are not a run's (.bashrc.tmp.orig, .thesis.new.draft)" in err, err
    assert snapshot(d) == before


def test_only_the_trainers_own_temps_are_cleaned(tmp_path):
    for name in (
        ".config.json.tmp.ab_c1234",
        ".checkpoint.new.zz9_8765",
        ".bashrc.tmp.orig",
        ".x.new.abcdefgh",
    ):
        (tmp_path / name).mkdir() if "new" in name else (tmp_path / name).write_text("")
    ckpt.remove_stale_temps(tmp_path, runstate.OWN)
    assert sorted(p.name for p in tmp_path.iterdir()) == [".bashrc.tmp.orig", ".x.new.abcdefgh"]


def test_a_second_trainer_on_a_live_run_is_refused_before_it_writes(run):
    with runstate.exclusive(run):  # the first trainer, still going: it has just logged an evaluation
        with open(run / "metrics.jsonl", "a") as f:
            f.write(json.dumps({"episodes": 6, "test_success": 1.0}) + "\n")
        before = snapshot(run)
        second = Trainer(tiny(episodes=8), run)
        second.load_resume()  # reading is fine; it must not trim the live run's metrics
        with pytest.raises(runstate.RunBusy, match="another process is training this run"):
            second.run()
        assert snapshot(run) == before


def test_a_trainer_whose_state_went_stale_while_it_waited_is_refused(run):
    late = Trainer(tiny(episodes=8), run)
    late.load_resume()  # at 4 episodes
    other = Trainer(tiny(episodes=6), run)
    other.load_resume()
    other.run()  # saved at 6 in the meantime
    before = snapshot(run)
    with pytest.raises(runstate.RunBusy, match="state is at 6 episodes, and this trainer is resumed at 4"):
        late.run()
    assert snapshot(run) == before
    with pytest.raises(runstate.RunBusy, match="a new run would overwrite one"):
        Trainer(tiny(episodes=8), run).run()  # fresh, over a run that has a resume state


def test_a_run_a_little_past_its_budget_resumes_as_done(tmp_path, capsys):
    run = tmp_path / "over"
    Trainer(tiny(episodes=3), run).run()  # 2 envs: it stops at 4, past its 3
    assert main(["train", "--resume", str(run), "--no-progress"]) == 0, capsys.readouterr().err
    assert json.loads((run / "progress.json").read_text())["episodes"] == 4
    assert f"{run} is done: 4 of 3 episodes (raise --episodes to go on)" in capsys.readouterr().err


def test_a_new_run_says_when_it_rounds_its_episodes_up_to_whole_batches(tmp_path, capsys):
    from tests.conftest import TINY_ARGS

    argv = ["train", "--env", "reach", "--goal", "grip", "--episodes", "3", "--out", str(tmp_path / "r")]
    assert main([*argv, "--no-progress", *TINY_ARGS]) == 0
    assert "trains 4 episodes: whole batches of its 2 envs (3 asked)" in capsys.readouterr().err


def test_a_new_run_without_goal_trains_in_its_envs_own_protoge_and_says_fp32_when_the_cpu_lacks_bf16(
    tmp_path, capsys, monkeypatch
):
    import agent.precision
    from tests.conftest import TINY_ARGS

    monkeypatch.setattr(agent.precision, "native_bf16", lambda device="cpu": False)
    argv = ["train", "--env", "reach", "--episodes", "2", "--out", str(tmp_path / "r"), "--no-progress"]
    assert main([*argv, *TINY_ARGS]) == 0  # objgrip, the default elsewhere, is no reach space
    config = json.loads((tmp_path / "r" / "config.json").read_text())
    assert (config["goal"], config["amp"]) == ("grip", "none")
    assert "note: the cpu preset trains in fp32 on cpu: it has no bf16 units" in capsys.readouterr().err


def test_a_config_json_with_a_wrong_type_names_the_file(run, capsys):
    cfg = json.loads((run / "config.json").read_text())
    for bad, problem in (
        (256.5, "hidden must be an integer, got 256.5"),
        (True, "hidden must be an integer, got True"),
    ):
        (run / "config.json").write_text(json.dumps({**cfg, "hidden": bad}))
        assert main(["train", "--resume", str(run), "--no-progress"]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"error: {run / 'config.json'}: not a valid config") and problem in err, err
    (run / "config.json").write_bytes(b'{"env": "\xff"}')
    assert main(["train", "--resume", str(run), "--no-progress"]) == 2
    assert f"{run / 'config.json'}: not a valid config" in capsys.readouterr().err


@pytest.mark.parametrize("n", ["0", "-3"])
def test_eval_over_no_episodes_is_refused(n, capsys):
    with pytest.raises(SystemExit) as e:
        main(["eval", "checkpoints/push-objgrip-futureactual", "--episodes", n])
    assert e.value.code == 2 and "must be at least 1" in capsys.readouterr().err


def test_eval_out_writes_what_it_prints_and_the_agent_card_reads_it(finished, tmp_path, capsys):
    from app.agent_card import EVAL

    out = tmp_path / EVAL
    assert main(["eval", str(finished), "--episodes", "2", "--seed", "7", "--out", str(out)]) == 0
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert json.loads(out.read_text()) == printed and printed["episodes"] == 2
    assert [p.name for p in tmp_path.iterdir()] == [EVAL]  # no temp left beside it


@pytest.mark.parametrize("odd", ["fifo", "symlink"])
def test_weights_that_are_not_a_regular_file_are_named_as_such_and_never_block(odd, finished, tmp_path):
    from agent.policy import load_policy

    d = tmp_path / "ckpt"
    shutil.copytree(finished / "checkpoint", d)
    weights = d / ckpt.WEIGHTS
    if odd == "fifo":
        weights.unlink()
        os.mkfifo(weights)  # nobody writes to it: a blocking open or read would hang the caller
    else:
        weights.rename(tmp_path / "elsewhere")
        weights.symlink_to(tmp_path / "elsewhere")  # a run dir's links may point anywhere
    raised: list[BaseException] = []

    def load() -> None:
        try:
            load_policy(d)
        except BaseException as e:  # noqa: BLE001 - handed to the test thread below
            raised.append(e)

    t = threading.Thread(target=load, daemon=True)
    t.start()
    t.join(5)
    assert not t.is_alive(), "reading the weights blocked"
    assert len(raised) == 1 and isinstance(raised[0], ckpt.CheckpointError), raised
    want = "not a regular file" if odd == "fifo" else "a symbolic link (not followed)"
    assert str(raised[0]) == f"{d}: {ckpt.WEIGHTS}: {want}"


def test_every_tensor_the_learner_saves_for_a_policy_is_one_the_loader_accepts(finished):
    from agent.policy import load_policy

    tensors, _ = ckpt.read_tensor_dir(finished / "checkpoint")
    assert {k.split(".")[0] for k in tensors} == {*ckpt.POLICY_PARTS, *ckpt.NORMALIZERS}
    assert load_policy(finished).critic is not None


@pytest.mark.parametrize(
    "content, finished_at_4000, far",
    [
        (None, False, "not started"),
        ("{", False, "not started"),  # being written, or damaged
        ("[1]", False, "not started"),
        ('{"status": "running", "episodes": 1704, "total_episodes": 4000}', False, "1,704 of 4,000 episodes"),
        ('{"status": "done", "episodes": 2000, "total_episodes": 2000}', False, "2,000 of 2,000 episodes"),
        ('{"status": "done", "episodes": 4000, "total_episodes": 4000}', True, "4,000 of 4,000 episodes"),
        ('{"status": "done", "episodes": true, "total_episodes": 4000}', False, "not started"),
    ],
)
def test_one_reader_says_how_far_a_run_is_whatever_its_progress_file_holds(
    tmp_path, content, finished_at_4000, far
):
    if content is not None:
        (tmp_path / rundir.PROGRESS).write_text(content)
    progress = rundir.read_progress(tmp_path)
    assert progress.finished(4000) is finished_at_4000
    assert progress.how_far() == far
    assert progress.finished() is (progress.status == rundir.DONE)


def test_the_progress_reader_does_not_block_on_a_fifo(tmp_path):
    os.mkfifo(tmp_path / rundir.PROGRESS)
    assert rundir.read_progress(tmp_path).record == {}
