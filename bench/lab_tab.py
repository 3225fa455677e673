"""A competitor for `bench/contention.py`: the lab serving one browser tab that plays rollouts.

    .venv/bin/python bench/lab_tab.py        # runs until killed (kill its process group)

What a user puts beside a training run when they watch an agent in the lab: the viser
server (rollouts, poses streamed each frame) and a Chromium tab drawing the scene. Here
the tab is headless Chromium with software WebGL, as on this machine's users' browsers
without a GPU, and it presses Random goal then Play every few seconds, so the load is the
lab in use rather than an idle page. Needs `/usr/bin/chromium` and Playwright (the test
extras).
"""

from __future__ import annotations

import asyncio
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from app.server import Lab  # noqa: E402

CHROMIUM = "/usr/bin/chromium"
REPLAY_MS = 3000  # one 50-step rollout plays in about 2 s at speed 1


async def watch(url: str) -> None:
    from playwright.async_api import async_playwright

    async with async_playwright() as p:
        browser = await p.chromium.launch(
            executable_path=CHROMIUM,
            headless=True,
            args=["--use-gl=swiftshader", "--enable-unsafe-swiftshader"],
        )
        page = await browser.new_page(viewport={"width": 1400, "height": 900})
        await page.goto(url)
        await page.get_by_text("Random goal").wait_for(timeout=120_000)
        print("lab tab: playing", flush=True)
        while True:
            await page.get_by_role("button", name="Random goal", exact=True).click()
            await page.get_by_role("button", name="Play", exact=True).click()
            await page.wait_for_timeout(REPLAY_MS)


def main() -> None:
    with tempfile.TemporaryDirectory() as runs:
        lab = Lab(port=0, runs_dir=Path(runs))
        try:
            asyncio.run(watch(lab.url))
        finally:
            lab.stop()


if __name__ == "__main__":
    main()
