"""Goal spaces: the subset property of every Protoge map, and input checks."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from agent.goals import OBS_DIM, coarse_space_name, goal_space

PAIRS = [
    (env, space)
    for env in ("push", "pickandplace", "slide")
    for space in ("obj", "objgrip", "all", "obj-0.03", "obj-0.01")
] + [("pushandreach", "objgrip"), ("pushandreach", "all"), ("reach", "grip")]
FINER = [(e, s) for e, s in PAIRS if s != coarse_space_name(e)]

unit = st.floats(-1.0, 1.0, exclude_min=True, exclude_max=True)
# Fractions of the threshold, biased by hypothesis towards 0 and the edge.
frac = st.floats(0.0, 1.0, exclude_max=True)


def _state_reaching(space, goal, directions, fracs, rest):
    """An observation whose achieved goal lies inside `goal`'s success set."""
    obs = rest.copy()
    ach = goal.copy()
    for i, c in enumerate(space.criteria):
        dims = list(c.dims)
        d = directions[dims]
        if c.norm == "l2":
            n = np.linalg.norm(d)
            if n > 0:
                ach[dims] += d / n * fracs[i] * c.threshold
        else:
            ach[dims] += d * c.threshold
    obs[list(space.achieved_index)] = ach
    return obs


@pytest.mark.parametrize("env,space_name", PAIRS)
@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_protoge_success_implies_coarse_success(env, space_name, data):
    space = goal_space(env, space_name)
    coarse = goal_space(env, coarse_space_name(env))
    a = data.draw(arrays(np.float64, space.coarse_dim, elements=st.floats(-2, 2)))
    directions = data.draw(arrays(np.float64, space.dim, elements=unit))
    fracs = data.draw(arrays(np.float64, len(space.criteria), elements=frac))
    rest = data.draw(arrays(np.float64, OBS_DIM[env], elements=st.floats(-3, 3)))
    g = space.protoge(a)
    s = _state_reaching(space, g, directions, fracs, rest)
    fine_ok = bool(space.success(space.achieved(s), g))
    if fine_ok:
        assert coarse.success(coarse.achieved(s), a)
    # Rounding at the very edge may push a constructed state out; it must stay rare.
    assert fine_ok or np.max(fracs) > 0.999999 or np.max(np.abs(directions)) > 0.999999


