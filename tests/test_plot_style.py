"""A configuration's line style is its own, not its place in a panel (app.plot.line_styles)."""

import matplotlib
import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from app.plot import RELABEL_DASHES, SPACE_COLOURS, TRANSFER_COLOURS, draw, line_styles

matplotlib.use("Agg")

FIG3 = [f"pickandplace {s}-{r}" for s in ("OBJ", "OBJGRIP", "ALL") for r in ("f", "fa")]
#: Labels as `load_curves` makes them, the awkward ones included: transfers, an epsilon the
#: maps do not name, twins that part on a `[field=...]` suffix, two envs, a foreign label.
LABELS = [
    *FIG3,
    "push OBJGRIP-fa",
    "push OBJGRIP-fa [amp=bf16]",
    "push OBJGRIP-fa [amp=none]",
    "pushandreach OBJGRIP-fa",
    "pushandreach OBJGRIP-fa (transfer)",
    "pushandreach ALL-fa (transfer)",
    "pushandreach ALL-fa (transfer) [hidden=512]",
    "slide OBJ-0.05-fa",
    "slide OBJ-0.03-fa",
    "slide OBJ-0.02-fa",
    "slide OBJ-0.03-f",
    "reach GRIP-fa",
    "A",
]


def test_figure_3s_six_configurations_take_their_hue_by_space_and_their_dash_by_relabelling():
    styles = line_styles(FIG3)
    for label, (colour, dash) in styles.items():
        space, _, short = label.split(" ")[1].rpartition("-")
        assert (colour, dash) == (SPACE_COLOURS[space], RELABEL_DASHES[short])
    assert len(set(styles.values())) == 6


@given(st.lists(st.sampled_from(LABELS), min_size=1, unique=True))
def test_a_panel_never_draws_two_labels_alike_and_a_mapped_one_keeps_its_style(panel):
    styles = line_styles(panel)
    assert set(styles) == set(panel)
    assert len(set(styles.values())) == len(panel)
    # Adding configurations to a panel moves none that is mapped and has no twin before it.
    kept = [label for label in panel if _unique_mapped(label, panel)]
    assert all(line_styles([label])[label] == styles[label] for label in kept)


def _unique_mapped(label: str, panel: list[str]) -> bool:
    want = line_styles([label])[label]
    mapped = want[0] in {*SPACE_COLOURS.values(), *TRANSFER_COLOURS.values()}
    return mapped and not any(o < label and line_styles([o])[o] == want for o in panel)


def test_a_transfer_parts_from_its_scratch_twin_by_hue():
    styles = line_styles(["pushandreach ALL-fa", "pushandreach ALL-fa (transfer)"])
    assert styles["pushandreach ALL-fa (transfer)"] == (TRANSFER_COLOURS["ALL"], "-")
    assert styles["pushandreach ALL-fa"] == (SPACE_COLOURS["ALL"], "-")


def test_draw_uses_the_styles():
    import matplotlib.pyplot as plt
    from matplotlib.colors import to_rgb

    x = np.array([100, 200])
    groups = {label: [(x, np.array([0.0, 0.5]))] for label in FIG3}
    fig, ax = plt.subplots()
    draw(ax, groups)
    drawn = {line.get_label().split(" (")[0]: line for line in ax.lines}
    for label, (colour, dash) in line_styles(FIG3).items():
        assert to_rgb(drawn[label].get_color()) == to_rgb(colour)
        assert drawn[label].get_linestyle() == dash
    plt.close(fig)
