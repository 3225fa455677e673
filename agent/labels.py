"""The paper's figure labels (`OBJ-f`, `OBJGRIP-fa`, `OBJ-0.03-fa`, ...), 1:1 with configs."""

from __future__ import annotations

from agent.goals import canonical_space_name

RELABEL_SHORT = {"future": "f", "futureactual": "fa"}


def paper_label(env: str, space: str, relabel: str) -> str:
    """Figure label of a config; Slide's native space is called `OBJ-0.05` in the paper."""
    name = canonical_space_name(env, space)
    if env == "slide" and name == "obj":
        name = "obj-0.05"
    return f"{name.upper()}-{RELABEL_SHORT[relabel]}"


def parse_label(env: str, label: str) -> tuple[str, str]:
    """Inverse of `paper_label`: (goal space, relabel strategy)."""
    head, _, short = label.rpartition("-")
    inverse = {v: k for k, v in RELABEL_SHORT.items()}
    if short not in inverse or not head:
        raise ValueError(f"label {label!r} must end in -f or -fa, e.g. OBJGRIP-fa")
    return canonical_space_name(env, head.lower()), inverse[short]
