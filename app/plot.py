"""Learning curves from run directories: coarse test success vs episodes, by config."""

from __future__ import annotations

import functools
import io
import json
import textwrap
from collections import defaultdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from agent.checkpoint import atomic_write_bytes
from agent.config import EXECUTION_FIELDS, RELABEL_STRATEGIES, preset
from agent.goals import canonical_space_name
from agent.labels import paper_label
from agent.rundir import CONFIG, METRICS, UnreadableFile, read_json_object, read_metrics

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

TITLE_WIDTH = 70  # characters of a title line that fit the 7-inch figure
#: What `--out` may name: a raster for a README, vectors for a paper.
FIGURE_FORMATS = ("png", "svg", "pdf")


def figure_format(out: Path) -> str:
    """The format `out`'s suffix names; checked before any curve is read, so a typo costs nothing."""
    fmt = out.suffix.lower().lstrip(".")
    if fmt not in FIGURE_FORMATS:
        *rest, last = (f".{f}" for f in FIGURE_FORMATS)
        raise ValueError(f"{out}: a figure file must end in {', '.join(rest)} or {last}")
    return fmt


def run_label(config: dict[str, Any]) -> str:
    """Legend label of a run's config.json; ValueError naming the field when it cannot be made."""
    for key in ("env", "goal", "relabel"):
        if not isinstance(config.get(key), str):
            raise ValueError(f"{CONFIG}: {key!r} must be a string, got {config.get(key)!r}")
    if config["relabel"] not in RELABEL_STRATEGIES:
        raise ValueError(
            f"{CONFIG}: unknown relabel {config['relabel']!r}; valid: {', '.join(RELABEL_STRATEGIES)}"
        )
    extra = config.get("extra", {})
    if not isinstance(extra, dict) or not isinstance(config.get("preset", "paper"), str):
        raise ValueError(f"{CONFIG}: 'extra' must be an object and 'preset' a string")
    try:
        label = paper_label(config["env"], config["goal"], config["relabel"])
        preset(config.get("preset", "paper"), config["env"], goal=config["goal"])
    except ValueError as e:  # unknown env, goal space or preset
        raise ValueError(f"{CONFIG}: {e}") from None
    if _source(config):
        label += " (transfer)"
    return f"{config['env']} {label}"


#: config.json fields that do not make two runs two curves: the seed (what a band spans),
#: the budget, how often and how long it was tested, the transfer source's path (the label
#: says "transfer"), and where its work ran. Runs that agree on every other field are seeds
#: of one curve; the label names the fields where they do not.
NOT_THE_CURVE = frozenset({"seed", "episodes", "eval_every", "eval_episodes", "extra", *EXECUTION_FIELDS})

Curve = tuple[np.ndarray, np.ndarray]


def _what(config: dict[str, Any], pool_precision: bool = False) -> dict[str, Any]:
    """The fields that say which curve a run belongs to (less `amp` when pooling precisions),
    comparable across versions.

    A field a run's config.json lacks (written before the field existed) takes its preset's
    value, as the run had it; numbers compare as numbers (a spec's `2` is the preset's `2.0`).
    `run_label` has checked env, goal and preset already.
    """
    name = config.get("preset", "paper")
    # amp="none": a run written before the field computed in fp32, wherever it is drawn now
    base = preset(name, config["env"], goal=config["goal"], amp="none").to_json()
    merged = {**base, **config, "preset": name, "goal": canonical_space_name(config["env"], config["goal"])}
    return {
        k: _comparable(v)
        for k, v in merged.items()
        if k not in NOT_THE_CURVE and not (pool_precision and k == "amp")
    }


def _comparable(value: Any) -> Any:
    if isinstance(value, int | float) and not isinstance(value, bool):
        return float(value)
    return value if isinstance(value, str | bool) or value is None else json.dumps(value, sort_keys=True)


def _shown(value: Any) -> str:
    return str(int(value)) if isinstance(value, float) and value.is_integer() else str(value)


def expand_runs(paths: list[Path]) -> list[Path]:
    """Run directories among `paths`; a sweep's output directory stands for its runs.

    Files (e.g. a sweep's `*.log` next to its runs, as a shell glob passes them) are skipped.
    """
    out = []
    for p in map(Path, paths):
        if (p / CONFIG).is_file():
            out.append(p)
        elif p.is_dir():
            out += sorted(d for d in p.iterdir() if (d / CONFIG).is_file())
    return out


