"""A configuration's line style is its own, not its place in a panel (app.plot.line_styles)."""

import re

import matplotlib
import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from app.plot import RELABEL_DASHES, SPACE_COLOURS, SPARE_COLOURS, TRANSFER_COLOURS, draw, line_styles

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


def _configuration(label: str) -> str:
    """The label less its relabelling: what shares a colour."""
    return re.sub(r"-fa?(?= |$)", "", label)


@given(st.lists(st.sampled_from(LABELS), min_size=1, unique=True))
def test_a_panel_gives_each_configuration_one_colour_and_moves_no_mapped_one(panel):
    styles = line_styles(panel)
    assert set(styles) == set(panel)
    assert len(set(styles.values())) == len(panel)
    for a in panel:
        for b in panel:
            same = _configuration(a) == _configuration(b)
            assert (styles[a][0] == styles[b][0]) == same, (a, b, styles[a], styles[b])
    # Adding configurations to a panel moves no mapped one that none sorted before it wants.
    kept = [label for label in panel if _unique_mapped(label, panel)]
    assert all(line_styles([label])[label] == styles[label] for label in kept)


def _unique_mapped(label: str, panel: list[str]) -> bool:
    want = line_styles([label])[label][0]
    mapped = want in {*SPACE_COLOURS.values(), *TRANSFER_COLOURS.values()}
    rivals = [o for o in panel if _configuration(o) != _configuration(label) and o < label]
    return mapped and not any(line_styles([o])[o][0] == want for o in rivals)


def test_an_f_fa_pair_the_maps_miss_still_shares_one_spare_hue():
    styles = line_styles(["slide OBJ-0.01-fa", "slide OBJ-0.02-f", "slide OBJ-0.02-fa"])
    assert styles["slide OBJ-0.02-f"][0] == styles["slide OBJ-0.02-fa"][0] != styles["slide OBJ-0.01-fa"][0]
    assert {c for c, _ in styles.values()} <= set(SPARE_COLOURS)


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
