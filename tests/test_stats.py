"""agent.stats: the interval printed beside every score, and the paired test of Compare."""

import math

import numpy as np
import pytest

from agent.stats import mcnemar_p, paired_counts, wilson_interval


def test_wilson_matches_the_published_values():
    # statsmodels' proportion_confint(method="wilson") and the textbook tables give these.
    assert wilson_interval(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson_interval(10, 10) == pytest.approx((0.7225, 1.0), abs=1e-4)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError, match=r"\[0, n\]"):
        wilson_interval(11, 10)


def coverage(interval, p: float, n: int) -> float:
    """The exact probability that the interval of a Binomial(n, p) draw holds p."""
    return sum(
        math.comb(n, k) * p**k * (1 - p) ** (n - k)
        for k in range(n + 1)
        if interval(k, n)[0] <= p <= interval(k, n)[1]
    )


def normal_interval(k: int, n: int) -> tuple[float, float]:
    p = k / n
    half = 1.959964 * math.sqrt(p * (1 - p) / n)
    return p - half, p + half


@pytest.mark.parametrize("p", [0.5, 0.8, 0.9, 0.95, 0.97])
def test_wilson_holds_its_95_percent_where_the_agents_score(p):
    # Why Wilson: near 1.0, where the shipped agents score, the normal interval holds far
    # less often than it says (it is [1, 1] whenever every episode succeeds).
    for n in (100, 200):
        assert 0.92 <= coverage(wilson_interval, p, n) <= 0.98
    if p >= 0.95:
        assert coverage(normal_interval, p, 100) < 0.92


def test_wilson_narrows_with_episodes_and_holds_the_rate():
    for k, n in [(0, 24), (12, 24), (24, 24), (189, 200), (950, 1000)]:
        lo, hi = wilson_interval(k, n)
        assert 0.0 <= lo <= k / n <= hi <= 1.0
    widths = [np.subtract(*wilson_interval(9 * n // 10, n)[::-1]) for n in (10, 100, 1000)]
    assert widths[0] > widths[1] > widths[2] > 0


def test_two_sided_mcnemar_doubles_the_smaller_tail():
    one_sided = sum(math.comb(10, k) for k in range(7, 11)) / 1024
    assert mcnemar_p(7, 3, two_sided=True) == pytest.approx(2 * one_sided)
    assert mcnemar_p(3, 7, two_sided=True) == mcnemar_p(7, 3, two_sided=True)
    assert mcnemar_p(5, 5, two_sided=True) == 1.0
    assert mcnemar_p(0, 0, two_sided=True) == 1.0
    assert mcnemar_p(6, 0, two_sided=True) == pytest.approx(2 / 64)


def test_paired_counts_are_the_discordant_episodes():
    a = [True, True, False, False, True]
    b = [True, False, True, False, False]
    assert paired_counts(a, b) == (2, 1) and paired_counts(b, a) == (1, 2)
    with pytest.raises(ValueError, match="same episodes"):
        paired_counts(a, b[:4])
