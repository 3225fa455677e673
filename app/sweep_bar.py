"""The terminal bar of a local sweep: episodes trained across all of its runs.

A sweep's runs are `protoge train` children that each write their own progress.json, and
the parent has no callback into them; so the bar reads those files (the reader `--status`
uses) from a daemon thread every few seconds. Its rate is the pool's, all workers
together, which is what prices the hours left. Silent when stderr is not a terminal: a
sweep under nohup logs its one JSON line a run and no bar frames.
"""

from __future__ import annotations

import sys
import threading
from collections.abc import Sequence
from typing import Any

from agent import rundir
from app.sweep_spec import RunSpec


def episodes_trained(runs: Sequence[RunSpec]) -> tuple[int, int]:
    """(episodes trained, runs finished) over `runs`, each run counted up to its own budget
    (a run grown from a smaller budget counts what it had)."""
    progress = [rundir.read_progress(r.run_dir) for r in runs]
    trained = sum(min(p.episodes, r.episodes) for p, r in zip(progress, runs, strict=True))
    return trained, sum(p.finished(r.episodes) for p, r in zip(progress, runs, strict=True))


class SweepBar:
    """`with SweepBar(runs): ...` draws the bar while the sweep runs; `write` prints a line
    above it (a run's result) without tearing it."""

    def __init__(self, runs: Sequence[RunSpec], interval_s: float = 5.0, **tqdm_args: Any):
        from tqdm import tqdm

        self.runs, self.interval_s = list(runs), interval_s
        trained, finished = episodes_trained(self.runs)
        args = {"unit": "ep", "dynamic_ncols": True, "disable": None, **tqdm_args}
        total = sum(r.episodes for r in self.runs)
        self.bar = tqdm(total=total, initial=trained, desc=self._desc(finished), **args)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll_until_stopped, name="sweep-bar", daemon=True)

    def _desc(self, finished: int) -> str:
        return f"sweep, {finished} of {len(self.runs)} runs done"

    def poll(self) -> None:
        trained, finished = episodes_trained(self.runs)
        self.bar.set_description(self._desc(finished), refresh=False)
        self.bar.update(trained - self.bar.n)

    def write(self, line: str) -> None:
        self.bar.write(line)
        sys.stdout.flush()  # a log under nohup gets each run's line as it finishes

    def _poll_until_stopped(self) -> None:
        while not self._stop.wait(self.interval_s):
            self.poll()

    def __enter__(self) -> SweepBar:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        self.poll()  # the last run's final episodes, drawn before the bar closes
        self.bar.close()
