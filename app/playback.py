"""Where a rollout's playback is, as a pure clock: no threads, no GUI.

The tab's worker advances it between commands; Fetch steps are 0.04 s, so speed 1x
plays 25 frames a second.
"""

from __future__ import annotations

from dataclasses import dataclass

FPS = 25.0
SPEED_RANGE = (0.1, 4.0)


@dataclass
class Playback:
    frames: int = 0
    """Frames of the current rollout (0: none)."""
    frame: int = 0
    playing: bool = False
    speed: float = 1.0
    _position: float = 0.0

    def load(self, frames: int) -> None:
        self.frames, self.frame, self.playing, self._position = frames, 0, False, 0.0

    def clear(self) -> None:
        self.load(0)

    def play(self) -> None:
        if self.frames:
            if self.frame >= self.frames - 1:
                self.seek(0)
            self.playing = True

    def pause(self) -> None:
        self.playing = False

    def seek(self, frame: int) -> int:
        self.frame = max(0, min(int(frame), self.frames - 1)) if self.frames else 0
        self._position = float(self.frame)
        return self.frame

    def step(self) -> int:
        self.playing = False
        return self.seek(self.frame + 1)

    def advance(self, dt: float) -> bool:
        """Move on by `dt` seconds of wall time; True when the shown frame changed."""
        if not self.playing or not self.frames:
            return False
        self._position = min(self._position + dt * FPS * self.speed, self.frames - 1)
        k = int(self._position)
        changed = k != self.frame
        self.frame = k
        if k >= self.frames - 1:
            self.playing = False
        return changed
