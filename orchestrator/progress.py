"""The progress bars of flexlink's commands, drawn by tqdm on a terminal.

One place for how a bar looks and when it shows: only on a terminal (a pipe, a file or
a test's capture gets no bar and no control characters), after ``delay`` seconds (a
short run shows none), redrawn at most every ``interval`` seconds. tqdm is imported
when a bar is first drawn, so a run whose stream is not a terminal never loads it.
"""

from __future__ import annotations

from typing import TextIO

__all__ = ["TerminalBar", "is_terminal"]


def is_terminal(stream: TextIO) -> bool:
    """Whether ``stream`` is a terminal (where a bar is drawn)."""
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return False


class TerminalBar:
    """A bar of ``total`` items on ``stream`` (nothing when it is not a terminal).

    Parameters
    ----------
    stream : text stream
    total : int
        Items in all.
    unit : str
        What an item is, after the count (``points``); empty: a percentage.
    initial : int
        Items done before this session (counted, not in the rate).
    delay : float
        Seconds before the bar first shows.
    interval : float
        Least seconds between two redraws.
    """

    def __init__(self, stream: TextIO, total: int, unit: str = "", initial: int = 0,
                 delay: float = 0.0, interval: float = 0.5) -> None:
        self.stream = stream
        self.enabled = is_terminal(stream)
        self._bar = None
        if not self.enabled:
            return
        from tqdm import tqdm

        tqdm.monitor_interval = 0  # no monitor thread: the bar is redrawn by its owner
        counts = "{n_fmt}/{total_fmt} " + unit if unit else "{percentage:5.1f}%"
        self._bar = tqdm(total=total, initial=initial, file=stream, delay=delay,
                         mininterval=interval, smoothing=0, dynamic_ncols=True,
                         bar_format="{bar:20}| " + counts + "{postfix}  ETA {remaining}",
                         ascii=" #")

    def advance(self, n: int = 1) -> None:
        """``n`` more items done."""
        if self._bar is not None:
            self._bar.update(n)

    def note(self, text: str) -> None:
        """What follows the counts (``1 failed, 2 resumed``); redrawn now."""
        if self._bar is not None:
            self._bar.set_postfix_str(text, refresh=True)

    def refresh(self) -> None:
        """Redraw (the time left moves on while nothing finishes)."""
        if self._bar is not None:
            self._bar.refresh()

    def say(self, text: str) -> None:
        """One line of news above the bar, written whether or not there is a bar."""
        if self._bar is not None:
            self._bar.write(text, file=self.stream)
        else:
            self.stream.write(text + "\n")
            self.stream.flush()

    def line(self) -> str:
        """The bar as drawn now (empty without a terminal)."""
        return "" if self._bar is None else str(self._bar)

    def close(self) -> None:
        """Draw the last state and end the line (no-op without a terminal)."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None
