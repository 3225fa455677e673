"""Learning curves from run directories: coarse test success vs episodes, by config."""

from __future__ import annotations

import io
import json
from collections import defaultdict
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from agent.checkpoint import atomic_write_bytes
from agent.config import preset
from agent.labels import paper_label

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure


def run_label(config: dict) -> str:
    label = paper_label(config["env"], config["goal"], config["relabel"])
    if config.get("extra", {}).get("init"):
        label += " (transfer)"
    default_amp = preset(config.get("preset", "paper"), config["env"], goal=config["goal"]).amp
    if config.get("amp", default_amp) != default_amp:  # e.g. the cpu preset run in fp32
        label += f" [amp={config['amp']}]"
    return f"{config['env']} {label}"


def expand_runs(paths: list[Path]) -> list[Path]:
    """Run directories among `paths`; a sweep's output directory stands for its runs.

    Files (e.g. a sweep's `*.log` next to its runs, as a shell glob passes them) are skipped.
    """
    out = []
    for p in map(Path, paths):
        if (p / "config.json").is_file():
            out.append(p)
        elif p.is_dir():
            out += sorted(d for d in p.iterdir() if (d / "config.json").is_file())
    return out


def load_curves(run_dirs: list[Path]) -> dict[str, list[tuple[np.ndarray, np.ndarray]]]:
    """label -> [(episodes, test_success)] per run (seed)."""
    groups: dict[str, list[tuple[np.ndarray, np.ndarray]]] = defaultdict(list)
    for d in expand_runs(run_dirs):
        try:
            config = json.loads((d / "config.json").read_text())
            lines = [json.loads(x) for x in (d / "metrics.jsonl").read_text().splitlines() if x.strip()]
        except (OSError, ValueError, KeyError) as e:
            raise ValueError(f"{d}: not a run directory with config.json and metrics.jsonl ({e})") from None
        if lines:
            groups[run_label(config)].append(
                (np.array([m["episodes"] for m in lines]), np.array([m["test_success"] for m in lines]))
            )
    return dict(groups)


def episodes_to(curve: tuple[np.ndarray, np.ndarray], level: float) -> int | None:
    """First evaluated episode count at which test success reached `level`."""
    x, y = curve
    hit = np.nonzero(y >= level)[0]
    return int(x[hit[0]]) if hit.size else None


def draw(ax: Axes, groups: dict[str, list[tuple[np.ndarray, np.ndarray]]]) -> dict[str, dict]:
    """One mean line per label and, over several seeds, a min/max band in the line's colour."""
    summary = {}
    for label, curves in sorted(groups.items()):
        n = min(len(x) for x, _ in curves)
        x = curves[0][0][:n]
        ys = np.stack([y[:n] for _, y in curves])
        (line,) = ax.plot(
            x, ys.mean(0), label=f"{label} ({len(curves)} seed{'s' if len(curves) > 1 else ''})"
        )
        if len(curves) > 1:
            ax.fill_between(x, ys.min(0), ys.max(0), color=line.get_color(), alpha=0.2)
        summary[label] = {
            "seeds": len(curves),
            "episodes_to_0.5": [episodes_to(c, 0.5) for c in curves],
            "episodes_to_0.9": [episodes_to(c, 0.9) for c in curves],
            "final": [float(c[1][-1]) for c in curves],
        }
    return summary


def save_png(fig: Figure, out: Path, dpi: int) -> None:
    """Render in memory, then write atomically: a crash never leaves half a figure."""
    import matplotlib.pyplot as plt

    png = io.BytesIO()
    fig.savefig(png, format="png", dpi=dpi)
    plt.close(fig)
    atomic_write_bytes(out, png.getvalue())


def plot(run_dirs: list[Path], out: Path, title: str | None = None) -> dict[str, dict]:
    """Mean and min/max band over seeds per label; returns a summary per label."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = load_curves(run_dirs)
    if not groups:
        raise ValueError("no metrics to plot in the given run directories")
    fig, ax = plt.subplots(figsize=(7, 4.2))
    summary = draw(ax, groups)
    ax.set_xlabel("training episodes")
    ax.set_ylabel("coarse test success")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    if title:
        ax.set_title(title)
    fig.tight_layout()
    save_png(fig, Path(out), dpi=120)
    return summary
