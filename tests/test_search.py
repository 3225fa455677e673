"""bench/search.py: trial 0 is the cpu preset, each trial has its seed, censored values follow the rule."""

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).parent.parent / "bench" / "search.py"
CAP = 0.2
TARGET = 0.9


def test_two_tiny_trials_log_the_preset_first_and_censor_by_shortfall(tmp_path):
    out = subprocess.run(
        [sys.executable, str(SCRIPT), "--trials", "2", "--trial-minutes", str(CAP), "--episodes", "16"]
        + ["--storage", str(tmp_path / "study.db"), "--no-write"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    rows = [json.loads(x) for x in out.stdout.splitlines() if x.startswith("{")]
    assert [r["trial"] for r in rows] == [0, 1]
    assert [r["state"] for r in rows] == ["COMPLETE", "COMPLETE"]
    assert rows[0]["changed"] == {}  # the baseline is the preset itself
    assert rows[1]["changed"] != {}
    assert [r["seed"] for r in rows] == [50_000, 50_001]
    for r in rows:  # 16 episodes cannot reach 0.9: every value is censored at the cap plus shortfall
        assert r["hit_episodes"] is None
        assert r["value"] == CAP * (1 + (TARGET - r["best_success"]) / TARGET)
    assert sorted(p.name for p in tmp_path.glob("trial-*")) == ["trial-0000", "trial-0001"]

    again = subprocess.run(  # the study resumes: one more call, one more trial, numbered on
        [sys.executable, str(SCRIPT), "--trials", "1", "--trial-minutes", str(CAP), "--episodes", "8"]
        + ["--storage", str(tmp_path / "study.db"), "--no-write"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert again.returncode == 0, again.stderr[-2000:]
    assert [json.loads(x)["trial"] for x in again.stdout.splitlines() if x.startswith("{")] == [0, 1, 2]