def _runs_named(path: Path) -> list[Path]:
    """The runs that a command-line path names; ValueError for a path that names none."""
    if not path.exists() and not path.is_symlink():
        raise ValueError(f"{path}: no such file or directory")
    if path.is_file():
        return []  # a sweep's *.log among a shell glob
    if (path / CONFIG).exists() or (path / CONFIG).is_symlink():
        return [path]  # a run, even if its config.json turns out to be unreadable
    runs = expand_runs([path])
    if not runs:
        raise ValueError(f"{path}: not a run directory (no {CONFIG}) and holds no run directories")
    return runs


def load_run(run: Path) -> tuple[str, dict[str, Any], Curve] | None:
    """(label, config, (episodes, test_success)) of one run; None while it has no evaluation yet.

    Lines of metrics.jsonl that are not JSON objects with numeric `episodes` and
    `test_success` are skipped; a file with content but no such line is an error.
    """
    try:
        config = read_json_object(run / CONFIG)
        if not config:
            raise UnreadableFile(f"{CONFIG}: missing or an empty object")
        label = run_label(config)
        lines = read_metrics(run / METRICS)
        if not lines and (run / METRICS).is_file() and (run / METRICS).stat().st_size > 0:
            raise UnreadableFile(
                f"{METRICS}: no usable line (each needs a JSON object with numeric 'episodes' and "
                "'test_success')"
            )
    except RecursionError:
        raise ValueError(f"{run}: a run file holds JSON nested too deeply (damaged?)") from None
    except ValueError as e:  # UnreadableFile included
        raise ValueError(f"{run}: {e}") from None
    if not lines:
        return None
    return (
        label,
        config,
        (np.array([m["episodes"] for m in lines]), np.array([m["test_success"] for m in lines])),
    )


def _source(config: dict[str, Any]) -> str | None:
    """The agent a transfer run started from, as its config.json names it."""
    extra = config.get("extra")
    init = extra.get("init") if isinstance(extra, dict) else None
    return str(init) if init else None


def _distinguishing(whats: list[dict[str, Any]]) -> list[str]:
    """The fields a label must name so that runs of one label but different configs part.

    A preset sets many fields at once, so where the preset differs, the fields it explains
    (those that agree among runs of each preset) are left to it.
    """
    fields = sorted({k for w in whats for k in w})
    differ = [k for k in fields if len({w.get(k) for w in whats}) > 1]
    if "preset" not in differ:
        return differ
    by_preset: dict[Any, list[dict[str, Any]]] = defaultdict(list)
    for w in whats:
        by_preset[w.get("preset")].append(w)
    unexplained = [
        k
        for k in differ
        if k != "preset" and any(len({w.get(k) for w in ws}) > 1 for ws in by_preset.values())
    ]
    return ["preset", *unexplained]


def load_curves(run_dirs: list[Path], pool_precision: bool = False) -> dict[str, list[Curve]]:
    """label -> [(episodes, test_success)] per run (seed); runs not yet evaluated are left out.

    Runs of one env, goal space and relabelling that differ in any other learning field
    (`NOT_THE_CURVE` lists the rest) are different curves, and their labels name the fields,
    e.g. `[amp=bf16]` where one was trained in bf16 and another in fp32: the `cpu` preset
    computes in bf16 or fp32 by the machine (`agent.precision.native_bf16`), so a label must
    not depend on where it is drawn, yet such runs are two curves, not two seeds of one. Two
    runs of one curve with the same seed are refused: a band is over seeds, and a run passed
    twice (or a shipped copy beside its run) would count as two. With `pool_precision`, bf16
    and fp32 runs are seeds of one curve: a panel of a sweep that left the precision to the
    machine pools them, as the sweep itself counts them as one run (`RunSpec.precision_free`).

    A path that does not exist or holds no run, and a run whose files are damaged, is a
    ValueError naming it.
    """
    loaded = [(run, *got) for p in map(Path, run_dirs) for run in _runs_named(p) if (got := load_run(run))]
    by_label: dict[str, list[tuple[Path, dict[str, Any], Curve]]] = defaultdict(list)
    for run, label, config, curve in loaded:
        by_label[label].append((run, config, curve))
    groups: dict[str, list[Curve]] = defaultdict(list)
    seeds: dict[str, dict[Any, tuple[Path, str | None]]] = defaultdict(dict)
    for label, runs in by_label.items():
        whats = [_what(config, pool_precision) for _, config, _ in runs]
        named = _distinguishing(whats)
        for (run, config, curve), what in zip(runs, whats, strict=True):
            key = label + (
                " [" + ", ".join(f"{k}={_shown(what.get(k))}" for k in named) + "]" if named else ""
            )
            seed = config.get("seed")
            if isinstance(seed, int) and seed in seeds[key]:
                other, other_source = seeds[key][seed]
                source = _source(config)
                why = "pass one of them"
                if source != other_source:  # transfers of one seed from two agents
                    why = f"they start from different agents ({source}, {other_source}): plot them apart"
                raise ValueError(
                    f"{run} and {other} are both seed {seed} of {key}: a curve's band is over "
                    f"distinct seeds; {why}"
                )
            seeds[key][seed] = (run, _source(config))
            groups[key].append(curve)
    return dict(groups)


