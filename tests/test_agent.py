"""Training loop, checkpoints, resume and load_policy on real (small) Fetch runs."""

import json

import numpy as np
import pytest
import torch

from agent import runstate
from agent.checkpoint import WEIGHTS, CheckpointError, read_meta
from agent.config import cpu
from agent.envs import make_env
from agent.evaluate import evaluate_policy
from agent.goals import goal_space
from agent.policy import load_policy
from agent.train import Cancelled, Trainer


def tiny(env="reach", goal="grip", **kw):
    base = dict(
        goal=goal,
        n_envs=2,
        hidden=32,
        batch_size=64,
        episodes=8,
        eval_every=4,
        eval_episodes=2,
        warmup_transitions=100,
        amp="none",
        threads=1,
    )
    return cpu(env, **{**base, **kw})


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("run")
    Trainer(tiny("push", "objgrip"), run).run()
    return run


def test_run_directory_layout(trained_run):
    assert (trained_run / "config.json").is_file()
    lines = [json.loads(x) for x in (trained_run / "metrics.jsonl").read_text().splitlines()]
    assert [m["episodes"] for m in lines] == [4, 8]
    for key in ("env_steps", "updates", "wall_s", "test_success", "train_success", "critic_loss"):
        assert key in lines[-1]
    meta = json.loads((trained_run / "checkpoint" / "meta.json").read_text())
    assert meta["env"] == "push" and meta["goal_space"] == "objgrip"
    assert "torch" in meta["versions"]
    assert not list(trained_run.rglob("*.pt")) and not list(trained_run.rglob("*.pkl"))


def test_checkpoint_round_trip_gives_the_same_actions(trained_run):
    cfg = tiny("push", "objgrip")
    policy = load_policy(trained_run)
    env = make_env("push")
    obs, _ = env.reset(seed=5)
    # The policy applies the Protoge itself: the trainer's agent sees the fine goal.
    t2 = Trainer(cfg, trained_run)
    t2.load_resume()
    fine_goal = t2.space.protoge(obs["desired_goal"])
    a_agent = t2.agent.act(obs["observation"][None], fine_goal[None])[0]
    np.testing.assert_array_equal(policy(obs), a_agent)  # one acting path (agent.acting)
    batched = {k: np.stack([obs[k], obs[k]]) for k in ("observation", "desired_goal")}
    assert policy(batched).shape == (2, 4)
    # It drives the unmodified gymnasium env directly, acting as the trainer's agent does.
    for _ in range(3):
        obs, *_ = env.step(policy(obs))
        a_agent = t2.agent.act(obs["observation"][None], t2.space.protoge(obs["desired_goal"])[None])[0]
        np.testing.assert_array_equal(policy(obs), a_agent)


@pytest.mark.parametrize(
    ("overlap", "amp", "actor_thread"),
    [(False, "none", False), (True, "none", False), (False, "bf16", False), (False, "bf16", True)],
)
def test_resume_equals_an_uninterrupted_run(tmp_path, overlap, amp, actor_thread):
    # bf16 also checks that the learner's bf16 weight copies follow the loaded checkpoint;
    # the actor thread, that its copy of the critic is taken from the loaded one.
    kw = dict(overlap=overlap, amp=amp, actor_thread=actor_thread)
    straight = Trainer(tiny(episodes=12, **kw), tmp_path / "a")
    straight.run()
    first = Trainer(tiny(episodes=4, **kw), tmp_path / "b")
    first.run()
    second = Trainer(tiny(episodes=12, **kw), tmp_path / "b")
    second.load_resume()
    assert second.episodes == 4 and second.agent.updates == first.agent.updates
    second.run()
    for p, q in zip(straight.agent.actor.parameters(), second.agent.actor.parameters(), strict=True):
        torch.testing.assert_close(p, q, rtol=0, atol=0)
    for p, q in zip(
        straight.agent.critic_target.parameters(), second.agent.critic_target.parameters(), strict=True
    ):
        torch.testing.assert_close(p, q, rtol=0, atol=0)
    a = [json.loads(x) for x in (tmp_path / "a" / "metrics.jsonl").read_text().splitlines()]
    b = [json.loads(x) for x in (tmp_path / "b" / "metrics.jsonl").read_text().splitlines()]
    assert [m["test_success"] for m in a] == [m["test_success"] for m in b]
    assert [m["critic_loss"] for m in a] == [m["critic_loss"] for m in b]


