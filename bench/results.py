"""Replace one marked block of docs/RESULTS.md, so each bench rewrites only its own table."""

from __future__ import annotations

from pathlib import Path

from agent.checkpoint import atomic_write_bytes

RESULTS = Path(__file__).resolve().parent.parent / "docs" / "RESULTS.md"


def write_block(key: str, title: str, lines: list[str], path: Path = RESULTS, kind: str = "bench") -> None:
    """Put `lines` between `<!-- KIND:KEY:begin/end -->`; a new block goes at the end under `title`."""
    begin, end = f"<!-- {kind}:{key}:begin -->", f"<!-- {kind}:{key}:end -->"
    block = "\n".join([begin, *lines, end])
    text = path.read_text() if path.exists() else "# Results\n"
    if begin in text:
        text = text[: text.index(begin)] + block + text[text.index(end) + len(end) :]
    else:
        text = text.rstrip("\n") + f"\n\n## {title}\n\n{block}\n"
    atomic_write_bytes(path, text.encode("utf-8"))  # a crash never leaves half of RESULTS.md
    print(f"wrote {path} ({key})")


def publish(key: str, title: str, lines: list[str], write: bool) -> None:
    """Print a bench's block, and put it into docs/RESULTS.md unless the run said --no-write."""
    print("\n".join(lines))
    if write:
        write_block(key, title, lines)