def episodes_to(curve: Curve, level: float) -> int | None:
    """First evaluated episode count at which test success reached `level`."""
    x, y = curve
    hit = np.nonzero(y >= level)[0]
    return int(x[hit[0]]) if hit.size else None


def _on(curve: Curve, episodes: np.ndarray) -> np.ndarray:
    """The curve's test success at each of `episodes` (all evaluated by it; a repeated count
    takes its last line, as a resumed run's repaired metrics may hold one twice)."""
    x, y = curve
    order = np.argsort(x, kind="stable")
    return y[order][np.searchsorted(x[order], episodes, side="right") - 1]


#: A configuration draws in the same colour and dash in every panel: the goal space picks the
#: hue (a transferred agent a hue of its own, as Figure 4 sets the two side by side) and the
#: relabelling the dash. Colours taken in a panel's order moved when a configuration joined
#: it (PickAndPlace's OBJGRIP-fa went from purple to brown), so two panels, or one panel
#: before and after, could not be read side by side.
SPACE_COLOURS = {
    "OBJGRIP": "tab:blue",
    "ALL": "tab:green",
    "OBJ": "tab:orange",
    "OBJ-0.05": "tab:orange",  # Slide's native space is OBJ, under the paper's name
    "OBJ-0.03": "tab:red",
    "GRIP": "tab:blue",  # Reach's one space
}
TRANSFER_COLOURS = {"OBJGRIP": "tab:purple", "ALL": "tab:olive"}
RELABEL_DASHES = {"fa": "-", "f": "--"}
#: For a configuration the maps leave out (another epsilon, a label with a `[field=...]`
#: suffix beside its plain twin, a second env in one plot): the first colour the panel has not
#: used, none of them a mapped one; past these, mapped colours the panel does not use, then
#: repeats.
SPARE_COLOURS = (
    "tab:brown", "tab:pink", "tab:gray", "tab:cyan", "black", "gold",
    "navy", "teal", "magenta", "lime", "maroon", "slateblue",
)  # fmt: skip


def line_styles(labels: list[str]) -> dict[str, tuple[str, str]]:
    """label -> (colour, dash): one colour per configuration less its relabelling, so an f/fa
    pair shares its hue and parts by dash, and no two configurations of a panel share a
    colour while the spares last.

    A label reads `<env> <SPACE>-<f|fa>[ (transfer)][ [field=value, ...]]` (`run_label`,
    `load_curves`). Mapped colours go first, in sorted order, and spares only to the
    configurations left without one, so a mapped configuration keeps its colour in every
    panel that holds no configuration sorted before it that wants the same colour.
    """
    configuration: dict[str, str] = {}  # label -> the label less its relabelling
    dashes: dict[str, str] = {}
    wanted: dict[str, str] = {}  # configuration -> its mapped colour, "" where none
    for label in sorted(labels):
        env, _, rest = label.partition(" ")
        paper, *tail = rest.split(" ")
        space, _, short = paper.rpartition("-")
        if short not in RELABEL_DASHES or not space:  # not a paper label: a configuration alone
            space, short = paper, ""
        configuration[label] = " ".join([env, space, *tail])
        dashes[label] = RELABEL_DASHES.get(short, "-")
        colours = TRANSFER_COLOURS if "(transfer)" in tail else SPACE_COLOURS
        wanted.setdefault(configuration[label], colours.get(space, ""))
    colour: dict[str, str] = {}
    for config, want in wanted.items():
        if want and want not in colour.values():
            colour[config] = want
    mapped = (*SPACE_COLOURS.values(), *TRANSFER_COLOURS.values())
    spares = [*SPARE_COLOURS, *dict.fromkeys(c for c in mapped if c not in colour.values())]
    free = iter(c for c in spares if c not in colour.values())
    for i, config in enumerate(c for c in wanted if c not in colour):
        colour[config] = next(free, spares[i % len(spares)])
    return {label: (colour[configuration[label]], dashes[label]) for label in labels}


