"""Two agents of one env side by side: a second copy of the scene, and a paired evaluation.

The paper's point is a comparison (OBJGRIP learns where OBJ does not), so the lab
rolls a second agent out from the same start seed to the same goal and shows it in a
copy of the scene beside the first, played by the same clock. `evaluate_pair` scores
both on the same episodes (episode k is `reset(seed=seed + k)` for each).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np

from agent.evaluate import evaluate_policy
from agent.policy import Policy
from agent.stats import mcnemar_p, paired_counts
from app.markdown import escape
from app.scene_cache import EnvScene
from app.simulator import Rollout
from scenes.markers import GoalMarkers
from scenes.viser_scene import MujocoScene

#: Where the second scene stands relative to the first (metres, world frame): beside
#: it along y, which the default camera sees side by side.
OFFSET = np.array([0.0, 1.6, 0.0])
LABEL_HEIGHT = 1.25


class CompareView:
    """The second agent's copy of the scene in one client: bodies, goal markers, labels."""

    def __init__(self, scene, env_scene: EnvScene, name_a: str, name_b: str, prefix: str = "/compare"):
        self.scene = scene
        self.frame = scene.add_frame(prefix, position=tuple(OFFSET), show_axes=False)
        self.bodies = MujocoScene(
            scene, env_scene.bodies, env_scene.look, prefix=f"{prefix}/mujoco", lit=False
        )
        self.markers = GoalMarkers(scene, prefix=f"{prefix}/markers")
        self.label_a = scene.add_label("/compare_label_a", f"A: {name_a}", position=(1.3, 0.75, LABEL_HEIGHT))
        self.label_b = scene.add_label(
            f"{prefix}/label_b", f"B: {name_b}", position=(1.3, 0.75, LABEL_HEIGHT)
        )

    def rename_a(self, name_a: str) -> None:
        """Agent A changed (Inspect tab) while comparing: the label must name the one playing."""
        self.label_a.text = f"A: {name_a}"

    def remove(self) -> None:
        self.bodies.remove()
        for h in (self.label_a, self.label_b, self.frame):
            h.remove()


def verdicts(a: Rollout, b: Rollout, k: int) -> str:
    """One line for frame k of both rollouts: each agent's step status, or its final verdict."""
    last = len(a.success) - 1
    if k == last:
        word = {True: "success", False: "failure"}
        return (
            f"**Final: A {word[a.final_success]} · B {word[b.final_success]}** (step {last}, seed {a.seed})"
        )
    state = {True: "reached", False: "not reached"}
    return f"Step {k}/{last}: A goal {state[bool(a.success[k])]} · B goal {state[bool(b.success[k])]}"


def evaluate_pair(
    a: Policy, b: Policy, episodes: int, seed: int, progress: Callable[[float], None]
) -> tuple[dict, dict]:
    """Coarse success of both agents on the same `episodes` episodes, each episode's outcome
    kept (`successes`) so the two pair episode by episode; progress in [0, 1]."""
    if a.env != b.env:
        raise ValueError(f"agents of different envs ({a.env}, {b.env}) cannot share episodes")
    ra = evaluate_policy(
        a, episodes, seed, progress=lambda done: progress(0.5 * done / episodes), per_episode=True
    )
    rb = evaluate_policy(
        b, episodes, seed, progress=lambda done: progress(0.5 + 0.5 * done / episodes), per_episode=True
    )
    return ra, rb


class _Stopped(Exception):
    """Stops an evaluation thread when its tab goes away or its agents change."""


class PairEvaluation:
    """At most one running paired evaluation per tab, in a thread of its own.

    The thread uses its own envs and only reads the two policies; its progress goes to
    the bar, its result back to the tab's worker through `done` (a command), so the tab
    keeps answering while it runs.
    """

    def __init__(self, bar, closed: threading.Event):
        self.bar = bar
        self.closed = closed
        self.thread: threading.Thread | None = None
        self._earlier: list[threading.Thread] = []  # stopped ones, still ending their episode
        # The current evaluation's number: `done` and `failed` hand it back, and news under
        # another (one stopped after it finished, its command still queued) is stale.
        self.ticket = 0
        self._stopped = threading.Event()
        self.open = False  # started, and neither finished (its news shown) nor stopped

    def finish(self, ticket: int) -> bool:
        """The worker is about to show `ticket`'s news: True if it is the open evaluation's."""
        if not self.open or ticket != self.ticket:
            return False
        self.open, self.bar.visible = False, False
        return True

    def start(
        self,
        a: Policy,
        b: Policy,
        episodes: int,
        seed: int,
        done: Callable[[int, dict, dict], None],
        failed: Callable[[int, str], None],
    ) -> None:
        if self.open:
            raise ValueError("an evaluation is already running")
        self.ticket += 1
        ticket, stopped = self.ticket, threading.Event()
        self._stopped, self.open = stopped, True
        self.bar.visible, self.bar.value = True, 0.0

        def progress(fraction: float) -> None:
            if self.closed.is_set() or stopped.is_set():
                raise _Stopped
            self.bar.value = 100.0 * fraction

        def run() -> None:
            try:
                ra, rb = evaluate_pair(a, b, episodes, seed, progress)
            except _Stopped:
                return
            except Exception as e:  # shown, never raised into a dead thread
                failed(ticket, f"{type(e).__name__}: {e}")
                return
            done(ticket, ra, rb)

        self._earlier = [t for t in (*self._earlier, self.thread) if t is not None and t.is_alive()]
        self.thread = threading.Thread(target=run, name="evaluate-pair", daemon=True)
        self.thread.start()

    def join(self, timeout: float) -> None:
        """Wait for the thread to see its tab closed (after its batch of episodes). One left inside
        MuJoCo or torch as the interpreter exits is stopped mid-call, and the C++ runtime
        then aborts the whole process ("terminate called without an active exception")."""
        deadline = time.monotonic() + timeout
        for thread in (*self._earlier, self.thread):
            if thread is not None:
                thread.join(max(0.0, deadline - time.monotonic()))

    def cancel(self) -> bool:
        """Stop the open evaluation (its agents are no longer the tab's), running or with its
        result on the way; True if there was one."""
        was, self.open = self.open, False
        self._stopped.set()
        self.ticket += 1  # a result already on its way is stale too
        if was:
            self.bar.visible = False
        return was


def evaluation_table(name_a: str, name_b: str, ra: dict, rb: dict, seed: int) -> str:
    """Both scores with their 95 % intervals, then the paired reading: on the same episodes
    only those one agent solved and the other did not weigh (McNemar's exact test)."""
    n = ra["episodes"]
    a_only, b_only = paired_counts(ra["successes"], rb["successes"])
    p = mcnemar_p(a_only, b_only, two_sided=True)
    verdict = (
        f"they differ on these episodes ({'A' if a_only > b_only else 'B'} better)"
        if p < 0.05
        else "these episodes do not tell them apart"
    )

    def row(label: str, name: str, r: dict) -> str:
        lo, hi = r["success_ci95"]
        score = f"{r['success_rate']:.2f} | {lo:.2f}-{hi:.2f}"
        return f"| {label}: {escape(name)} | {score} | {r['final_distance']:.3f} |\n"

    return (
        "| agent | coarse success | 95 % interval | final distance |\n|---|---|---|---|\n"
        f"{row('A', name_a, ra)}{row('B', name_b, rb)}\n"
        f"{n} episodes, start seeds {seed}..{seed + n - 1}, the same for both. Only A succeeded on "
        f"{a_only}, only B on {b_only}: McNemar's exact test, two-sided p = {p:.2g}, {verdict}."
    )
