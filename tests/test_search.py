"""bench/search.py: the preset is trial 0, continued calls draw new points, budgets do not mix,
censored values rank after hits, and a retried trial is the same experiment."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

optuna = pytest.importorskip("optuna")

SCRIPT = Path(__file__).parent.parent / "bench" / "search.py"
CAP = 0.2


def _module():
    spec = importlib.util.spec_from_file_location("bench_search", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


search = _module()


def _run(tmp_path, *args):
    return subprocess.run(
        [sys.executable, str(SCRIPT), "--storage", str(tmp_path / "study.db"), "--no-write", *args],
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_censored_values_rank_after_every_hit_within_the_cap():
    cap = 20.0
    assert search.censored_minutes(3.5, 0.9, cap) == 3.5
    hits = [search.censored_minutes(m, 0.95, cap) for m in (1.0, 19.9, 20.0)]
    late_hit = search.censored_minutes(21.0, 0.9, cap)  # confirmed at the first evaluation past the cap
    near, far, nothing = (search.censored_minutes(None, b, cap) for b in (0.85, 0.5, 0.0))
    assert hits == sorted(hits) and max(hits) <= late_hit < near < far < nothing
    assert late_hit == cap and nothing == 2 * cap


def test_tiny_trials_start_from_the_preset_and_a_continued_call_draws_new_points(tmp_path):
    first = _run(tmp_path, "--trials", "2", "--trial-minutes", str(CAP), "--episodes", "16")
    assert first.returncode == 0, first.stderr[-2000:]
    rows = [json.loads(x) for x in first.stdout.splitlines() if x.startswith("{")]
    assert [(r["trial"], r["state"]) for r in rows] == [(0, "COMPLETE"), (1, "COMPLETE")]
    assert rows[0]["changed"] == {} and rows[0]["params"] == search.baseline_params()
    assert [r["seed"] for r in rows] == [50_000, 50_001]
    config = json.loads((tmp_path / "trial-0000" / "config.json").read_text())
    assert config["seed"] == 50_000 and config["threads"] == 1 and config["goal"] == "objgrip"
    for r in rows:  # 16 episodes cannot reach 0.9: censored at the cap plus the shortfall
        assert r["hit_episodes"] is None
        assert r["value"] == pytest.approx(search.censored_minutes(None, r["best_success"], CAP))

    again = _run(tmp_path, "--trials", "1", "--trial-minutes", str(CAP), "--episodes", "16")
    assert again.returncode == 0, again.stderr[-2000:]
    rows = [json.loads(x) for x in again.stdout.splitlines() if x.startswith("{")]
    assert [r["trial"] for r in rows] == [0, 1, 2]
    assert rows[2]["params"] != rows[1]["params"]  # the sampler does not replay the last call

    other = _run(tmp_path, "--trials", "1", "--trial-minutes", "0.3", "--episodes", "16")
    assert other.returncode != 0
    assert "values under two budgets do not compare" in other.stderr


def test_a_retried_trial_keeps_its_parameters_and_seed(tmp_path):
    s = search.study(tmp_path / "study.db", {"trial_minutes": CAP, "episodes": 16})
    t0 = s.ask()
    assert search.suggest(t0) == search.baseline_params()  # the enqueued preset comes first
    t1 = s.ask()
    params = search.suggest(t1)
    t1.set_user_attr("seed", search.trial_seed(t1))  # as objective() records it before training
    frozen = s.trials[t1.number]
    optuna.storages.RetryHeartbeatStaleTrialCallback(max_retry=1)(s, frozen)  # what a missed heartbeat does
    retry = s.ask()
    assert retry.number == 2 and search.suggest(retry) == params
    assert search.trial_seed(retry) == search.trial_seed(t1) == 50_001
