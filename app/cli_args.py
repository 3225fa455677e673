"""Argument types of `protoge`'s flags: each refuses a bad value in the user's words.

argparse's own messages name the Python function that parsed the value (`invalid int
value`); these say what the flag must be, before anything loads or trains.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def boolean(text: str) -> bool:
    """`--overlap true|false`: argparse's `type=bool` would read "false" as True."""
    if text.lower() in ("1", "true", "yes", "on"):
        return True
    if text.lower() in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def whole(text: str, low: int, high: int | None = None) -> int:
    """An integer flag in [low, high], with an error in the user's words (argparse's own
    names the Python function that parsed it)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < low or (high is not None and value > high):
        span = f"at least {low}" if high is None else f"in [{low}, {high}]"
        raise argparse.ArgumentTypeError(f"must be {span}, got {value}")
    return value


def positive_int(text: str) -> int:
    """A success rate over no episodes is NaN, which is not even JSON: refuse it up front."""
    return whole(text, 1)


def seed(text: str) -> int:
    """gymnasium refuses a negative seed deep inside a reset: refuse it here, not in a traceback."""
    return whole(text, 0)


def port(text: str) -> int:
    return whole(text, 0, 65535)


def existing_dir(text: str) -> Path:
    """A mistyped --kept would quietly retrain every finished run: refuse a path that is no directory."""
    if not Path(text).is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is not a directory")
    return Path(text)
