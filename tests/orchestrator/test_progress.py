"""The progress bars: drawn on a terminal only, counting what the run or sweep did."""

from __future__ import annotations

import io

import numpy as np
from flexlink.orchestrator.observers import ProgressBar
from flexlink.orchestrator.progress import TerminalBar, is_terminal
from flexlink.orchestrator.timegrid import TimeGrid


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def _run_through(bar: ProgressBar, grid: TimeGrid, block: int) -> None:
    bar.start(["plant.theta"], grid)
    times = np.arange(len(grid)) * grid.step
    for first in range(0, len(grid), block):
        chunk = times[first:first + block]
        bar.block(chunk, np.zeros((len(chunk), 1)))
    bar.finish(None)


def test_a_run_on_a_terminal_ends_on_its_full_bar():
    screen = Terminal()
    grid = TimeGrid(1e-3, 1.0)  # 1001 points
    _run_through(ProgressBar(screen, delay=0.0), grid, block=100)
    drawn = screen.getvalue()
    last = drawn.rstrip("\n").rsplit("\r", 1)[-1]
    assert "100.0%" in last and "#" * 20 in last
    assert drawn.endswith("\n")


def test_a_run_off_a_terminal_or_shorter_than_the_delay_draws_nothing():
    grid = TimeGrid(1e-3, 0.2)
    piped = io.StringIO()
    _run_through(ProgressBar(piped, delay=0.0), grid, block=50)
    quick = Terminal()
    _run_through(ProgressBar(quick, delay=60.0), grid, block=50)
    assert piped.getvalue() == "" and quick.getvalue() == ""


def test_a_closed_or_plain_stream_is_not_a_terminal():
    closed = io.StringIO()
    closed.close()
    assert not is_terminal(closed) and not is_terminal(object()) and is_terminal(Terminal())
    assert TerminalBar(io.StringIO(), 3).line() == ""
