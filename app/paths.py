"""The one place that knows where the checkout is (help text, shipped agents, job cwd)."""

from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
#: Where the lab finds shipped agents and `protoge ship` puts them, wherever either is started.
CHECKPOINTS = REPO / "checkpoints"