@pytest.mark.parametrize(
    ("amp", "actor_thread", "overlap"), [("none", False, False), ("bf16", True, False), ("none", False, True)]
)
def test_a_stop_between_evaluations_resumes_as_if_it_had_not_stopped(tmp_path, amp, actor_thread, overlap):
    """A cancel saves at the end of the batch of episodes under way, with the update metrics
    since the last evaluation: the resumed run's next line averages the same values."""
    kw = dict(amp=amp, actor_thread=actor_thread, overlap=overlap, episodes=12, eval_every=4)
    straight = Trainer(tiny(**kw), tmp_path / "a")
    straight.run()

    def stop_at_6(t, last):
        if t.episodes == 6:  # mid-interval: the last evaluation was at 4, the next is at 8
            t.stop_requested = True

    first = Trainer(tiny(**kw), tmp_path / "b")
    with pytest.raises(Cancelled, match="saved at 6 episodes"):
        first.run(stop_at_6)
    assert json.loads((tmp_path / "b" / "progress.json").read_text())["status"] == "cancelled"
    second = Trainer(tiny(**kw), tmp_path / "b")
    second.load_resume()
    assert second.episodes == 6 and second.agent.updates == first.agent.updates and second.pending
    second.run()
    for p, q in zip(straight.agent.actor.parameters(), second.agent.actor.parameters(), strict=True):
        torch.testing.assert_close(p, q, rtol=0, atol=0)

    def lines(d):
        text = (tmp_path / d / "metrics.jsonl").read_text()
        return [[(k, v) for k, v in json.loads(x).items() if not k.endswith("_s")] for x in text.splitlines()]

    assert lines("a") == lines("b")  # losses and reached shares included, to the last digit and in order


def test_a_stop_saves_nothing_diverged_and_nothing_twice(tmp_path):
    from agent.train import TrainingError

    t = Trainer(tiny(episodes=12, eval_every=4), tmp_path / "r")
    saves = []
    save = t.save
    t.save = lambda *a: saves.append(t.episodes) or save(*a)

    def stop_at_4(t, last):  # just evaluated and saved: the stop writes nothing more
        t.stop_requested = t.episodes == 4

    with pytest.raises(Cancelled):
        t.run(stop_at_4)
    assert saves == [4]
    t = Trainer(tiny(episodes=12, eval_every=4), tmp_path / "r")
    t.load_resume()
    t.save = lambda *a: saves.append(t.episodes) or save(*a)
    update = t.agent.update
    t.agent.update = lambda batch: {**update(batch), "critic_loss": torch.tensor(float("nan"))}
    with pytest.raises(TrainingError, match="critic_loss became nan"):
        t.run(lambda t, last: setattr(t, "stop_requested", t.episodes == 6))  # diverged by then
    assert saves == [4]  # the state on disk is still the last good one
    assert runstate.resume_episodes(tmp_path / "r") == 4


def test_overlap_keeps_the_update_ratio_and_the_buffer(tmp_path):
    """The collector thread changes who acts, never how much is learned or from what."""
    runs = {}
    for overlap in (False, True):
        t = Trainer(tiny(episodes=12, transitions_per_update=3.0, overlap=overlap), tmp_path / str(overlap))
        t.run()
        runs[overlap] = t
    seq, ovl = runs[False], runs[True]
    assert ovl.env_steps == seq.env_steps == 12 * 50
    # 100 warm-up transitions learn nothing; the rest pay one step per 3 transitions.
    assert ovl.agent.updates == seq.agent.updates == (12 * 50 - 100) // 3
    assert ovl.buffer.size == seq.buffer.size == 12
    # Same episode starts and goals: only the behaviour policy's lag differs.
    np.testing.assert_array_equal(ovl.buffer.dg, seq.buffer.dg)
    np.testing.assert_array_equal(ovl.buffer.obs[:, 0], seq.buffer.obs[:, 0])


def _copy_checkpoint(src, dst):
    import shutil

    shutil.copytree(src / "checkpoint", dst)
    return dst


def _refused(path, file, problem):
    """Loading `path` raises a CheckpointError that names `file` first, then `problem`."""
    with pytest.raises(CheckpointError) as e:
        load_policy(path)
    message = str(e.value)
    assert message.startswith(f"{file}: ") and problem in message, message


