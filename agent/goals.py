"""Goal spaces and their Protoge maps.

A goal space says which goal a state achieves (`achieved`), when a goal counts as
reached (`success`) and how a coarse goal of the env is encoded in it (`protoge`).
The project's invariant is the subset property of the paper: a state that reaches
`protoge(a)` in a finer space also reaches `a` in the env's coarse space. Every map
here is affine (`protoge(c) = c @ matrix + offset`), which keeps the math pure numpy,
vectorized and easy to check.

Everything here is a pure function of arrays; no env is needed.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

ENVS = ("push", "pickandplace", "slide", "pushandreach", "reach")
OBJECT_ENVS = ("push", "pickandplace", "slide")

# Layout of the 25-D Fetch observation with an object (fixed by gymnasium-robotics).
GRIP = slice(0, 3)  # gripper (grip site) position
OBJECT = slice(3, 6)  # object position
REL = slice(6, 9)  # object_pos - grip_pos
GRIPPER_STATE = slice(9, 11)  # finger joint positions
OBJECT_ROT = slice(11, 14)  # euler angles
OBJECT_VELP = slice(14, 17)  # object linear velocity relative to the gripper, times dt
OBJECT_VELR = slice(17, 20)
GRIP_VELP = slice(20, 23)
GRIPPER_VEL = slice(23, 25)
#: A name per dim of the 25-D observation, for reports and the lab's readout.
OBS_NAMES = tuple(
    f"{part}.{axis}"
    for part, axes in (
        ("grip_pos", "xyz"),
        ("object_pos", "xyz"),
        ("object_rel_pos", "xyz"),
        ("gripper_state", "lr"),
        ("object_rot", "xyz"),
        ("object_velp", "xyz"),
        ("object_velr", "xyz"),
        ("grip_velp", "xyz"),
        ("gripper_vel", "lr"),
    )
    for axis in axes
)
OBS_DIM = {"push": 25, "pickandplace": 25, "slide": 25, "pushandreach": 25, "reach": 10}

#: Success threshold of the native Fetch goals, in metres.
COARSE_THRESHOLD = 0.05
#: Element-wise threshold for the dimensions a feature Protoge adds (the paper's 0.05).
FEATURE_THRESHOLD = 0.05

#: Where the OBJGRIP Protoge puts the gripper relative to the object target. Push and
#: Slide: just above the box (box half-height 0.025, so 0.05 is resting on its top
#: face), which is where a pushing gripper ends up. PickAndPlace: at the object, i.e.
#: grasping it, because the object must be carried there.
GRIP_OFFSET = {
    "push": (0.0, 0.0, 0.05),
    "slide": (0.0, 0.0, 0.05),
    "pickandplace": (0.0, 0.0, 0.0),
}
#: Finger positions the ALL Protoge asks for. Push and Slide block the gripper, so its
#: fingers sit at 0; PickAndPlace holds a 5 cm box, so each finger is ~0.025 open.
FINGERS = {"push": 0.0, "slide": 0.0, "pickandplace": 0.025, "pushandreach": 0.0}


@dataclass(frozen=True)
class Criterion:
    """One part of a success test: `norm(achieved[dims] - goal[dims]) < threshold`."""

    dims: tuple[int, ...]
    norm: Literal["l2", "linf"]
    threshold: float


#: Names of goal parts that the lab draws (the others it lists as text).
OBJECT_PART, GRIPPER_PART, FINGERS_PART = "object", "gripper", "fingers"
#: What each observation slice means as a goal part (ALL names all of them).
_OBS_PARTS = (
    (GRIP, GRIPPER_PART),
    (OBJECT, OBJECT_PART),
    (REL, "object - gripper"),
    (GRIPPER_STATE, FINGERS_PART),
    (OBJECT_ROT, "rotation"),
    (OBJECT_VELP, "object velocity"),
    (OBJECT_VELR, "object spin"),
    (GRIP_VELP, "gripper velocity"),
    (GRIPPER_VEL, "finger velocity"),
)


@dataclass(frozen=True)
class Part:
    """A named piece of a goal vector: which of its dims mean what."""

    name: str
    dims: tuple[int, ...]


@dataclass(frozen=True, eq=False)
class GoalSpace:
    """A goal space of one env: `achieved`, `success`, `reward` and the Protoge map."""

    env: str
    name: str
    #: Observation indices that make up the achieved goal; its length is `dim`.
    achieved_index: tuple[int, ...]
    criteria: tuple[Criterion, ...]
    #: Affine Protoge map from the env's coarse goal: (coarse_dim, dim) and (dim,).
    protoge_matrix: np.ndarray = field(repr=False)
    protoge_offset: np.ndarray = field(repr=False)

    @property
    def dim(self) -> int:
        return len(self.achieved_index)

    @property
    def parts(self) -> tuple[Part, ...]:
        """The goal's named parts, in goal order, derived from which observation dims it holds.

        So the lab and the markers ask for "the gripper target" instead of slicing
        `g[3:6]` or guessing the space from its name or size.
        """
        out = []
        for obs_slice, name in _OBS_PARTS:
            lo, hi = obs_slice.start, obs_slice.stop
            dims = tuple(i for i, o in enumerate(self.achieved_index) if lo <= o < hi)
            if dims:
                out.append(Part(name, dims))
        return tuple(sorted(out, key=lambda p: p.dims[0]))

    @property
    def lead(self) -> Part:
        """The part a goal is placed by: a click, the drawn goal range, the path shown.

        The object's target, or the gripper's where there is no object (Reach). By name,
        not position: ALL's first part is the gripper.
        """
        by_name = {p.name: p for p in self.parts}
        return by_name.get(OBJECT_PART) or by_name[GRIPPER_PART]

    def lead_point(self, goal: np.ndarray) -> np.ndarray:
        """The lead part of goal(s) (..., dim): (..., 3)."""
        return np.asarray(goal)[..., list(self.lead.dims)]

    def part(self, goal: np.ndarray, name: str) -> np.ndarray | None:
        """The `name` part of goal(s) (..., dim), or None when this space has no such part."""
        for p in self.parts:
            if p.name == name:
                return np.asarray(goal)[..., list(p.dims)]
        return None

    @property
    def obs_dim(self) -> int:
        return OBS_DIM[self.env]

    @property
    def coarse_dim(self) -> int:
        return self.protoge_matrix.shape[0]

    def achieved(self, obs: np.ndarray) -> np.ndarray:
        """(N, obs_dim) or (obs_dim,) -> (N, dim) or (dim,)."""
        obs = _checked(obs, self.obs_dim, f"{self.env} observation")
        return obs[..., list(self.achieved_index)]

    def success(self, achieved: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Whether each achieved goal reaches its goal: bool (N,) or a bool scalar."""
        achieved = _checked(achieved, self.dim, f"{self.label()} achieved goal")
        goal = _checked(goal, self.dim, f"{self.label()} goal")
        if achieved.shape != goal.shape and achieved.ndim == goal.ndim:
            raise ValueError(
                f"{self.label()}: achieved goal shape {achieved.shape} does not match goal shape {goal.shape}"
            )
        return self.success_unchecked(achieved, goal)

    def success_unchecked(self, achieved: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """`success` without input checks, for hot loops over trusted buffers."""
        ok = np.ones(np.broadcast_shapes(achieved.shape, goal.shape)[:-1], dtype=bool)
        for c in self.criteria:
            diff = achieved[..., list(c.dims)] - goal[..., list(c.dims)]
            if c.norm == "l2":
                ok &= np.linalg.norm(diff, axis=-1) < c.threshold
            else:
                ok &= np.all(np.abs(diff) < c.threshold, axis=-1)
        return ok

    def reward(self, achieved: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Sparse reward in {-1, 0}: 0 exactly when the goal is reached."""
        return self.success(achieved, goal).astype(np.float32) - 1.0

    def reward_unchecked(self, achieved: np.ndarray, goal: np.ndarray) -> np.ndarray:
        return self.success_unchecked(achieved, goal).astype(np.float32) - 1.0

    def protoge(self, coarse_goal: np.ndarray) -> np.ndarray:
        """Encode the env's coarse goals (N, coarse_dim) as goals of this space (N, dim)."""
        coarse_goal = _checked(coarse_goal, self.coarse_dim, f"{self.env} coarse goal")
        return coarse_goal @ self.protoge_matrix + self.protoge_offset

    def label(self) -> str:
        """The paper's name of the space, e.g. `OBJGRIP` or `OBJ-0.03`."""
        return self.name.upper()


def _checked(x: np.ndarray, last_dim: int, what: str) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim not in (1, 2) or x.shape[-1] != last_dim:
        raise ValueError(f"{what}: expected shape (N, {last_dim}) or ({last_dim},), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{what}: contains NaN or Inf")
    return x


def _range(s: slice) -> tuple[int, ...]:
    return tuple(range(s.start, s.stop))


def coarse_space_name(env: str) -> str:
    """The env's own goal space: the one its `is_success` uses."""
    _check_env(env)
    return {"pushandreach": "objgrip", "reach": "grip"}.get(env, "obj")


def space_names(env: str) -> tuple[str, ...]:
    """Goal spaces available for `env` (`obj-<eps>` stands for any eps in (0, 0.05])."""
    _check_env(env)
    if env == "reach":
        return ("grip",)
    if env == "pushandreach":
        return ("objgrip", "all")
    return ("obj", "objgrip", "all", "obj-<eps>")


def default_goal(env: str) -> str:
    """The space a run of `env` trains in unless told: OBJGRIP, the paper's Protoge, where the
    env has it; else its one space (Reach: the gripper's own goal)."""
    names = space_names(env)
    return "objgrip" if "objgrip" in names else names[0]


def _check_env(env: str) -> None:
    if env not in ENVS:
        raise ValueError(f"unknown env {env!r}; valid envs: {', '.join(ENVS)}")


_EPS = re.compile(r"^obj-(\d+(?:\.\d*)?|\.\d+)$")


def canonical_space_name(env: str, space: str) -> str:
    """Normalise user spellings: `OBJGRIP` -> `objgrip`, `obj-0.05` -> `obj`."""
    space = space.strip().lower()
    m = _EPS.match(space)
    if m and env in OBJECT_ENVS:
        eps = float(m.group(1))
        if not 0.0 < eps <= COARSE_THRESHOLD:
            raise ValueError(
                f"epsilon space {space!r}: threshold must be in (0, {COARSE_THRESHOLD}] "
                "to be a Protoge of the coarse goal (a looser ball is not a subset)"
            )
        return "obj" if eps == COARSE_THRESHOLD else f"obj-{eps:g}"
    return space


def goal_space(env: str, space: str) -> GoalSpace:
    """The goal space `space` of env `env`; raises ValueError naming the valid choices."""
    _check_env(env)
    name = canonical_space_name(env, space)
    valid = space_names(env)
    if env == "reach":
        if name == "grip":
            return GoalSpace(
                env,
                name,
                _range(GRIP),
                (Criterion(_range(GRIP), "l2", COARSE_THRESHOLD),),
                np.eye(3),
                np.zeros(3),
            )
    elif env == "pushandreach":
        if name in valid:
            return _pushandreach_space(name)
    else:
        if name == "obj" or _EPS.match(name):
            eps = COARSE_THRESHOLD if name == "obj" else float(name[4:])
            return GoalSpace(
                env,
                name,
                _range(OBJECT),
                (Criterion((0, 1, 2), "l2", eps),),
                np.eye(3),
                np.zeros(3),
            )
        if name == "objgrip":
            return _objgrip_space(env)
        if name == "all":
            return _all_space(env)
    raise ValueError(f"unknown goal space {space!r} for env {env!r}; valid: {', '.join(valid)}")


def _objgrip_space(env: str) -> GoalSpace:
    # Goal = [object_pos, grip_pos]; object part as the coarse goal, gripper part
    # element-wise, so S(protoge(g)) is the coarse ball intersected with a gripper box.
    offset = np.zeros(6)
    offset[3:] = GRIP_OFFSET[env]
    matrix = np.hstack([np.eye(3), np.eye(3)])  # object and gripper both follow g
    return GoalSpace(
        env,
        "objgrip",
        _range(OBJECT) + _range(GRIP),
        (
            Criterion((0, 1, 2), "l2", COARSE_THRESHOLD),
            Criterion((3, 4, 5), "linf", FEATURE_THRESHOLD),
        ),
        matrix,
        offset,
    )


def _all_criteria(grip_norm: Literal["l2", "linf"]) -> tuple[Criterion, ...]:
    """ALL's success test. The object part keeps the coarse ball, so the subset
    property holds whatever the other criteria say; they only shrink the set.

    object_rel_pos has no criterion of its own: it is object - gripper, which the object
    and gripper criteria already hold within 0.05 + 0.05 of its target per dim. The
    paper's 0.05 on it asked more of the difference than of the positions it is made of,
    and failed a quarter of the final states of an agent that solves Push.

    The object's Euler angles are left out of the test (the goal still carries them).
    The Fetch object is a cube: resting on any face, turned by any yaw, it is the same
    resting box, yet its Euler angles jump between such poses (by pi/2 when it tips,
    and the yaw drifts as it is pushed). The paper's 0.05 rad on all three failed 45 %
    of the final states of an agent that solves Push, an agent could meet it only by
    never turning the box, and a random push never shows it how (bench/all_criteria.py
    measures this; docs/RESULTS.md has the numbers and the curves).
    """
    velocities = _range(OBJECT_VELP) + _range(OBJECT_VELR) + _range(GRIP_VELP) + _range(GRIPPER_VEL)
    return (
        Criterion(_range(OBJECT), "l2", COARSE_THRESHOLD),
        Criterion(_range(GRIP), grip_norm, FEATURE_THRESHOLD),
        Criterion(_range(GRIPPER_STATE), "linf", FEATURE_THRESHOLD),
        Criterion(velocities, "linf", FEATURE_THRESHOLD),
    )


def _all_space(env: str) -> GoalSpace:
    # State-goal: the whole observation. Positions as in OBJGRIP; object_rel_pos made
    # consistent with them (object - gripper = -offset); fingers as FINGERS says;
    # rotation and all velocities 0, as in the paper (a resting, upright object); what
    # success then asks of each part is `_all_criteria`'s to say.
    off = np.asarray(GRIP_OFFSET[env])
    matrix = np.zeros((3, 25))
    matrix[:, OBJECT] = np.eye(3)
    matrix[:, GRIP] = np.eye(3)
    offset = np.zeros(25)
    offset[GRIP] = off
    offset[REL] = -off
    offset[GRIPPER_STATE] = FINGERS[env]
    return GoalSpace(env, "all", tuple(range(25)), _all_criteria("linf"), matrix, offset)


def _pushandreach_space(name: str) -> GoalSpace:
    # PushAndReach's coarse goal is already [box target, gripper target] with both parts
    # L2 < 0.05, so its OBJGRIP space is the native one and the map is the identity.
    if name == "objgrip":
        return GoalSpace(
            "pushandreach",
            "objgrip",
            _range(OBJECT) + _range(GRIP),
            (
                Criterion((0, 1, 2), "l2", COARSE_THRESHOLD),
                Criterion((3, 4, 5), "l2", COARSE_THRESHOLD),
            ),
            np.eye(6),
            np.zeros(6),
        )
    if name != "all":  # a name added to space_names needs its own case here
        raise ValueError(f"pushandreach has no goal space {name!r} built")
    # ALL: the gripper part keeps the native L2 ball (an element-wise box would be a
    # superset of it and break the subset property); object_rel_pos = box - gripper.
    matrix = np.zeros((6, 25))
    matrix[0:3, OBJECT] = np.eye(3)
    matrix[3:6, GRIP] = np.eye(3)
    matrix[0:3, REL] = np.eye(3)
    matrix[3:6, REL] = -np.eye(3)
    offset = np.zeros(25)
    offset[GRIPPER_STATE] = FINGERS["pushandreach"]
    return GoalSpace("pushandreach", "all", tuple(range(25)), _all_criteria("l2"), matrix, offset)
