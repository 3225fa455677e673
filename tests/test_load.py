"""Ten browser tabs on one lab at once: no errors, no cross-talk (bench/soak.py runs it for minutes)."""

import logging
import os
from pathlib import Path

import numpy as np
import pytest

from app.headless import CHROMIUM, browser, cycle, open_tabs, squash
from app.server import Lab
from tests.conftest import REPO, free_port, wait_for

if not Path(CHROMIUM).exists():
    if os.environ.get("CI"):
        raise RuntimeError("CI needs Debian's chromium for the load test (.ci/run installs it)")
    pytest.skip("chromium not installed (apt-get install -y chromium)", allow_module_level=True)

TABS = 10


def test_ten_tabs_set_goals_and_play_without_cross_talk(tmp_path, caplog):
    caplog.set_level(logging.ERROR)
    lab = Lab(port=free_port(), runs_dir=tmp_path / "runs", checkpoints_dir=REPO / "checkpoints")
    try:
        with browser() as ctx:
            pages = open_tabs(ctx, lab.url, TABS)
            assert wait_for(lambda: len(lab.sessions) == TABS, 30)
            ids = set(lab.sessions)
            shown = cycle(pages)
            assert set(lab.sessions) == ids, "a tab lost its session (reconnected) under load"
            sessions = list(lab.sessions.values())
            for s in sessions:
                s.wait_idle()
            # Each session's own goal, as its tab prints it; random goals never coincide.
            by_goal = {squash("goal " + np.array2string(s.sim.goal, precision=3)): s for s in sessions}
            assert len(by_goal) == TABS, sorted(by_goal)
            assert sorted(x["goal"] for x in shown) == sorted(by_goal)
            for x in shown:
                s = by_goal[x["goal"]]
                assert not x["error"]
                assert s.rollout is not None
                assert (x["final"] == "success") == s.rollout.final_success
                # The rollout was played for this session's goal, not a neighbour's.
                np.testing.assert_array_equal(s.rollout.goal, s.sim.goal)
    finally:
        lab.stop()
    assert not [r for r in caplog.records if r.levelno >= logging.ERROR]
