"""bench/figures.py keeps finished runs' curves in docs/curves so a lost runs/ loses no panel."""

import json
import os
import shutil
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from agent.rundir import UnreadableFile  # noqa: E402
from bench.figures import CURVE_FILES, kept_runs  # noqa: E402


def make_run(root: Path, name: str, status: str, episodes: int, total: int = 400) -> Path:
    run = root / "runs" / "panel" / name
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({"env": "push", "goal": "objgrip", "relabel": "future"}))
    lines = [{"episodes": e, "test_success": e / total} for e in range(200, episodes + 1, 200)]
    (run / "metrics.jsonl").write_text("".join(json.dumps(m) + "\n" for m in lines))
    (run / "progress.json").write_text(
        json.dumps({"status": status, "episodes": episodes, "total_episodes": total})
    )
    (run / "resume").mkdir()  # the big state, which is not kept
    return run


def test_a_finished_run_is_kept_and_still_drawn_after_the_runs_dir_is_lost(tmp_path):
    done = make_run(tmp_path, "push-objgrip-future-s0", "done", 400)
    growing = make_run(tmp_path, "push-objgrip-future-s1", "running", 200)
    curves = tmp_path / "curves"

    kept, unfinished = kept_runs(("runs/panel",), curves=curves, root=tmp_path)
    assert kept == [curves / "panel" / done.name]
    assert unfinished == [growing]
    for name in CURVE_FILES:
        assert (kept[0] / name).read_bytes() == (done / name).read_bytes()
    assert not (kept[0] / "resume").exists()

    shutil.rmtree(tmp_path / "runs")  # the machine comes back without runs/
    assert kept_runs(("runs/panel",), curves=curves, root=tmp_path) == (kept, [])

    fresh = tmp_path / "runs" / "panel" / "push-objgrip-future-s2"  # just launched: a config only
    fresh.mkdir(parents=True)
    (fresh / "config.json").write_text((kept[0] / "config.json").read_text())
    assert kept_runs(("runs/panel",), curves=curves, root=tmp_path) == (kept, [fresh])


def test_a_rerun_under_a_kept_name_neither_hides_the_curve_nor_replaces_it_before_it_finishes(tmp_path):
    make_run(tmp_path, "push-objgrip-future-s0", "done", 400)
    curves = tmp_path / "curves"
    kept, _ = kept_runs(("runs/panel",), curves=curves, root=tmp_path)
    before = (kept[0] / "metrics.jsonl").read_bytes()

    shutil.rmtree(tmp_path / "runs")
    rerun = make_run(tmp_path, "push-objgrip-future-s0", "running", 200)
    assert kept_runs(("runs/panel",), curves=curves, root=tmp_path) == (kept, [])
    assert (kept[0] / "metrics.jsonl").read_bytes() == before

    (rerun / "progress.json").write_text(
        json.dumps({"status": "done", "episodes": 400, "total_episodes": 400})
    )
    (rerun / "metrics.jsonl").write_text(json.dumps({"episodes": 400, "test_success": 1.0}) + "\n")
    kept_runs(("runs/panel",), curves=curves, root=tmp_path)
    assert (kept[0] / "metrics.jsonl").read_bytes() == (rerun / "metrics.jsonl").read_bytes()


def test_a_linked_file_in_a_finished_run_is_refused_not_copied_into_docs(tmp_path):
    run = make_run(tmp_path, "push-objgrip-future-s0", "done", 400)
    secret = tmp_path / "secret"
    secret.write_text("not a curve")
    (run / "metrics.jsonl").unlink()
    os.symlink(secret, run / "metrics.jsonl")
    with pytest.raises(UnreadableFile, match="symbolic link"):
        kept_runs(("runs/panel",), curves=tmp_path / "curves", root=tmp_path)
    assert not (tmp_path / "curves" / "panel" / run.name).exists()  # nothing half kept


def test_a_finished_run_of_another_config_under_a_kept_name_leaves_the_kept_curve_alone(tmp_path, capsys):
    make_run(tmp_path, "push-objgrip-future-s0", "done", 400)
    curves = tmp_path / "curves"
    kept, _ = kept_runs(("runs/panel",), curves=curves, root=tmp_path)
    before = {name: (kept[0] / name).read_bytes() for name in CURVE_FILES}

    shutil.rmtree(tmp_path / "runs")
    other = make_run(tmp_path, "push-objgrip-future-s0", "done", 400)
    (other / "config.json").write_text(
        json.dumps({"env": "push", "goal": "objgrip", "relabel": "future", "amp": "bf16"})
    )
    assert kept_runs(("runs/panel",), curves=curves, root=tmp_path) == (kept, [])
    assert {name: (kept[0] / name).read_bytes() for name in CURVE_FILES} == before
    assert "another config" in capsys.readouterr().out


def test_a_panel_pools_precisions_only_where_its_spec_leaves_them_to_the_machine(tmp_path):
    from app.plot import load_curves
    from bench.figures import precision_free, precision_line

    fp32 = make_run(tmp_path, "push-objgrip-future-s0", "done", 400)
    bf16 = make_run(tmp_path, "push-objgrip-future-s1", "done", 400)
    config = json.loads((bf16 / "config.json").read_text())
    (bf16 / "config.json").write_text(json.dumps({**config, "amp": "bf16", "seed": 1}))
    assert precision_line([fp32], pooled=True) == "The runs computed in fp32"
    assert precision_line([fp32, bf16], pooled=True) == (
        "The runs computed in bf16 and fp32 (bf16: push-objgrip-future-s1; the spec leaves the "
        "precision to the machine, so they are seeds of one configuration)"
    )
    # The spec decides: one that leaves amp to the preset pools; one that sets it draws apart.
    free, pinned = tmp_path / "free.json", tmp_path / "pinned.json"
    free.write_text(json.dumps({"out": "runs/panel", "groups": [{"overrides": {"eval_every": 100}}]}))
    pinned.write_text(json.dumps({"out": "runs/panel", "groups": [{"overrides": {"amp": "bf16"}}]}))
    assert precision_free(str(free)) and not precision_free(str(pinned))
    assert {k: len(v) for k, v in load_curves([fp32, bf16], pool_precision=True).items()} == {
        "push OBJGRIP-f": 2
    }
    assert set(load_curves([fp32, bf16])) == {"push OBJGRIP-f [amp=bf16]", "push OBJGRIP-f [amp=none]"}


def test_a_panel_says_how_long_its_runs_trained(tmp_path):
    """A run kept at a smaller budget than its spec's is drawn until its sweep grows it: the
    block says so, instead of passing it off as one of the title's length."""
    from bench.figures import trained

    short = make_run(tmp_path, "push-objgrip-future-s0", "done", 400)
    long = make_run(tmp_path, "push-objgrip-future-s1", "done", 600, total=600)
    assert trained([long]) == "600 episodes each"
    assert trained([short, long]) == "400 to 600 episodes"
