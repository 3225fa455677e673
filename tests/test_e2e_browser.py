"""End to end in real headless Chromium (Debian's /usr/bin/chromium, driven by Playwright).

Set PROTOGE_SCREENSHOT_DIR=docs to refresh the README's screenshots from this test.
"""

import os
from pathlib import Path

import numpy as np
import pytest

from app import commands as cmd
from app.headless import CHROMIUM, browser
from app.server import Lab
from tests.conftest import REPO, free_port, wait_for

if not Path(CHROMIUM).exists():
    if os.environ.get("CI"):
        raise RuntimeError("CI needs Debian's chromium for the browser test (.ci/run installs it)")
    pytest.skip("chromium not installed (apt-get install -y chromium)", allow_module_level=True)


def test_click_a_goal_and_play_in_chromium(tmp_path):
    from PIL import Image

    lab = Lab(port=free_port(), runs_dir=tmp_path / "runs", checkpoints_dir=REPO / "checkpoints")
    shots = Path(os.environ.get("PROTOGE_SCREENSHOT_DIR", tmp_path))
    try:
        with browser((1280, 800)) as ctx:
            page = ctx.new_page()
            page.goto(lab.url)
            page.wait_for_selector("canvas", timeout=60_000)
            page.get_by_text("Goal space: OBJGRIP").first.wait_for(timeout=60_000)
            assert wait_for(lambda: lab.sessions and next(iter(lab.sessions.values())).sim is not None, 30)
            session = next(iter(lab.sessions.values()))
            session.wait_idle()
            page.wait_for_timeout(1500)  # let WebGL draw the meshes
            page.screenshot(path=str(shots / "lab-start.png"))
            pixels = np.asarray(Image.open(shots / "lab-start.png").convert("L"), dtype=np.float64)
            scene_part = pixels[100:700, 300:850]  # left of the GUI panel: the 3-D view
            assert scene_part.std() > 20, "the WebGL canvas looks blank"
            rgb = np.asarray(Image.open(shots / "lab-start.png").convert("RGB"), dtype=np.int32)[
                100:700, 300:850
            ]
            blue = (rgb[..., 2] > 150) & (rgb[..., 0] < 80) & (rgb[..., 1] > 60) & (rgb[..., 1] < 170)
            assert blue.mean() > 0.005, "MuJoCo draws Fetch's arm links blue (geom rgba over material)"

            # The camera looks at the table centre: a click there sets the goal.
            page.mouse.click(640, 400)
            page.get_by_text("goal [1.3").first.wait_for(timeout=30_000)
            goal = session.sim.goal
            assert abs(goal[0] - 1.3) < 0.03 and abs(goal[1] - 0.75) < 0.03
            page.get_by_role("button", name="Play").click()
            page.get_by_text("Final:").first.wait_for(timeout=60_000)
            label = page.get_by_text("Final:").first.inner_text()
            assert ("success" in label) or ("failure" in label)
            assert ("success" in label) == session.rollout.final_success
            page.screenshot(path=str(shots / "lab-rollout.png"))

            # The value map: a viridis heat-map layer on the table.
            session.enqueue(cmd.ShowValueMap(True))
            session.wait_idle()
            page.wait_for_timeout(1000)
            page.screenshot(path=str(shots / "lab-value-map.png"))
            rgb = np.asarray(Image.open(shots / "lab-value-map.png").convert("RGB"), dtype=np.int32)[
                100:700, 300:850
            ]
            purple = (rgb[..., 0] > 50) & (rgb[..., 0] < 110) & (rgb[..., 1] < 40) & (rgb[..., 2] > 70)
            teal = (rgb[..., 0] < 70) & (rgb[..., 1] > 100) & (rgb[..., 2] > 110) & (rgb[..., 2] < 160)
            assert purple.sum() + teal.sum() > 500, "the value map's colours are not on the page"
            session.enqueue(cmd.ShowValueMap(False))

            # Compare: agent B beside A, both verdicts on the page, as the server computed them.
            b = "push-obj-futureactual"  # the shipped OBJ baseline beside the default OBJGRIP agent
            page.get_by_role("tab", name="Compare").click()
            session.enqueue(cmd.SetAgentB(b))
            session.wait_idle()
            page.get_by_role("tab", name="Inspect").click()
            page.get_by_role("button", name="Play").click()
            page.get_by_text("Final: A").first.wait_for(timeout=60_000)
            text = page.get_by_text("Final: A").first.inner_text()
            word = {True: "success", False: "failure"}
            a_final, b_final = session.rollout.final_success, session.rollout_b.final_success
            assert f"A {word[a_final]} · B {word[b_final]}" in text
            page.wait_for_timeout(500)
            page.screenshot(path=str(shots / "lab-compare.png"))

            # Evaluate: both scores with their intervals, and the paired reading, as rendered.
            page.get_by_role("tab", name="Compare").click()
            session.enqueue(cmd.Evaluate(10))
            page.get_by_text("McNemar").first.wait_for(timeout=120_000)
            ra, rb = session.last_evaluation
            lo, hi = ra["success_ci95"]
            assert page.get_by_text(f"{lo:.2f}-{hi:.2f}").count() >= 1
            assert page.get_by_role("cell", name=f"A: {session.agent_name}").count() == 1
            page.screenshot(path=str(tmp_path / "lab-evaluate.png"))
    finally:
        lab.stop()


def test_an_exported_rollout_plays_in_chromium_with_no_server(tmp_path):
    from PIL import Image

    from agent.goals import coarse_space_name, goal_space
    from agent.policy import load_policy
    from app.recording import Recorded, record
    from app.scene_cache import SceneCache
    from app.simulator import Simulator

    policy = load_policy(REPO / "checkpoints" / "push-objgrip-futureactual")
    scene = SceneCache().get("push")
    sim = Simulator("push", scene.body_ids)
    sim.reset(3)
    rollout = sim.rollout(policy)
    sim.close()
    rec = record(
        scene, goal_space("push", coarse_space_name("push")), Recorded("push agent", rollout, policy.space)
    )
    page_file = tmp_path / "rollout.html"
    page_file.write_text(rec.html, encoding="utf-8")  # no lab, no server: a file on disk
    with browser((1280, 800)) as ctx:
        page = ctx.new_page()
        page.goto(page_file.as_uri())
        page.wait_for_selector("canvas", timeout=60_000)
        view = (slice(80, 720), slice(80, 1200))

        def shot(k: int) -> np.ndarray:
            page.screenshot(path=str(tmp_path / f"play{k}.png"))
            return np.asarray(Image.open(tmp_path / f"play{k}.png").convert("L"), dtype=np.float64)[view]

        page.wait_for_timeout(2500)
        first = shot(0)
        assert first.std() > 20, "the recording's scene did not render"
        # The recording loops, so some later frame differs; a starved browser may take a few
        # looks to draw one (a single look 0.7 s later failed once under full load).
        moved = 0
        for k in range(1, 15):
            page.wait_for_timeout(700)
            moved = int((np.abs(shot(k) - first) > 30).sum())
            if moved > 200:
                break
    assert moved > 200, f"the recording does not move ({moved} pixels changed in 10 s)"
