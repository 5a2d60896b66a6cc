"""The results file of a run: every output at every communication point, as CSV.

The layout is the FMI cross-check one: a quoted header ``"time","instance.variable",...``,
time first, one row per communication point, 17 significant digits (every double
round-trips). :class:`ResultsWriter` streams the rows to disk block by block, so
a run of any length holds only one block in memory; the same inputs give
byte-identical files. The rows are formatted and written by a helper process
(:mod:`~flexlink.orchestrator.results_process`) on the machine's other core, so a
run does not pay for the formatting in its loop. ``FLEXLINK_RESULTS_PROCESS=0`` (or
a Python without ``sys.executable``) formats them in the run's process instead.
"""

from __future__ import annotations

import errno
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from . import results_process
from .observers import Observer

__all__ = ["ResultsWriter", "write_csv", "csv_header"]


def csv_header(columns: list[str]) -> str:
    """The header line (without newline): ``"time"`` then each column, quoted."""
    return ",".join(f'"{c}"' for c in ["time", *columns])


class ResultsWriter(Observer):
    """Writes ``results.csv`` as the run goes.

    The header is written at :meth:`start`; each block is handed to the writer
    process, which appends its rows; :meth:`close` waits until every row handed
    over is on disk. A failed write (a full disk, a file size limit) raises the
    ``OSError`` at the next block or at :meth:`close`.

    Parameters
    ----------
    path : Path
        The file (created or replaced).
    in_process : bool, optional
        Format and write the rows in this process instead (a result written at once).
        By default only where no writer process can be started (see the module, and
        a failed start, e.g. at a process limit).
    """

    def __init__(self, path: Path, in_process: bool | None = None) -> None:
        self.path = Path(path)
        if in_process is None:
            in_process = (os.environ.get("FLEXLINK_RESULTS_PROCESS", "1") == "0"
                          or not sys.executable)
        self.in_process = in_process
        self._fh = None
        self._process: subprocess.Popen | None = None

    def start(self, columns, grid=None):
        self._width = len(columns) + 1
        self._fh = open(self.path, "w")
        self._fh.write(csv_header(columns) + "\n")
        if self.in_process:
            return
        self._fh.flush()
        fd = self._fh.fileno()
        try:
            # Its own session: a Ctrl-C at the terminal reaches the run, which stops
            # and closes the pipe, and never the writer, which would lose rows.
            self._process = subprocess.Popen(
                [sys.executable, "-I", results_process.__file__, str(fd), str(self._width)],
                stdin=subprocess.PIPE, stderr=subprocess.PIPE, pass_fds=(fd,),
                start_new_session=True)
        except OSError:  # no process to be had (a process limit): the rows stay here
            self.in_process = True
            return
        self._fh.close()
        self._fh = None

    def block(self, times, values):
        rows = np.column_stack((times, values))
        if self._process is None:
            self._fh.write(results_process.format_rows(rows.ravel().tolist(), self._width))
            return
        try:
            self._process.stdin.write(rows)  # its bytes, C order
            self._process.stdin.flush()
        except BrokenPipeError:
            raise self._end_process() or OSError(
                errno.EPIPE, "the results writer process ended early", str(self.path)) from None

    def finish(self, result=None):
        self.close()

    def close(self, quiet: bool = False) -> None:
        """Flush and close, waiting for the writer process; with ``quiet`` (on the way
        out of a failure) a failed write is ignored, the file being incomplete anyway."""
        if self._fh is not None:
            fh, self._fh = self._fh, None
            try:
                fh.close()
            except OSError:
                if not quiet:
                    raise
        if self._process is not None:
            error = self._end_process()
            if error is not None and not quiet:
                raise error

    def _end_process(self) -> OSError | None:
        """Close the pipe, wait for the writer process; the error it reported, if any."""
        process, self._process = self._process, None
        try:
            process.stdin.close()
        except BrokenPipeError:
            pass
        status = process.wait()
        message = process.stderr.read().decode(errors="replace").strip()
        process.stderr.close()
        if status == 0:
            return None
        number, _, text = message.partition("\t")
        if status == results_process.WRITE_FAILED and number.isdigit():
            return OSError(int(number), text, str(self.path))
        return OSError(errno.EIO, f"the results writer process failed (exit status {status}): "
                       f"{message}", str(self.path))


def write_csv(path: Path, result) -> None:
    """Write a recorded :class:`~flexlink.orchestrator.master.RunResult` at once."""
    writer = ResultsWriter(path, in_process=True)
    writer.start(result.columns)
    try:
        if len(result.time):
            writer.block(result.time, result.values)
    finally:
        writer.close()
