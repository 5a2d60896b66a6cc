"""The sweep's progress bar: points done and failed, and the time left.

Drawn on one terminal line (nothing when the stream is not a terminal) by
:class:`~flexlink.orchestrator.progress.TerminalBar`::

    ##########          | 8/16 points, 1 failed, 2 resumed  ETA 00:07

The time left is the time per point so far in this session times the points left
(rows carried over by ``--resume`` count as done but not in the rate, so they do
not make it optimistic).
"""

from __future__ import annotations

from typing import TextIO

from ..progress import TerminalBar

__all__ = ["SweepProgress"]


class SweepProgress:
    """Counts rows as they arrive and redraws the bar.

    Parameters
    ----------
    stream : text stream
    total : int
        Points of the sweep.
    carried : int
        Rows carried over from a previous sweep (``--resume``).
    """

    def __init__(self, stream: TextIO, total: int, carried: int = 0,
                 interval: float = 0.5) -> None:
        self.total = total
        self.carried = carried
        self.done = 0
        self.failed = 0
        self.phase = ""
        self.bar = TerminalBar(stream, total, unit="points", initial=carried,
                               interval=interval)
        self._note()

    def show_phase(self, text: str) -> None:
        """What the sweep is doing before points finish (``starting 2 workers``)."""
        self.phase = text
        self._note()

    def say(self, text: str) -> None:
        """One line of news (a lost worker), written whether or not the stream is a
        terminal, above the bar."""
        self.bar.say(text)

    def update(self, row) -> None:
        self.phase = ""
        self.done += 1
        if row.status != "complete":
            self.failed += 1
        self.bar.advance()
        self._note()

    def tick(self) -> None:
        self.bar.refresh()

    def line(self) -> str:
        """The bar as drawn now (empty when the stream is not a terminal)."""
        return self.bar.line()

    def close(self) -> None:
        self.bar.close()

    def _note(self) -> None:
        parts = []
        if self.failed:
            parts.append(f"{self.failed} failed")
        if self.carried:
            parts.append(f"{self.carried} resumed")
        if self.phase:
            parts.append(f"({self.phase})")
        self.bar.note(", ".join(parts))
