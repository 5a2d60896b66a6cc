"""Observers: what watches a run block by block (results writer, Rerun, progress, metrics).

The execution hands every observer the communication points in blocks, in
order, as they are computed: :meth:`Observer.start` once, :meth:`Observer.block`
for each block of rows (the last one may be short; a run that stops early hands
over the rows up to its last good point), :meth:`Observer.finish` once with the
result, however the run ended. An observer that raises ends the run (after the
FMUs are freed).
"""

from __future__ import annotations

import sys
from typing import TYPE_CHECKING, TextIO

import numpy as np

from .timegrid import TimeGrid

if TYPE_CHECKING:
    from .master import RunResult

__all__ = ["Observer", "Recorder", "ProgressBar"]


class Observer:
    """Base class: every hook does nothing."""

    def start(self, columns: list[str], grid: TimeGrid) -> None:
        """Before the first block: the result columns (``instance.variable``) and the grid."""

    def block(self, times: np.ndarray, values: np.ndarray) -> None:
        """The next rows: ``times`` (n,) and ``values`` (n, columns). Valid only during
        the call (the execution reuses the buffer): copy what you keep."""

    def finish(self, result: RunResult) -> None:
        """After the run, complete or not."""


class Recorder(Observer):
    """Keeps every row in memory: ``values`` after the run (tests, export, studies)."""

    def __init__(self) -> None:
        self._blocks: list[np.ndarray] = []
        self.values: np.ndarray | None = None

    def start(self, columns, grid):
        self._blocks = []
        self._width = len(columns)

    def block(self, times, values):
        self._blocks.append(values.copy())

    def finish(self, result):
        self.values = (np.concatenate(self._blocks) if self._blocks
                       else np.zeros((0, self._width)))
        self._blocks = []


class ProgressBar(Observer):
    """The run's progress bar (:class:`~flexlink.orchestrator.progress.TerminalBar`):
    on a terminal only, and only for a run that lasts longer than ``delay`` seconds."""

    def __init__(self, stream: TextIO | None = None, delay: float = 1.0) -> None:
        self.stream = stream or sys.stderr
        self.delay = delay
        self.bar = None

    def start(self, columns, grid):
        from .progress import TerminalBar

        self.bar = TerminalBar(self.stream, total=len(grid), delay=self.delay)

    def block(self, times, values):
        self.bar.advance(len(times))

    def finish(self, result):
        if self.bar is not None:
            self.bar.close()
