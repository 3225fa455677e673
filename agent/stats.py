"""How far a success rate can be trusted: the interval and the exact paired tests that go
beside every score the lab and the benches report.

A score on N episodes is a binomial draw: 0.95 on 100 episodes and 0.90 on 100 more can be
the same agent. The Wilson interval is used rather than the normal one because agents here
sit near 1.0, where the normal interval collapses to [1, 1] on a clean sheet and spills past
1 just below it. Two agents on the same episodes pair episode by episode, and only the
episodes where exactly one succeeded say anything about which is better (McNemar).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import numpy as np

Z95 = 1.959963984540054  # the two-sided 95 % point of the standard normal


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of a binomial rate; (0, 1) when there are no trials."""
    if not 0 <= successes <= n:
        raise ValueError(f"successes must lie in [0, n], got {successes} of {n}")
    if n == 0:
        return 0.0, 1.0
    p, z2 = successes / n, z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z / (1 + z2 / n) * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    # At 0 or n successes one end is the rate itself; the arithmetic misses it by rounding.
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return lo, hi


def paired_counts(a: Sequence[bool], b: Sequence[bool]) -> tuple[int, int]:
    """(episodes only A solved, episodes only B solved) of two agents' outcomes on the same
    episodes: the discordant pairs, the only ones McNemar's test weighs."""
    sa, sb = np.asarray(a, dtype=bool), np.asarray(b, dtype=bool)
    if sa.shape != sb.shape:
        raise ValueError(f"paired outcomes need the same episodes, got {sa.size} and {sb.size}")
    return int(np.sum(sa & ~sb)), int(np.sum(sb & ~sa))


def mcnemar_p(a_only: int, b_only: int, two_sided: bool = False) -> float:
    """Exact McNemar p from the discordant pairs: one-sided, of `a_only` or more wins for A
    among them under "A and B are equally good"; two-sided doubles the smaller tail."""
    n = a_only + b_only
    if n == 0:
        return 1.0

    def tail(k: int) -> float:
        return sum(math.comb(n, j) for j in range(k, n + 1)) / 2**n

    return min(1.0, 2 * tail(max(a_only, b_only))) if two_sided else tail(a_only)


def sign_flip_p(diffs: list[float]) -> float:
    """One-sided exact p of mean(diffs) under "A and B are exchangeable within a seed"."""
    d = np.asarray(diffs, dtype=np.float64)
    if d.size > 20:
        raise ValueError("exact enumeration of sign flips is for at most 20 pairs")
    observed = d.mean()
    flips = np.array(list(itertools.product((1.0, -1.0), repeat=d.size)))
    return float(np.mean((flips * d).mean(axis=1) >= observed - 1e-12))
