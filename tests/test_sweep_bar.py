"""The sweep's terminal bar counts what its runs' progress files say, run by run."""

import io
import json

from app.sweep_bar import SweepBar, episodes_trained
from app.sweep_spec import load_spec
from tests.test_sweep import write_spec


def _progress(run, status, episodes):
    run.run_dir.mkdir(parents=True, exist_ok=True)
    (run.run_dir / "progress.json").write_text(json.dumps({"status": status, "episodes": episodes}))


def test_episodes_are_counted_up_to_each_runs_budget_and_a_missing_run_is_none(tmp_path):
    runs = load_spec(write_spec(tmp_path, tmp_path / "o", seeds=(0, 1, 2, 3), episodes=8))[0]
    _progress(runs[0], "done", 8)
    _progress(runs[1], "running", 3)
    _progress(runs[2], "done", 12)  # finished at a larger budget than this spec's: counts 8
    (runs[3].run_dir).mkdir(parents=True)
    (runs[3].run_dir / "progress.json").write_text("{torn")  # mid-write or damaged: nothing yet
    assert episodes_trained(runs) == (8 + 3 + 8, 2)


def test_the_bar_starts_at_what_was_trained_and_ends_at_the_last_count(tmp_path):
    runs = load_spec(write_spec(tmp_path, tmp_path / "o", seeds=(0, 1), episodes=8))[0]
    _progress(runs[0], "cancelled", 2)  # a stopped run that the sweep resumes
    out = io.StringIO()
    with SweepBar(runs, interval_s=3600, file=out, disable=False, mininterval=0) as bar:
        assert (bar.bar.n, bar.bar.total) == (2, 16)
        _progress(runs[0], "done", 8)
        _progress(runs[1], "running", 5)
    assert bar.bar.n == 13  # the closing poll read both files, without waiting for the thread
    assert "sweep, 1 of 2 runs done" in out.getvalue() and "13/16" in out.getvalue()


def test_a_results_line_goes_to_stdout_whole(tmp_path, capsys):
    runs = load_spec(write_spec(tmp_path, tmp_path / "o", seeds=(0,), episodes=8))[0]
    with SweepBar(runs, interval_s=3600, file=io.StringIO(), disable=False) as bar:
        bar.write('{"run": "x", "status": "done"}')
    assert capsys.readouterr().out == '{"run": "x", "status": "done"}\n'
