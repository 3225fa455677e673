"""Links in the docs land: every relative link names a file in the repository, and every
`#anchor` names a heading of its target as GitHub spells heading anchors. RESULTS.md has
grown past 1,500 lines, so its contents list (grouped by theme) is the way in; it must
list every section once.

No network: links to http(s) pages are not followed.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = ["README.md", "docs/RESULTS.md", "static/help.md"]
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
FENCE = re.compile(r"^```.*?^```", re.S | re.M)


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: its text (markup dropped) lower-cased, every character
    but letters, digits, `_`, `-` and spaces removed, spaces made hyphens."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # a link keeps its text
    text = text.replace("`", "").replace("*", "").strip().lower()
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def headings(md: str, level: int | None = None) -> list[str]:
    """The headings' texts outside code blocks; with `level`, only those of that level."""
    found = re.finditer(r"^(#+) (.+)$", FENCE.sub("", md), re.M)
    return [m.group(2) for m in found if level in (None, len(m.group(1)))]


def anchors(md: str) -> set[str]:
    """Every anchor of a file; a repeated heading's later copies get -1, -2, ... as on GitHub."""
    seen: dict[str, int] = {}
    out = set()
    for h in headings(md):
        s = slug(h)
        n = seen.get(s, 0)
        out.add(s if n == 0 else f"{s}-{n}")
        seen[s] = n + 1
    return out


def links(md: str) -> list[str]:
    return [t for t in LINK.findall(FENCE.sub("", md)) if not re.match(r"[a-z]+:", t)]


def test_slug_follows_github():
    assert slug("Speed on this CPU") == "speed-on-this-cpu"
    assert slug("The lab's default agent: FetchPush, OBJGRIP + futureactual, `cpu` preset") == (
        "the-labs-default-agent-fetchpush-objgrip--futureactual-cpu-preset"
    )
    assert anchors("# A\n## A\n```\n# not a heading\n```\n") == {"a", "a-1"}


@pytest.mark.parametrize("doc", DOCS)
def test_relative_links_land(doc: str):
    path = ROOT / doc
    broken = []
    for target in links(path.read_text()):
        file, _, anchor = target.partition("#")
        dest = (path.parent / file).resolve() if file else path
        if not dest.is_file():
            broken.append(f"{target}: no file {dest}")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest.read_text()):
            broken.append(f"{target}: no heading with that anchor in {dest.name}")
    assert not broken, f"{doc}: " + "; ".join(broken)


def test_results_contents_lists_every_section_once():
    md = (ROOT / "docs/RESULTS.md").read_text()
    contents = md.split("**Contents**", 1)[1].split("\n\n", 1)[0]
    listed = re.findall(r"\]\(#([^)]+)\)", contents)
    sections = [slug(h) for h in headings(md, 2)]
    assert sorted(listed) == sorted(sections), (
        f"docs/RESULTS.md's contents: missing {sorted(set(sections) - set(listed))}, "
        f"not sections {sorted(set(listed) - set(sections))}, "
        f"twice {sorted({a for a in listed if listed.count(a) > 1})}"
    )