@pytest.mark.parametrize("env,space_name", PAIRS)
def test_subset_property_batched(env, space_name):
    """The same property over many random states at once, vectorized."""
    rng = np.random.default_rng(0)
    space = goal_space(env, space_name)
    coarse = goal_space(env, coarse_space_name(env))
    n = 20000
    a = rng.uniform(-1, 1, (n, space.coarse_dim))
    g = space.protoge(a)
    obs = rng.uniform(-1, 1, (n, OBS_DIM[env]))
    # Half the states are placed near the Protoge, just past the tightest threshold.
    scale = 1.1 * min(c.threshold for c in space.criteria)
    near = g + rng.uniform(-scale, scale, g.shape)
    obs[: n // 2, list(space.achieved_index)] = near[: n // 2]
    fine = space.success(space.achieved(obs), g)
    assert fine.sum() > 100, "too few states reached the Protoge to test anything"
    assert np.all(coarse.success(coarse.achieved(obs[fine]), a[fine]))


@pytest.mark.parametrize("env,space_name", FINER)
def test_finer_space_is_strictly_finer(env, space_name):
    """Some states reach the coarse goal but not its Protoge."""
    rng = np.random.default_rng(1)
    space = goal_space(env, space_name)
    coarse = goal_space(env, coarse_space_name(env))
    a = rng.uniform(-1, 1, (5000, space.coarse_dim))
    obs = rng.uniform(-0.5, 0.5, (5000, OBS_DIM[env]))
    obs[:, list(coarse.achieved_index)] = a + rng.uniform(-0.028, 0.028, a.shape)
    coarse_ok = coarse.success(coarse.achieved(obs), a)
    fine_ok = space.success(space.achieved(obs), space.protoge(a))
    assert coarse_ok.all()
    assert not fine_ok.all()


def test_objgrip_protoge_places_gripper_above_box():
    g = np.array([[1.3, 0.7, 0.425]])
    np.testing.assert_allclose(goal_space("push", "objgrip").protoge(g), [[1.3, 0.7, 0.425, 1.3, 0.7, 0.475]])
    np.testing.assert_allclose(goal_space("pickandplace", "objgrip").protoge(g)[0, 3:], g[0])
    all_goal = goal_space("push", "all").protoge(g)[0]
    np.testing.assert_allclose(all_goal[6:9], [0, 0, -0.05])  # object - gripper
    np.testing.assert_allclose(all_goal[11:], 0)  # rotation and velocities


@pytest.mark.parametrize("env", ["push", "pickandplace", "pushandreach"])
def test_all_accepts_any_resting_pose_of_the_cube_at_its_target(env):
    """A cube that tipped onto another face or turned while pushed is still the resting
    box the Protoge asks for: ALL's success ignores the Euler angles (goals.py says why)."""
    space = goal_space(env, "all")
    coarse = np.array([1.3, 0.7, 0.425] + ([1.25, 0.8, 0.6] if env == "pushandreach" else []))
    state = space.protoge(coarse).copy()
    for rot in ([np.pi / 2, 0.0, 0.0], [0.0, -np.pi / 2, 0.0], [0.0, 0.0, 0.7], [np.pi, 0.3, -2.0]):
        state[11:14] = rot
        assert space.success(state, space.protoge(coarse))
    moving = state.copy()
    moving[14] = 0.06  # the object still moving (velp x dt) is not at rest
    assert not space.success(moving, space.protoge(coarse))
    grip_off = state.copy()
    grip_off[0:3] += 0.06  # the gripper away from its target (object - gripper follows it)
    grip_off[6:9] -= 0.06
    assert not space.success(grip_off, space.protoge(coarse))


def test_reward_is_sparse_float32():
    s = goal_space("push", "obj")
    r = s.reward(np.array([[0, 0, 0], [1, 1, 1]]), np.array([[0, 0, 0.01], [0, 0, 0]]))
    assert r.dtype == np.float32
    np.testing.assert_array_equal(r, [0, -1])


def test_epsilon_space_threshold():
    s = goal_space("slide", "obj-0.03")
    assert s.dim == 3 and s.criteria[0].threshold == 0.03
    assert goal_space("slide", "OBJ-0.05").name == "obj"
    with pytest.raises(ValueError, match="subset"):
        goal_space("slide", "obj-0.07")


@pytest.mark.parametrize(
    "env,space,match",
    [
        ("push", "nope", "valid: obj, objgrip, all"),
        ("pusj", "obj", "valid envs: push"),
        ("reach", "objgrip", "valid: grip"),
        ("pushandreach", "obj", "valid: objgrip, all"),
    ],
)
def test_unknown_names_list_the_valid_ones(env, space, match):
    with pytest.raises(ValueError, match=match):
        goal_space(env, space)


def test_bad_shapes_and_nan_are_refused():
    s = goal_space("push", "objgrip")
    with pytest.raises(ValueError, match=r"expected shape \(N, 25\)"):
        s.achieved(np.zeros((4, 24)))
    with pytest.raises(ValueError, match=r"expected shape \(N, 3\)"):
        s.protoge(np.zeros((2, 6)))
    with pytest.raises(ValueError, match="NaN"):
        s.protoge(np.array([np.nan, 0, 0]))
    with pytest.raises(ValueError, match="NaN"):
        s.success(np.zeros(6), np.array([0, 0, 0, np.inf, 0, 0]))
    with pytest.raises(ValueError, match="does not match"):
        s.success(np.zeros((3, 6)), np.zeros((2, 6)))
    with pytest.raises(ValueError, match=r"expected shape"):
        s.success(np.zeros((2, 2, 6)), np.zeros((2, 2, 6)))


def test_goal_spaces_name_their_parts():
    """The lab finds "the gripper target" by name, never by slicing a literal range."""
    g = np.arange(25.0)
    al = goal_space("push", "all")
    np.testing.assert_array_equal(al.part(g, "gripper"), g[0:3])
    np.testing.assert_array_equal(al.part(g, "object"), g[3:6])
    assert [p.name for p in al.parts][:4] == ["gripper", "object", "object - gripper", "fingers"]
    assert sum(len(p.dims) for p in al.parts) == 25
    og = goal_space("push", "objgrip")
    np.testing.assert_array_equal(og.part(g[:6], "gripper"), g[3:6])
    assert goal_space("push", "obj").part(g[:3], "gripper") is None
    par = goal_space("pushandreach", "objgrip")
    assert [p.name for p in par.parts] == ["object", "gripper"]


def test_the_lead_part_is_the_object_target_or_else_the_gripper():
    """Clicks, the goal range and the path follow the object (Reach: the gripper), in every space."""
    g = np.arange(25.0)
    assert goal_space("push", "all").lead.name == "object"  # ALL lists the gripper first
    np.testing.assert_array_equal(goal_space("push", "all").lead_point(g), g[3:6])
    assert goal_space("pushandreach", "objgrip").lead.name == "object"
    assert goal_space("reach", "grip").lead.name == "gripper"
    for env in ("push", "pickandplace", "slide"):
        np.testing.assert_array_equal(goal_space(env, coarse_space_name(env)).lead_point(g[:3]), g[:3])


@pytest.mark.parametrize("env,space_name", PAIRS)
def test_the_subset_check_passes_every_shipped_space(env, space_name):
    from agent.protoge_check import check_subset

    result = check_subset(goal_space(env, space_name), samples=4000)
    assert result.holds, (result.reached, result.states[:3])
    assert result.reached > 3000  # almost every sample landed inside the Protoge's set


def test_the_subset_check_finds_protoges_that_are_not_subsets():
    """Three ways to get a Protoge wrong, each caught with counterexamples to show."""
    from dataclasses import replace

    from agent.goals import Criterion
    from agent.protoge_check import check_subset

    obj, objgrip = goal_space("push", "obj"), goal_space("push", "objgrip")
    wrong = {
        # an element-wise box around the target holds the ball's corners: a superset
        "box instead of ball": replace(obj, criteria=(Criterion((0, 1, 2), "linf", 0.05),)),
        "looser ball": replace(obj, criteria=(Criterion((0, 1, 2), "l2", 0.06),)),
        # the gripper alone says nothing of where the object is
        "object left free": replace(objgrip, criteria=objgrip.criteria[1:]),
        # a ball over object and velocities reaches 0.055 along the object alone
        "wide ball over many dims": replace(
            goal_space("push", "all"),
            criteria=(Criterion(tuple(range(3, 6)) + tuple(range(14, 25)), "l2", 0.055),),
        ),
    }
    for what, space in wrong.items():
        result = check_subset(space, samples=4000)
        assert not result.holds and len(result.states) > 0, what
        coarse = goal_space("push", "obj")
        assert result.reached > 2000, what
        assert not coarse.success(coarse.achieved(result.states), result.goals).any(), what
        assert space.success(space.achieved(result.states), space.protoge(result.goals)).all(), what


def test_the_subset_check_refuses_criteria_that_share_dims():
    """Sampled one criterion at a time, a shared dim would keep only the last one's sample:
    a box of 0.03 inside a ball of 0.06 would hide the box's corners at 0.052."""
    from dataclasses import replace

    from agent.goals import Criterion
    from agent.protoge_check import check_subset

    both = (Criterion((0, 1, 2), "linf", 0.03), Criterion((0, 1, 2), "l2", 0.06))
    with pytest.raises(ValueError, match="criteria 0 and 1 both test goal dim 0"):
        check_subset(replace(goal_space("push", "obj"), criteria=both))
