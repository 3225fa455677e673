"""Reading viser widgets safely: user events only, and numbers checked before use.

Setting a widget's value from the server runs its update callbacks too (viser calls
them with `event.client` None). A handler that reacts to those reacts to itself: two
quick Env changes made a tab switch back and forth forever. `on_user_update` calls
its function only for changes a browser made. A raw client can also send any JSON
value, NaN included, so numbers are checked here before anything uses them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any


def on_user_update(handle: Any, fn: Callable[[Any], None]) -> None:
    """Run `fn(value)` when a browser changes `handle`, not when the server sets it."""

    def callback(event: Any) -> None:
        if event.client is not None:
            fn(handle.value)

    handle.on_update(callback)


def finite_number(value: Any, name: str, lo: float, hi: float) -> float:
    """`value` as a float in [lo, hi], or ValueError naming the widget."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(x) or not lo <= x <= hi:
        raise ValueError(f"{name} must be in [{lo:g}, {hi:g}], got {value!r}")
    return x


def whole_number(value: Any, name: str, lo: int, hi: int) -> int:
    x = finite_number(value, name, lo, hi)
    if x != int(x):
        raise ValueError(f"{name} must be a whole number, got {value!r}")
    return int(x)


def choice(value: Any, name: str, options: tuple[str, ...] | list[str]) -> str:
    if not isinstance(value, str) or value not in options:
        raise ValueError(f"{name} must be one of {', '.join(options)}, got {value!r}")
    return value
