"""Text from files anyone can write (run names, log tails) made inert before it reaches markdown.

viser renders GUI markdown with inline HTML, so a run named `<img src=x onerror=...>`
or a log line with backticks would otherwise become markup in every tab.
"""

from __future__ import annotations

import html
import re

_MARKDOWN_SPECIAL = re.compile(r"([\\`*_\[\]|~!])")


def escape(text: str) -> str:
    """Plain text that renders as itself: HTML entities, then markdown's specials backslashed."""
    return _MARKDOWN_SPECIAL.sub(r"\\\1", html.escape(str(text), quote=True))


def code_block(text: str) -> str:
    """A fenced block that no backtick run inside `text` can close early."""
    body = str(text)  # inside a fence nothing is markup, HTML included
    longest = max((len(m) for m in re.findall(r"`+", body)), default=0)
    fence = "`" * max(3, longest + 1)
    return f"{fence}\n{body}\n{fence}"
