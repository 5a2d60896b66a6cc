"""The sweep's progress bar: points done and failed, and the time left.

Drawn on one terminal line (nothing when the stream is not a terminal)::

    [##########..........]  8/16 points  1 failed  2 resumed  ETA 0:00:07

The estimate is the time per point so far in this session times the points
left (so carried-over rows do not make it optimistic).
"""

from __future__ import annotations

import time
from typing import TextIO

__all__ = ["SweepProgress"]


def _clock(seconds: float) -> str:
    seconds = int(round(seconds))
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


class SweepProgress:
    """Counts rows as they arrive and redraws the bar (at most every ``interval`` s).

    Parameters
    ----------
    stream : text stream
    total : int
        Points of the sweep.
    carried : int
        Rows carried over from a previous sweep (``--resume``).
    """

    def __init__(self, stream: TextIO, total: int, carried: int = 0, width: int = 20,
                 interval: float = 0.5) -> None:
        self.stream = stream
        self.total = total
        self.carried = carried
        self.done = 0
        self.failed = 0
        self.width = width
        self.interval = interval
        self.started = time.perf_counter()
        self.enabled = bool(getattr(stream, "isatty", lambda: False)())
        self._drawn = 0.0
        self.shown = False
        self.phase = ""

    def show_phase(self, text: str) -> None:
        """What the sweep is doing before points finish (``starting 2 workers``)."""
        self.phase = text
        self._draw(force=True)

    def say(self, text: str) -> None:
        """One line of news (a lost worker), written whether or not the stream is a
        terminal, above the bar."""
        if self.shown:
            self.stream.write("\r\x1b[K")
        self.stream.write(text + "\n")
        self.stream.flush()
        if self.shown:
            self._draw(force=True)

    def update(self, row) -> None:
        self.phase = ""
        self.done += 1
        if row.status != "complete":
            self.failed += 1
        self._draw(force=True)

    def tick(self) -> None:
        self._draw()

    def line(self) -> str:
        finished = self.done + self.carried
        filled = int(self.width * finished / max(self.total, 1))
        text = (f"[{'#' * filled}{'.' * (self.width - filled)}] {finished:>{len(str(self.total))}}"
                f"/{self.total} points")
        if self.failed:
            text += f"  {self.failed} failed"
        if self.carried:
            text += f"  {self.carried} resumed"
        left = self.total - finished
        if self.done and left:
            per_point = (time.perf_counter() - self.started) / self.done
            text += f"  ETA {_clock(per_point * left)}"
        elif left:
            text += "  ETA --:--:--"
        if self.phase:
            text += f"  ({self.phase})"
        return text

    def _draw(self, force: bool = False) -> None:
        now = time.perf_counter()
        if not self.enabled or (not force and now - self._drawn < self.interval):
            return
        self._drawn = now
        self.stream.write("\r" + self.line() + "\x1b[K")
        self.stream.flush()
        self.shown = True

    def close(self) -> None:
        if self.shown:
            self._draw(force=True)
            self.stream.write("\n")
            self.stream.flush()
