"""bench/paired_arms.py: the exact tests behind "separates" and "does not", and what an arm is."""

import json
import math
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from agent.stats import mcnemar_p, sign_flip_p  # noqa: E402
from bench.paired_arms import by_seed, pair  # noqa: E402


def test_five_seeds_separate_only_when_a_leads_on_every_one():
    assert sign_flip_p([0.1, 0.08, 0.02, 0.05, 0.03]) == pytest.approx(1 / 32)
    # A tie on one seed: flipping it leaves the mean as observed, so two of 32 reach it.
    assert sign_flip_p([0.1, 0.08, 0.0, 0.05, 0.03]) == pytest.approx(2 / 32)
    # One seed behind, however slightly: flipping it gives a larger mean than observed.
    assert sign_flip_p([0.1, 0.08, -0.02, 0.05, 0.03]) == pytest.approx(2 / 32)
    assert sign_flip_p([0.0] * 5) == 1.0
    # Four seeds can never separate at 0.05: the best is 1/16.
    assert sign_flip_p([0.2, 0.2, 0.2, 0.2]) == pytest.approx(1 / 16)


def test_sign_flip_counts_the_assignments_by_hand():
    # d = (3, 1, -1): the 8 sign assignments (+++ ++- +-+ +-- -++ -+- --+ ---) sum to
    # 3, 5, 1, 3, -3, -1, -5, -3; three reach the observed 3.
    assert sign_flip_p([3.0, 1.0, -1.0]) == pytest.approx(3 / 8)
    # A test and its mirror count the ties on both sides: here 2 of 32 assignments (the
    # identity, and -0.02 and 0.02 flipped together) give exactly the observed mean.
    d = [0.11, 0.08, -0.02, 0.02, -0.05]
    assert sign_flip_p(d) + sign_flip_p([-x for x in d]) == pytest.approx(1 + 2 / 32)


def test_mcnemar_is_the_binomial_tail_of_the_discordant_pairs():
    assert mcnemar_p(0, 0) == 1.0
    assert mcnemar_p(5, 0) == pytest.approx(1 / 32)
    assert mcnemar_p(7, 3) == pytest.approx(sum(math.comb(10, k) for k in range(7, 11)) / 1024)
    assert mcnemar_p(3, 7) > 0.9


def _run(d: Path, status: str = "done", **config) -> Path:
    d.mkdir(parents=True)
    base = {"env": "slide", "goal": "obj-0.03", "relabel": "futureactual", "seed": 0, "preset": "cpu"}
    (d / "config.json").write_text(json.dumps({**base, "threads": 1, "extra": {}, **config}))
    (d / "progress.json").write_text(json.dumps({"status": status, "episodes": 4000}))
    return d


def test_an_arm_is_one_finished_configuration_once_per_seed(tmp_path):
    runs = [_run(tmp_path / f"s{s}", seed=s, threads=1 + s % 2, extra={"n": s}) for s in range(3)]
    config, seeds = by_seed(runs)
    assert sorted(seeds) == [0, 1, 2] and config["goal"] == "obj-0.03"  # threads, extra may differ
    growing = _run(tmp_path / "growing", "running", seed=3)
    with pytest.raises(ValueError, match="not finished"):
        by_seed([*runs, growing])
    with pytest.raises(ValueError, match="both seed 1"):
        by_seed([*runs, _run(tmp_path / "again", seed=1)])
    with pytest.raises(ValueError, match="differs from .* in eval_every"):
        by_seed([*runs, _run(tmp_path / "other", seed=4, eval_every=50)])
    with pytest.raises(ValueError, match="different envs"):
        pair(config, {**config, "env": "push"})
