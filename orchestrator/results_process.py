"""The rows of ``results.csv`` as text, and the process that writes them during a run.

Formatting a double with 17 significant digits costs the interpreter about as much
as a plant step, and a run records every output at every communication point: done
in the run's own process it is a sixth of the loop. :class:`~flexlink.orchestrator.
results.ResultsWriter` therefore hands the rows, as raw doubles, through a pipe to
this module run as a script (standard library only, so it starts in milliseconds on
the other core), which formats them with :func:`format_rows` and appends them to
the file the run opened. The in-process writer uses the same function, so both give
the same bytes (``np.savetxt(fmt="%.17g", delimiter=",")``'s).

Run as ``python -I results_process.py FD WIDTH``: doubles on standard input, ``WIDTH``
to a row (time first), appended to file descriptor ``FD`` until end of input. A
failed write (a full disk, a file size limit) ends it with exit status 1 and
``errno<TAB>message`` on standard error; the run's side turns that back into the
``OSError``. It ignores SIGINT and SIGTERM: a run that is stopped closes the pipe,
and the rows it had handed over are still written; a run that is killed closes it too.
"""

from __future__ import annotations

import os
import signal
import sys
from array import array
from collections.abc import Sequence

#: Exit status of a failed write (its errno and message are on standard error).
WRITE_FAILED = 1
_READ_SIZE = 1 << 20


def row_format(width: int) -> str:
    """The %-format of one row of ``width`` numbers: ``%.17g`` (every double
    round-trips), comma-separated, newline-terminated."""
    return ",".join(["%.17g"] * width) + "\n"


def format_rows(flat: Sequence[float], width: int) -> str:
    """Rows of ``width`` numbers from ``flat`` (row-major; a partial last row is an error)."""
    if len(flat) % width:
        raise ValueError(f"{len(flat)} numbers do not make rows of {width}")
    fmt = row_format(width)
    return "".join([fmt % tuple(flat[i:i + width]) for i in range(0, len(flat), width)])


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


def serve(source: int, target: int, width: int) -> None:
    """Format the doubles read from ``source`` into rows appended to ``target``."""
    row_bytes = 8 * width
    pending = b""
    while True:
        chunk = os.read(source, _READ_SIZE)
        if not chunk:
            break
        pending += chunk
        whole = len(pending) - len(pending) % row_bytes
        if whole:
            numbers = array("d")
            numbers.frombytes(pending[:whole])
            pending = pending[whole:]
            _write_all(target, format_rows(numbers, width).encode("ascii"))
    if pending:
        raise ValueError(f"the input ended inside a row ({len(pending)} bytes left)")


def main(argv: Sequence[str]) -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    target, width = int(argv[0]), int(argv[1])
    try:
        try:
            serve(sys.stdin.fileno(), target, width)
        finally:
            os.close(target)
    except OSError as exc:
        sys.stderr.write(f"{exc.errno}\t{exc.strerror or exc}\n")
        return WRITE_FAILED
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
