"""The one place that knows where the checkout is (help text, shipped agents, job cwd)."""

from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
