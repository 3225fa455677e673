"""Drive the lab from headless Chromium via Playwright.

The harness that tests/test_e2e_browser.py, tests/test_load.py and bench/soak.py
share: one Chromium (Debian's /usr/bin/chromium) with a fresh profile, tabs opened on
a lab, and a tab's cycle of Random goal -> Play -> "Final:". Playwright is imported
inside `browser()`, so importing `app` never needs it.
"""

from __future__ import annotations

import re
import shutil
import socket
import tempfile
import time
from contextlib import contextmanager

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
FLAGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
]
GOAL_TEXT = re.compile(r"goal \[[^\]]*\]")


@contextmanager
def browser(viewport: tuple[int, int] = (640, 420)):
    """One headless Chromium with a fresh profile; tabs come from `new_page()`."""
    from playwright.sync_api import sync_playwright

    profile = tempfile.mkdtemp(prefix="chromium-profile-")
    try:
        with sync_playwright() as p:
            ctx = p.chromium.launch_persistent_context(
                profile,
                executable_path=CHROMIUM,
                headless=True,
                args=FLAGS,
                viewport={"width": viewport[0], "height": viewport[1]},
            )
            try:
                yield ctx
            finally:
                ctx.close()
    finally:
        shutil.rmtree(profile, ignore_errors=True)


def open_tabs(ctx, url: str, n: int, timeout_ms: int = 120_000) -> list:
    """`n` tabs on the lab at `url`, each waited for until its GUI shows the goal space."""
    pages = []
    for _ in range(n):
        page = ctx.new_page()
        page.goto(url)
        pages.append(page)
    for page in pages:
        page.get_by_text("Goal space: OBJGRIP").first.wait_for(timeout=timeout_ms)
    return pages


def squash(text: str) -> str:
    """Whitespace as the browser renders it (markdown collapses runs of spaces)."""
    return " ".join(text.split())


def goal_text(page) -> str | None:
    """The "goal [x y z]" a tab shows, whitespace squashed; None while it shows none."""
    m = GOAL_TEXT.search(page.inner_text("body"))
    return squash(m.group(0)) if m else None


def cycle(pages: list, timeout_ms: int = 120_000) -> list[dict]:
    """Random goal, then Play, in every tab; returns what each tab shows at the end."""
    before = [goal_text(p) for p in pages]
    for page in pages:
        page.get_by_role("button", name="Random goal").click()
    for k, (page, old) in enumerate(zip(pages, before, strict=True)):
        deadline = time.monotonic() + timeout_ms / 1000
        while goal_text(page) in (None, old):
            if time.monotonic() > deadline:
                raise TimeoutError(f"tab {k}: Random goal did not change the goal ({old})")
            page.wait_for_timeout(100)
        page.get_by_text("press Play").first.wait_for(timeout=timeout_ms)
    for page in pages:
        page.get_by_role("button", name="Play").click()
    out = []
    for page in pages:
        page.get_by_text("Final:").first.wait_for(timeout=timeout_ms)
        body = page.inner_text("body")
        out.append(
            {
                "goal": goal_text(page),
                "final": "success" if "Final: success" in body else "failure",
                "error": "Error:" in body or "Refused:" in body,
            }
        )
    return out


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
