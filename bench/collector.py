"""Environment transitions/s of one FetchPush env against the physics bound.

    .venv/bin/python bench/collector.py --seconds 20     # ~1 minute; writes docs/RESULTS.md

The physics bound is what MuJoCo alone costs per transition: `mj_step` with 20
substeps from the very states the env passes through (recorded from the same
actions and resets, restored with `mj_setState`), nothing else. The gymnasium env and `agent.fastfetch`
are stepped with the same precomputed random actions and reset every 50 steps;
all three are measured interleaved in one process (best of rounds) so that machine
noise hits them alike.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path

import mujoco
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from agent.envs import EPISODE_STEPS, make_env  # noqa: E402
from agent.fastfetch import FastFetch  # noqa: E402
from bench.results import publish  # noqa: E402
from bench.timing import best_of_rounds  # noqa: E402


def stepper(kind: str, env_name: str) -> Callable[[int], None]:
    """A function running n transitions of `kind` (physics, gymnasium, fastfetch)."""
    env = make_env(env_name)
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (EPISODE_STEPS, 4))
    fast = FastFetch(env)
    if kind == "physics":
        m, d, nstep = fast.m, fast.d, fast.nstep
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        states = np.zeros((4 * EPISODE_STEPS, mujoco.mj_stateSize(m, spec)))
        for i in range(len(states)):  # the states right before each transition's physics
            if i % EPISODE_STEPS == 0:
                fast.reset(seed=i)
            fast._set_action(actions[i % EPISODE_STEPS])
            mujoco.mj_getState(m, d, states[i], spec)
            fast.step(actions[i % EPISODE_STEPS])
        k = [0]

        def run(n: int) -> None:
            for _ in range(n):
                mujoco.mj_setState(m, d, states[k[0]], spec)
                mujoco.mj_step(m, d, nstep=nstep)
                k[0] = (k[0] + 1) % len(states)

        return run
    step = env.step if kind == "gymnasium" else fast.step
    reset = env.reset if kind == "gymnasium" else fast.reset
    t = [0]

    def run(n: int) -> None:
        for _ in range(n):
            step(actions[t[0]])
            t[0] += 1
            if t[0] == EPISODE_STEPS:
                reset()
                t[0] = 0

    return run


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=20.0, help="measured seconds per stepper")
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--env", default="push")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    kinds = ("physics", "gymnasium", "fastfetch")
    runs = {k: stepper(k, args.env) for k in kinds}
    steps = {k: (lambda run=runs[k]: run(100)) for k in kinds}
    best = best_of_rounds(steps, args.seconds, args.rounds, per_call=100)
    bound = best["physics"]
    lines = [
        f"Command: `.venv/bin/python bench/collector.py --seconds {args.seconds:g}` "
        f"({time.strftime('%Y-%m-%d')}, {platform.processor() or platform.machine()}, one env, "
        f"{args.env}, best of {args.rounds} interleaved rounds).",
        "",
        "| stepper | transitions/s | of the physics bound |",
        "|---|---|---|",
        f"| physics bound (20 x mj_step) | {bound:.0f} | 100 % |",
        f"| gymnasium-robotics `env.step` | {best['gymnasium']:.0f} | "
        f"{100 * best['gymnasium'] / bound:.0f} % |",
        f"| `agent.fastfetch` (bit-identical) | {best['fastfetch']:.0f} | "
        f"{100 * best['fastfetch'] / bound:.0f} % |",
    ]
    publish("collector", "Collector speed against the physics bound", lines, write=not args.no_write)


if __name__ == "__main__":
    main()
