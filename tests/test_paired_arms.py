"""bench/paired_arms.py: the exact tests behind "separates" and "does not"."""

import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
from paired_arms import mcnemar_p, sign_flip_p  # noqa: E402


def test_five_seeds_separate_only_when_a_leads_on_every_one():
    assert sign_flip_p([0.1, 0.08, 0.02, 0.05, 0.03]) == pytest.approx(1 / 32)
    # One seed behind, however slightly: its flip ties the observed mean from above.
    assert sign_flip_p([0.1, 0.08, -0.02, 0.05, 0.03]) == pytest.approx(2 / 32)
    assert sign_flip_p([0.0] * 5) == 1.0  # no difference: every flip ties
    # Symmetric: the p of A > B plus that of B > A counts the ties twice.
    d = [0.11, 0.08, -0.02, 0.02, -0.05]
    assert sign_flip_p(d) + sign_flip_p([-x for x in d]) >= 1.0


def test_sign_flip_matches_a_monte_carlo_of_the_same_null():
    rng = np.random.default_rng(0)
    d = np.array([0.3, -0.1, 0.2, 0.05, 0.15, -0.02, 0.07])
    signs = rng.choice([-1.0, 1.0], size=(200_000, d.size))
    assert sign_flip_p(list(d)) == pytest.approx(np.mean((signs * d).mean(axis=1) >= d.mean()), abs=0.005)


def test_mcnemar_is_the_binomial_tail_of_the_discordant_pairs():
    assert mcnemar_p(0, 0) == 1.0
    assert mcnemar_p(5, 0) == pytest.approx(1 / 32)
    assert mcnemar_p(7, 3) == pytest.approx(sum(math.comb(10, k) for k in range(7, 11)) / 1024)
    assert mcnemar_p(3, 7) > 0.9
