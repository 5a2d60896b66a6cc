"""The recording process of a run, started as early as the process can know it is wanted.

Importing rerun takes the recording process most of its time (0.6 to 0.9 s on a
2-core machine, against a default job of about a second): started from the entry
point, before the command line's own imports, that import overlaps the whole
set-up of the run instead of following part of it. This module imports nothing but
``subprocess`` and ``sys`` for that reason. :class:`~flexlink.orchestrator.
rerun_sink.RerunSink` takes the process started here, or starts one.
"""

from __future__ import annotations

import atexit
import subprocess
import sys
from collections.abc import Sequence

__all__ = ["spawn", "prestart", "take_prestarted", "rerun_wanted"]

_PRESTARTED: list[subprocess.Popen] = []


def spawn() -> subprocess.Popen:
    """A new recording process (:mod:`~flexlink.orchestrator.rerun_recording`), waiting
    for its header on stdin."""
    return subprocess.Popen([sys.executable, "-m", "flexlink.orchestrator.rerun_recording"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)


def prestart() -> None:
    """Start the recording process now; the next :class:`RerunSink` takes it. One that
    is never taken (the command failed its checks) is stopped when this process exits."""
    if not _PRESTARTED:
        _PRESTARTED.append(spawn())


def take_prestarted() -> subprocess.Popen | None:
    """The process :func:`prestart` started, if it is still there to take."""
    return _PRESTARTED.pop() if _PRESTARTED else None


def rerun_wanted(argv: Sequence[str]) -> bool:
    """Whether the command line ``argv`` (without the program) is a ``cosim run`` that
    records to Rerun: ``--rerun`` absent (``save``), or ``save``, ``spawn`` or
    ``connect[=URL]``; not ``off``, not a request for help."""
    if list(argv[:2]) != ["cosim", "run"] or "--help" in argv:
        return False
    mode = "save"
    for i, arg in enumerate(argv):
        if arg == "--rerun" and i + 1 < len(argv):
            mode = argv[i + 1]
        elif arg.startswith("--rerun="):
            mode = arg[len("--rerun="):]
    return mode.partition("=")[0] in ("save", "spawn", "connect")


@atexit.register
def _stop_unused() -> None:
    for process in _PRESTARTED:
        process.kill()
        process.wait()
    _PRESTARTED.clear()
