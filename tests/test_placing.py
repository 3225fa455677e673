"""Where a click puts a goal: the part placed, its plane, and the rest of the goal kept."""

import numpy as np
import pytest

from agent.goals import goal_space
from app.placing import Placement, part_name
from app.simulator import GoalError

# PushAndReach's goal range, as agent.envs.goal_bounds gives it: box target on the table, gripper in the air.
LOW = np.array([1.19, 0.59, 0.425, 1.21, 0.60, 0.416])
HIGH = np.array([1.49, 0.89, 0.425, 1.51, 0.90, 0.716])
COARSE = goal_space("pushandreach", "objgrip")
DOWN = np.array([0.0, 0.0, -1.0])


def test_each_part_is_placed_in_its_own_range_and_the_other_part_stays():
    box, grip = (Placement.of(COARSE, LOW, HIGH, name) for name in ("object", "gripper"))
    assert not box.in_air and grip.in_air
    goal = np.array([1.3, 0.7, 0.425, 1.35, 0.75, 0.6])
    moved = grip.place(goal, grip.click_point(np.array([1.4, 0.8, 2.0]), DOWN, height=0.1))
    np.testing.assert_allclose(moved, [1.3, 0.7, 0.425, 1.4, 0.8, 0.516])
    moved = box.place(goal, box.click_point(np.array([1.25, 0.65, 2.0]), DOWN, height=0.1))
    np.testing.assert_allclose(moved, [1.25, 0.65, 0.425, 1.35, 0.75, 0.6])  # a flat range ignores the height
    assert grip.height_of(goal) == pytest.approx(0.6 - 0.416)
    assert grip.height_of(np.array([0, 0, 0, 0, 0, 5.0])) == pytest.approx(0.3)  # within the part's range
    assert grip.height_range == pytest.approx((0.0, 0.3)) and box.height_range == (0.0, 0.0)
    with pytest.raises(ValueError, match=r"Height must be in \[0, 0.30\] for the gripper target, got 0.4"):
        grip.check_height(0.4)  # a plane above the range's top would refuse every click
    with pytest.raises(ValueError, match="pushandreach goals have no fingers part"):
        Placement.of(COARSE, LOW, HIGH, "fingers")


def test_an_oblique_click_lands_on_the_raised_plane_and_the_sky_is_refused():
    grip = Placement.of(COARSE, LOW, HIGH, "gripper")
    z = 0.416 + 0.2
    p = grip.click_point(np.array([1.3, 0.2, 2.0]), np.array([0.0, 0.5, -1.0]), height=0.2)
    np.testing.assert_allclose(p, [1.3, 0.2 + 0.5 * (2.0 - z), z])
    for origin, direction in (([1.3, 0.7, 2.0], [0, 0, 1.0]), ([0.0, 0.7, 2.0], [1.0, 0, -0.001])):
        with pytest.raises(GoalError, match="click the table, not the sky"):
            grip.click_point(np.array(origin), np.array(direction), height=0.2)


@pytest.mark.parametrize("label", ["gripper", 3, None, "target"])
def test_a_place_label_must_name_a_target(label):
    with pytest.raises(ValueError, match="Place must name a goal part's target"):
        part_name(label)
    assert part_name("gripper target") == "gripper"
