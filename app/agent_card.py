"""What a trained agent is: its goal space, relabelling, preset, training, test score and curve.

Read from the agent's directory (a shipped `checkpoints/NAME` or a run directory) with
the safe readers, since anyone may have written those files.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agent import rundir
from agent.labels import paper_label
from agent.stats import wilson_interval
from app.markdown import escape

EVAL = "eval.json"


@dataclass(frozen=True)
class AgentCard:
    markdown: str
    episodes: np.ndarray  # (K,) curve x: training episodes at each evaluation
    success: np.ndarray  # (K,) coarse test success there
    # (K,) its 95 % interval: a 24-episode test that reads 19 of 24 (0.79) spans 0.60-0.91,
    # and the band shows that a dip of that size is the test, not the agent. NaN where the
    # run's files make no count of successes.
    low: np.ndarray
    high: np.ndarray


def _successes(rate: Any, episodes: Any) -> int | None:
    """How many of `episodes` episodes the rate counts, or None where the numbers (from a file
    anyone may have written) make no such count."""
    if isinstance(episodes, bool) or not isinstance(episodes, int) or not 1 <= episodes <= 10**9:
        return None  # (a count of 10**400 episodes would overflow the float arithmetic)
    if isinstance(rate, bool) or not isinstance(rate, int | float):
        return None
    k = rate * episodes
    return round(k) if 0 <= k <= episodes and abs(k - round(k)) < 1e-6 else None


def _interval(rate: Any, episodes: Any) -> str:
    """The score's 95 % interval, worked out from the rate and the episodes (eval.json files
    older than `success_ci95` have both), or nothing where the file's numbers make none."""
    k = _successes(rate, episodes)
    if k is None:
        return ""
    lo, hi = wilson_interval(k, episodes)
    return f" (95 % interval {lo:.2f}-{hi:.2f})"


def _band(success: np.ndarray, tests: Any) -> tuple[np.ndarray, np.ndarray]:
    """Each test's interval over the run's `tests` test episodes (the config's `eval_episodes`)."""
    counts = [_successes(float(v), tests) for v in success]
    ends = [wilson_interval(k, tests) if k is not None else (np.nan, np.nan) for k in counts]
    return np.array([e[0] for e in ends], dtype=np.float64), np.array([e[1] for e in ends], dtype=np.float64)


def _text(d: dict[str, Any], key: str, missing: str = "?") -> str:
    """A field of a file anyone may have written, inert in markdown whatever its type."""
    return escape(str(d.get(key, missing)))


def _loaded(source: Any) -> str:
    """What the trainer loaded from the source (older runs did not record it): the path may
    hold another agent by now, the weights' hash and episode count say which one it was."""
    if not isinstance(source, dict) or not isinstance(source.get("sha256"), str):
        return ""
    return (
        f", which then held {_text(source, 'env')}/{_text(source, 'goal_space')} at "
        f"{_text(source, 'episodes')} episodes (weights sha256 {escape(source['sha256'][:12])})"
    )


def agent_card(name: str, directory: Path, meta: dict[str, Any]) -> AgentCard:
    env, space, relabel = (
        str(meta.get("env", "?")),
        str(meta.get("goal_space", "?")),
        str(meta.get("relabel", "?")),
    )
    try:
        label = paper_label(env, space, relabel)
    except (ValueError, KeyError):
        label = f"{space}/{relabel}"
    rows = [
        f"**{escape(name)}**: {escape(env)}, **{escape(label)}**",
        f"goal space {escape(space.upper())}, relabel {escape(relabel)}, preset {_text(meta, 'preset')}",
        f"trained {_text(meta, 'episodes')} episodes ({_text(meta, 'env_steps')} env steps), "
        f"width {_text(meta, 'hidden')}, {_text(meta, 'amp', 'none')}",
    ]
    config = meta.get("config") if isinstance(meta.get("config"), dict) else {}
    extra = config.get("extra") if isinstance(config.get("extra"), dict) else {}
    if isinstance(extra.get("init"), str):
        # A transfer or a continuation: without this row its episode count and curve
        # read as the whole of its training.
        init = extra["init"]
        start = (
            f"continued from an earlier version of this agent ({escape(init)})"
            if Path(init.split("@")[0].split(" ")[0]).name == name
            else f"started from {escape(init)} (weights and normalizers)"
        )
        rows.append(
            f"{start}{_loaded(extra.get('init_source'))}, so the episodes and curve here are those after it"
        )
    try:
        ev = rundir.read_json_object(directory / EVAL)
    except rundir.UnreadableFile as e:
        ev, rows = {}, [*rows, f"eval.json unreadable ({escape(str(e))})"]
    if isinstance(ev.get("success_rate"), int | float):
        rows.append(
            f"coarse success **{ev['success_rate']:.3g}**{_interval(ev['success_rate'], ev.get('episodes'))}"
            f" on {_text(ev, 'episodes')} episodes of the unmodified env"
            f" (seed {_text(ev, 'seed')}; `protoge eval`)"
        )
    metrics = rundir.read_metrics(directory / rundir.METRICS)
    if metrics:
        rows.append(
            f"last {_text(config, 'eval_episodes')}-episode test in training: "
            f"{metrics[-1]['test_success']:.2f} at {_text(metrics[-1], 'episodes')} episodes"
        )
    episodes = np.array([m["episodes"] for m in metrics], dtype=np.float64)
    success = np.array([m["test_success"] for m in metrics], dtype=np.float64)
    return AgentCard("  \n".join(rows), episodes, success, *_band(success, config.get("eval_episodes")))