def test_corrupt_checkpoints_are_refused(trained_run, tmp_path):
    sha = "contents do not match the SHA-256 in meta.json"
    d = _copy_checkpoint(trained_run, tmp_path / "truncated")
    data = (d / WEIGHTS).read_bytes()
    (d / WEIGHTS).write_bytes(data[: len(data) // 2])
    _refused(d, d / WEIGHTS, sha)

    d = _copy_checkpoint(trained_run, tmp_path / "flipped")
    data = bytearray((d / WEIGHTS).read_bytes())
    data[len(data) // 2] ^= 0x01
    (d / WEIGHTS).write_bytes(bytes(data))
    _refused(d, d / WEIGHTS, sha)

    d = _copy_checkpoint(trained_run, tmp_path / "badjson")
    (d / "meta.json").write_text("{not json")
    _refused(d, d / "meta.json", "not valid JSON (JSONDecodeError)")

    d = _copy_checkpoint(trained_run, tmp_path / "foreign")
    (d / "meta.json").write_text(json.dumps({"format": "something-else"}))
    _refused(d, d / "meta.json", "not a ProtoGE checkpoint (format must be 'protoge-checkpoint/1')")

    d = _copy_checkpoint(trained_run, tmp_path / "wrongenv")
    meta = json.loads((d / "meta.json").read_text())
    meta["env"] = "reach"
    (d / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError) as no_such_space:  # Reach has no OBJGRIP: goal_space says so
        goal_space("reach", "objgrip")
    _refused(d, d / "meta.json", str(no_such_space.value))

    _refused(tmp_path / "missing", tmp_path / "missing", "no such file or directory")
    (tmp_path / "empty").mkdir()
    empty = tmp_path / "empty"
    _refused(empty, empty, "not a checkpoint (expected meta.json and weights.safetensors")


def test_transfer_init_checks_goal_dims_and_records_what_it_loaded(trained_run, tmp_path):
    t = Trainer(tiny("pushandreach", "objgrip", episodes=2, eval_every=2), tmp_path / "t", init=trained_run)
    p = load_policy(trained_run)
    for a, b in zip(t.agent.actor.parameters(), p.actor.parameters(), strict=True):
        torch.testing.assert_close(a, b)
    # The run keeps what it loaded: the path may hold another agent by the time anyone asks.
    t.run()
    source = read_meta(trained_run / "checkpoint")
    loaded = json.loads((tmp_path / "t" / "config.json").read_text())["extra"]["init_source"]
    assert loaded == {
        "checkpoint": str(trained_run / "checkpoint"),
        **{k: source[k] for k in ("env", "goal_space", "episodes", "env_steps", "sha256")},
    }
    assert read_meta(tmp_path / "t" / "checkpoint")["config"]["extra"]["init_source"] == loaded
    with pytest.raises(CheckpointError) as e:
        Trainer(tiny("reach", "grip"), tmp_path / "u", init=trained_run)
    assert str(e.value) == (
        f"{trained_run / 'checkpoint'}: trained on push/objgrip (goal_dim 6), "
        "which cannot start reach/grip (goal_dim 3)"
    )


def test_reach_learns(tmp_path):
    """Behaviour test: FetchReach to >= 0.9 coarse success on a small fixed budget."""
    cfg = cpu(
        "reach",
        goal="grip",
        relabel="futureactual",
        seed=0,
        n_envs=4,
        hidden=128,
        batch_size=256,
        episodes=100,
        eval_every=100,
        eval_episodes=10,
        warmup_transitions=400,
        threads=1,
    )
    Trainer(cfg, tmp_path / "reach").run()
    result = evaluate_policy(load_policy(tmp_path / "reach"), episodes=50, seed=77)
    assert result["success_rate"] >= 0.9, result


def test_nan_losses_stop_the_run_and_keep_the_last_good_checkpoint(tmp_path):
    from agent.train import TrainingError

    t = Trainer(tiny(episodes=12), tmp_path / "nan")
    real_update = t.agent.update
    poisoned_updates = []  # episodes at which an update reported a NaN loss

    def poisoned(batch):
        m = real_update(batch)
        if t.episodes >= 4:  # after the first checkpoint
            m["critic_loss"] = torch.tensor(float("nan"))
            poisoned_updates.append(t.episodes)
        return m

    t.agent.update = poisoned
    with pytest.raises(TrainingError, match="critic_loss became nan"):
        t.run()
    # The NaNs began after episode 4 and the run stopped at the next evaluation (episode
    # 8, eval_every=4), not at the end (12).
    assert poisoned_updates and min(poisoned_updates) == 4 and max(poisoned_updates) < 8
    assert t.episodes == 8
    meta = json.loads((tmp_path / "nan" / "checkpoint" / "meta.json").read_text())
    assert meta["episodes"] == 4
    assert load_policy(tmp_path / "nan").meta["episodes"] == 4  # the last good checkpoint still loads
    progress = json.loads((tmp_path / "nan" / "progress.json").read_text())
    assert progress["status"] == "failed" and "critic_loss became nan" in progress["error"]
    assert progress["episodes"] == 8


def test_nan_observations_stop_the_run(tmp_path, monkeypatch):
    from agent.train import TrainingError

    t = Trainer(tiny(episodes=4), tmp_path / "nanobs")
    env = t.envs[0]
    real_observation = env.observation  # as a broken simulator would deliver it

    monkeypatch.setattr(env, "observation", lambda: real_observation() * np.nan)
    with pytest.raises(TrainingError, match="NaN or Inf in observations"):
        t.run()
    assert not (tmp_path / "nanobs" / "checkpoint").exists()


def test_a_bf16_runs_own_evaluation_and_protoge_eval_agree_action_for_action(tmp_path):
    """Training evaluation and `protoge eval` of the checkpoint act through agent.acting."""
    from agent.train import EVAL_SEED_BASE

    run = tmp_path / "bf16"
    t = Trainer(tiny("push", "objgrip", amp="bf16"), run)
    last = t.run()
    policy = load_policy(run)
    assert policy.amp == "bf16"
    n = t.cfg.eval_episodes
    seed = EVAL_SEED_BASE + (t.evals - 1) * n  # the seeds of the run's last evaluation
    ours = evaluate_policy(policy, episodes=n, seed=seed, n_envs=len(t.eval_envs))
    assert ours["success_rate"] == last["test_success"]
    assert ours["final_distance"] == last["test_final_distance"]
    env = make_env("push")
    obs, _ = env.reset(seed=seed)
    for _ in range(20):
        a = policy(obs)
        np.testing.assert_array_equal(
            a, t.agent.act(obs["observation"][None], policy.protoge(obs["desired_goal"])[None])[0]
        )
        obs, *_ = env.step(a)


def test_value_map_is_batched_and_in_the_critics_range(trained_run):
    policy = load_policy(trained_run)
    env = make_env("push")
    obs, _ = env.reset(seed=3)
    rng = np.random.default_rng(0)
    goals = obs["desired_goal"] + rng.uniform(-0.1, 0.1, (16, 3)) * [1, 1, 0]
    batched = policy.value(obs["observation"], goals)
    one_by_one = np.array([policy.value(obs["observation"], g[None])[0] for g in goals])
    np.testing.assert_allclose(batched, one_by_one, rtol=1e-5, atol=1e-5)
    assert batched.shape == (16,) and np.all(batched <= 0) and np.all(batched >= -1 / (1 - policy.gamma))
    np.testing.assert_allclose(policy.steps_to_go(np.array([0.0, -1.0])), [0.0, 1.0], atol=1e-9)


def test_a_trainer_is_given_its_world(tmp_path):
    """Benches and tests hand the trainer their own envs, buffer and learner."""
    from agent.replay import EpisodeBuffer
    from agent.train import build_world

    cfg = tiny(episodes=8)
    world = build_world(cfg)
    small = EpisodeBuffer(
        4, 50, world.buffer.obs.shape[-1], world.buffer.ag.shape[-1], world.buffer.act.shape[-1]
    )
    world.buffer = small  # room for 4 episodes only: the run must wrap around it
    t = Trainer(cfg, tmp_path / "w", world=world)
    t.run()
    assert t.buffer is small and t.agent is world.agent and t.envs is world.envs
    assert small.size == 4 and t.episodes == 8


def test_a_config_names_its_goal_space_in_one_spelling():
    # config.json, the checkpoint's meta and a run's name must agree on what a user typed.
    assert cpu("push", goal="OBJGRIP").goal == "objgrip"
    assert cpu("push", goal=" obj-0.050 ").goal == "obj"  # the coarse ball is OBJ itself
    assert cpu("slide", goal="OBJ-0.030").goal == "obj-0.03"
