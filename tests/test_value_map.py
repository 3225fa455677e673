"""The value map: one batched critic pass that ranks goals as real rollouts do."""

import numpy as np
import pytest

from agent.policy import load_policy
from app.simulator import Simulator
from app.value_map import goal_grid, rank_correlation, success_map, value_map
from tests.conftest import REPO


def test_goal_grid_moves_only_the_object_part():
    sim = Simulator("pushandreach")
    goals = goal_grid(sim.coarse, sim.region_low, sim.region_high, sim.goal, 3, 0.5)
    assert goals.shape == (9, 6)
    np.testing.assert_allclose(goals[:, 3:], np.repeat(sim.goal[None, 3:], 9, axis=0))  # gripper target kept
    np.testing.assert_allclose(goals[:3, 0], np.linspace(sim.low[0], sim.high[0], 3))  # x along a row
    np.testing.assert_allclose(goals[::3, 1], np.linspace(sim.low[1], sim.high[1], 3))  # y down the rows
    assert np.all(goals[:, 2] == 0.5)
    sim.close()


def test_reach_places_goals_by_its_lead_part_the_gripper():
    """Reach has no object: its goals, range and path are the gripper's (GoalSpace.lead)."""
    sim = Simulator("reach")
    assert sim.coarse.lead.name == "gripper"
    np.testing.assert_allclose(sim.region_low, sim.low)
    goals = goal_grid(sim.coarse, sim.region_low, sim.region_high, sim.goal, 2, 0.6)
    np.testing.assert_allclose(goals[:, 0], [sim.low[0], sim.high[0]] * 2)
    assert np.all(goals[:, 2] == 0.6)
    sim.close()


def test_rank_correlation():
    assert rank_correlation([1, 2, 3, 4], [10, 20, 30, 40]) == 1.0
    assert rank_correlation([1, 2, 3, 4], [4, 3, 2, 1]) == -1.0
    assert abs(rank_correlation([1, 1, 2, 2], [0, 1, 0, 1])) < 1e-12


@pytest.mark.parametrize("start", [7, 11])
def test_the_shipped_push_agents_values_rank_goals_as_its_rollouts_do(start):
    policy = load_policy(REPO / "checkpoints" / "push-objgrip-futureactual")
    sim = Simulator("push")
    sim.reset(start)
    vm = value_map(policy, sim, n=5)
    assert vm.values.shape == (5, 5) and np.all(vm.values <= 0) and np.all(vm.values >= -50)
    image = vm.image()
    assert image.shape == (5, 5, 3) and image.dtype == np.uint8
    reached, steps = success_map(policy, sim, n=5)
    assert reached.sum() > 0
    # Higher value, fewer steps to the goal: the critic orders goals as the rollouts do.
    rho = rank_correlation(vm.values, -steps)
    assert rho > 0, (rho, vm.values.round(1), steps)
    sim.close()


def test_the_legend_says_never_at_the_value_floor():
    from app.belief_layers import _steps

    # Policy.value clips at -50, where steps to go is infinite: the legend must not crash.
    assert _steps(float("inf")) == "never"
    assert _steps(1.0) == "1 step" and _steps(2.5) == "3 steps"
