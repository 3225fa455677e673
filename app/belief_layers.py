"""The value map and the success map as layers of one tab's scene (its worker calls these).

The value map is the critic's view of the current start (`app.value_map.value_map`), an
image on the table; the success map is the ground truth, real rollouts to a coarse grid,
as green (reached) and red (missed) dots. Both belong to one start, agent and height, so
the tab clears them whenever one of those changes.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from agent.policy import Policy
from app.simulator import Simulator
from app.value_map import ValueMap, goal_grid, success_map, value_map

VALUE_MAP_CELLS = 24
SUCCESS_MAP_CELLS = 5
REACHED, MISSED = (40, 200, 90), (230, 40, 40)


def _steps(n: float) -> str:
    """A legend's steps to success; at the value floor (-50) the estimate is infinite: never."""
    if not math.isfinite(n):
        return "never"
    k = int(float(n) + 0.5)
    return f"{k} step" if k == 1 else f"{k} steps"


class BeliefLayers:
    def __init__(self, scene):
        self.scene = scene
        self.value_layer = None
        self.success_layer = None
        self.value_map: ValueMap | None = None

    def clear(self) -> None:
        for layer in (self.value_layer, self.success_layer):
            if layer is not None:
                layer.remove()
        self.value_layer = self.success_layer = self.value_map = None

    def show_values(self, policy: Policy, sim: Simulator, z: float, seed: int) -> str:
        """Draw the critic's values of every goal in range at height z; returns the legend."""
        vm = value_map(policy, sim, n=VALUE_MAP_CELLS, z=z)
        low, high = sim.region_low, sim.region_high
        self.value_layer = self.scene.add_image(
            "/value_map",
            vm.image(),
            render_width=float(high[0] - low[0]),
            render_height=float(high[1] - low[1]),
            format="png",
            position=(float(low[0] + high[0]) / 2, float(low[1] + high[1]) / 2, z + 0.003),
            cast_shadow=False,
            receive_shadow=False,
        )
        self.value_map = vm
        lo, hi = float(vm.values.min()), float(vm.values.max())
        s_lo, s_hi = policy.steps_to_go(np.array([lo, hi]))
        return (
            f"Value of the start (seed {seed}) for each of {VALUE_MAP_CELLS}² goals: "
            f"**yellow** {hi:.1f} (about {_steps(s_hi)} to success) to **dark purple** {lo:.1f} "
            f"(about {_steps(s_lo)}; -50 means never). Rewards are -1 a step until the goal holds."
        )

    def show_successes(
        self, policy: Policy, sim: Simulator, z: float, seed: int, progress: Callable[[float], None]
    ) -> str:
        """Roll out to a grid of goals at height z and mark each; returns the legend."""
        if self.success_layer is not None:
            self.success_layer.remove()
        n = SUCCESS_MAP_CELLS
        reached, steps = success_map(policy, sim, n, z, progress=progress)
        points = sim.coarse.lead_point(goal_grid(sim.coarse, sim.region_low, sim.region_high, sim.goal, n, z))
        colors = np.where(reached.reshape(-1, 1), [REACHED], [MISSED]).astype(np.uint8)
        self.success_layer = self.scene.add_point_cloud(
            "/success_map", points.astype(np.float32), colors, point_size=0.02, point_shape="circle"
        )
        hits = int(reached.sum())
        return (
            f"Success map (start seed {seed}): **{hits}/{n * n}** goals reached (green), "
            f"{n * n - hits} missed (red); median {int(np.median(steps))} steps until the goal first held."
        )
