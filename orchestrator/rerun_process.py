"""The recording process of a run, started as early as the process can know it is wanted.

Importing rerun takes the recording process most of its time (0.6 to 0.9 s on a
2-core machine, against a default job of about a second): started from the entry
point, before the command line's own imports, that import overlaps the whole
set-up of the run instead of following part of it. This module imports nothing but
``subprocess`` and ``sys`` for that reason (and ``urllib.parse``, which the
command line imports anyway): it also says which mode ``--rerun`` asks for,
which a run that records nothing needs without the sink. :class:`~flexlink.orchestrator.
rerun_sink.RerunSink` takes the process started here, or starts one.
"""

from __future__ import annotations

import atexit
import subprocess
import sys
from collections.abc import Sequence
from urllib.parse import urlparse

__all__ = ["spawn", "spawn_port", "prestart", "take_prestarted", "rerun_wanted", "parse_rerun_mode",
           "split_url", "DEFAULT_URL", "DEFAULT_MODE"]

#: What ``cosim run`` records to without ``--rerun``.
DEFAULT_MODE = "save"

#: Where ``--rerun connect`` sends without a URL (the viewer's default).
DEFAULT_URL = "rerun+http://127.0.0.1:9876/proxy"


def spawn_port() -> int:
    """The port ``--rerun spawn`` starts a viewer on, or finds one on:
    ``FLEXLINK_RERUN_PORT`` (default 9876, the viewer's own)."""
    import os

    text = os.environ.get("FLEXLINK_RERUN_PORT", "9876")
    try:
        port = int(text)
    except ValueError:
        port = -1
    if not 0 < port < 65536:
        raise ValueError(f"FLEXLINK_RERUN_PORT={text!r}: must be a TCP port, 1 to 65535")
    return port

_PRESTARTED: list[subprocess.Popen] = []


def spawn() -> subprocess.Popen:
    """A new recording process (:mod:`~flexlink.orchestrator.rerun_recording`), waiting
    for its header on stdin."""
    # A session of its own: the terminal's Ctrl-C goes to the run, which ends between
    # steps and tells this process so; the recording then finishes its .rrd.
    return subprocess.Popen([sys.executable, "-m", "flexlink.orchestrator.rerun_recording"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, start_new_session=True)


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
    text = DEFAULT_MODE
    for i, arg in enumerate(argv):
        if arg == "--rerun" and i + 1 < len(argv):
            text = argv[i + 1]
        elif arg.startswith("--rerun="):
            text = arg[len("--rerun="):]
    try:
        return parse_rerun_mode(text)[0] != "off"
    except ValueError:
        return False  # the command says so, without a process to stop


def parse_rerun_mode(text: str) -> tuple[str, str | None]:
    """``save``, ``spawn``, ``off``, ``connect`` or ``connect=URL`` -> (mode, url)."""
    mode, _, url = text.partition("=")
    if mode not in ("save", "spawn", "connect", "off") or (url and mode != "connect"):
        raise ValueError(
            f"--rerun {text!r}: allowed: save, spawn, connect, connect=URL, off")
    if url:
        split_url(url)
    if mode == "spawn":
        spawn_port()  # a bad FLEXLINK_RERUN_PORT is an option's problem too
    return mode, (url or None)


def split_url(url: str) -> tuple[str, int]:
    """``(host, port)`` of a ``rerun+http://host:port/proxy`` URL.

    Raises
    ------
    ValueError
        If the URL cannot be parsed or its port is out of range, naming it.
    """
    try:
        parsed = urlparse(url.replace("rerun+", "", 1))
        port = parsed.port
    except ValueError as exc:
        raise ValueError(f"--rerun connect={url}: not a URL ({exc}); expected "
                         f"e.g. {DEFAULT_URL}") from None
    if parsed.scheme not in ("http", "https") or not parsed.hostname:
        raise ValueError(f"--rerun connect={url}: expected rerun+http://HOST:PORT/proxy, "
                         f"e.g. {DEFAULT_URL}")
    return parsed.hostname, port or 9876


@atexit.register
def _stop_unused() -> None:
    for process in _PRESTARTED:
        process.kill()
        process.wait()
    _PRESTARTED.clear()