def draw(ax: Axes, groups: dict[str, list[Curve]]) -> dict[str, dict]:
    """One mean line per label in its `line_styles` style and, over several seeds, a min/max
    band in the line's colour.

    Seeds are averaged at the episode counts all of them were evaluated at, so a run still
    training (or one tested every 200 episodes beside one tested every 100) is met at equal
    episodes; the line ends where the shortest run does, and its legend says so.
    """
    summary = {}
    styles = line_styles(list(groups))
    for label, curves in sorted(groups.items()):
        x = functools.reduce(np.intersect1d, (c[0] for c in curves[1:]), np.unique(curves[0][0]))
        if x.size == 0:
            raise ValueError(
                f"{label}: its {len(curves)} runs share no evaluated episode count, so they cannot "
                "be averaged; plot them apart"
            )
        ys = np.stack([_on(c, x) for c in curves])
        legend = f"{label} ({len(curves)} seed{'s' if len(curves) > 1 else ''}"
        if any(c[0].max() > x[-1] for c in curves):
            legend += f", to {int(x[-1]):,} episodes"
        colour, dash = styles[label]
        (line,) = ax.plot(x, ys.mean(0), color=colour, linestyle=dash, label=legend + ")")
        if len(curves) > 1:
            # An f/fa pair shares its hue: the dashed line's band is hatched, so two
            # overlapping bands still say whose is whose.
            hatch = None if dash == "-" else "///"
            ax.fill_between(x, ys.min(0), ys.max(0), color=colour, alpha=0.2, hatch=hatch, linewidth=0)
        summary[label] = {
            "seeds": len(curves),
            "drawn_to": int(x[-1]),
            "episodes_to_0.5": [episodes_to(c, 0.5) for c in curves],
            "episodes_to_0.9": [episodes_to(c, 0.9) for c in curves],
            "final": [float(c[1][-1]) for c in curves],
            "best": [float(c[1].max()) for c in curves],
        }
    return summary


def save_figure(fig: Figure, out: Path, dpi: int) -> None:
    """Render in memory in the format `out` names, then write atomically: a crash never
    leaves half a figure."""
    import matplotlib.pyplot as plt

    fmt = figure_format(out)
    # Vector formats stamp the date, and SVG draws random element ids. With the date left out
    # and the ids seeded, a redrawn figure of the same runs is the same file, so a committed
    # one changes only with its data.
    metadata = {"svg": {"Date": None}, "pdf": {"CreationDate": None}}.get(fmt)
    data = io.BytesIO()
    with plt.rc_context({"svg.hashsalt": "protoge"}):
        fig.savefig(data, format=fmt, dpi=dpi, metadata=metadata)
    plt.close(fig)
    atomic_write_bytes(out, data.getvalue())


def plot(
    run_dirs: list[Path], out: Path, title: str | None = None, pool_precision: bool = False
) -> dict[str, dict]:
    """Mean and min/max band over seeds per label (`load_curves` says which runs are seeds of
    one); returns a summary per label."""
    out = Path(out)
    figure_format(out)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = load_curves(run_dirs, pool_precision)
    if not groups:
        raise ValueError(
            "nothing to plot: no run among the given paths has an evaluation in metrics.jsonl yet"
        )
    fig, ax = plt.subplots(figsize=(7, 4.2))
    summary = draw(ax, groups)
    ax.set_xlabel("training episodes")
    ax.set_ylabel("coarse test success")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    if title:
        # tight_layout fits the axes, not a title wider than the figure: wrap it instead.
        ax.set_title(textwrap.fill(title, TITLE_WIDTH), fontsize=11)
    fig.tight_layout()
    save_figure(fig, out, dpi=120)
    return summary
