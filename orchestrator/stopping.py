"""Stopping a run from outside: signals noted by a handler, acted on between steps.

A signal must never raise inside an FMU's Python code (pythonfmu would answer
``fmi2Fatal`` and drop the instance), so the handlers only note it in a
:class:`StopRequest`; the master checks the request between communication
steps, ends the run there and reports which signal ended it.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from collections.abc import Iterator, Sequence
from contextlib import AbstractContextManager, contextmanager
from typing import NoReturn

__all__ = ["StopRequest", "HANDLED_SIGNALS", "PROCESS", "exit_code_for", "status_for",
           "for_command", "exit_command"]

#: The signals a run handles the same way: stop between steps, write, exit.
HANDLED_SIGNALS: tuple[signal.Signals, ...] = tuple(
    s for s in (getattr(signal, n, None) for n in ("SIGINT", "SIGTERM", "SIGHUP")) if s)


def exit_code_for(signum: int) -> int:
    """The shell's convention: 128 + the signal number (130 for SIGINT)."""
    return 128 + int(signum)


def status_for(signum: int) -> str:
    """``interrupted`` for Ctrl-C, ``terminated`` for the other handled signals."""
    return "interrupted" if signum == signal.SIGINT else "terminated"


class StopRequest:
    """Which signal, if any, asked the run to stop.

    Attributes
    ----------
    signum : int or None
        The first signal received.
    count : int
        How many were received (a second one while results are written does not
        cut them: the writer finishes or the previous results stay).
    """

    def __init__(self) -> None:
        self.signum: int | None = None
        self.count = 0
        self.installed = False
        self._deferring = True

    def __bool__(self) -> bool:
        return self.signum is not None

    def note(self, signum: int, _frame=None) -> None:
        """Signal handler: remember the signal (or, outside :meth:`deferred`, act on it
        at once: ``KeyboardInterrupt`` for Ctrl-C, exit ``128 + signum`` otherwise)."""
        if not self._deferring:
            if signum == signal.SIGINT:
                raise KeyboardInterrupt
            raise SystemExit(exit_code_for(signum))
        if self.signum is None:
            self.signum = int(signum)
        self.count += 1

    def install(self, signals: Sequence[int] = HANDLED_SIGNALS, defer: bool = False) -> None:
        """Handle ``signals`` for the rest of the process (the command-line entry point
        calls this first). Outside :meth:`deferred` (or with ``defer``, for the whole
        process) they act at once, as by default."""
        self._deferring = defer
        self.installed = True
        for s in signals:
            signal.signal(s, self.note)

    @contextmanager
    def deferred(self) -> Iterator[StopRequest]:
        """While the block runs, signals are only noted (a run checks between steps)."""
        previous, self._deferring = self._deferring, True
        try:
            yield self
        finally:
            self._deferring = previous

    @property
    def name(self) -> str | None:
        return None if self.signum is None else signal.Signals(self.signum).name

    @contextmanager
    def catching(self, signals: Sequence[int] = HANDLED_SIGNALS) -> Iterator[StopRequest]:
        """Note ``signals`` in this request while the block runs (main thread only;
        elsewhere the process's handlers stay as they are)."""
        if threading.current_thread() is not threading.main_thread():
            yield self
            return
        previous = {s: signal.signal(s, self.note) for s in signals}
        try:
            yield self
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)


#: The process's request, installed by the command-line entry point.
PROCESS = StopRequest()


def for_command() -> tuple[StopRequest, AbstractContextManager[StopRequest]]:
    """The request a command's run checks, and the scope in which signals are noted in it.

    From the command line (the entry point installed :data:`PROCESS`) that is the
    process's request, deferred while the scope lasts; called in-process (tests), a
    request of the command's own that catches the signals for the scope only.
    """
    if PROCESS.installed:
        return PROCESS, PROCESS.deferred()
    request = StopRequest()
    return request, request.catching()


def exit_command(code: int) -> NoReturn:
    """End a command whose results are on disk, with exit status ``code``.

    From the command line the process leaves without the interpreter's shutdown: that
    would restore the default signal actions (a late second signal would kill the
    process with another status) and rerun's would wait for a frozen viewer.
    In-process (tests) it raises :class:`SystemExit` as usual.
    """
    if PROCESS.installed:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)
