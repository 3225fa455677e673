"""Rates for the benches: rows measured round robin, best round kept.

Interleaving puts every row through the same stretches of machine noise, so ratios
between rows taken from one run mean something on a shared machine.
"""

from __future__ import annotations

import time
from collections.abc import Callable


def rate(step: Callable[[], object], seconds: float, per_call: int = 1, at_least: int = 5) -> float:
    """Units/s of `step` (each call does `per_call` units) over about `seconds`."""
    k, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds or k < at_least:
        step()
        k += 1
    return k * per_call / (time.perf_counter() - t0)


def best_of_rounds(
    steps: dict[str, Callable[[], object]], seconds: float, rounds: int, per_call: int = 1
) -> dict[str, float]:
    """Best rate of each step over `rounds` interleaved rounds sharing `seconds` per step."""
    best = dict.fromkeys(steps, 0.0)
    for r in range(rounds):
        for name, step in steps.items():
            best[name] = max(best[name], rate(step, seconds / rounds, per_call))
        print(f"round {r + 1}:", {k: round(v, 1) for k, v in best.items()}, flush=True)
    return best
