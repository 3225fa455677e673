"""bench/same_curve.py: a rerun matches when all but the clock is the same."""

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).parent.parent / "bench" / "same_curve.py"


def write_run(d: Path, lines: list[dict]) -> Path:
    d.mkdir()
    (d / "metrics.jsonl").write_text("".join(json.dumps(m) + "\n" for m in lines))
    return d


def compare(a: Path, b: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), str(a), str(b)], capture_output=True, text=True)


def test_clock_fields_are_ignored_and_any_other_difference_is_named(tmp_path):
    base = {"episodes": 200, "test_success": 0.5, "critic_loss": 0.01, "wall_s": 10.0, "updates_per_s": 3.0}
    a = write_run(tmp_path / "a", [base, {**base, "episodes": 400}])
    same = write_run(
        tmp_path / "b", [{**base, "wall_s": 99.0}, {**base, "episodes": 400, "updates_per_s": 1.0}]
    )
    r = compare(a, same)
    assert r.returncode == 0 and "2 of 2 common evaluations identical" in r.stdout
    other = write_run(tmp_path / "c", [base, {**base, "episodes": 400, "critic_loss": 0.02}])
    r = compare(a, other)
    assert r.returncode == 1 and "episodes 400: differ in critic_loss" in r.stdout


def test_a_missing_run_is_a_clear_error(tmp_path):
    r = compare(tmp_path / "nope", tmp_path / "nope2")
    assert r.returncode != 0 and "cannot read metrics" in r.stderr
