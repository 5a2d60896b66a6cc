"""Stream a co-simulation to Rerun without slowing it or waiting on a viewer.

:class:`RerunSink` is the observer the master sees. It starts the recording in a
process of its own (:mod:`~flexlink.orchestrator.rerun_recording`, which imports
rerun and draws), hands it the blocks of results through a pipe from a thread
(the master never waits on it), and at the end gives it a bounded time
(:data:`CLOSE_TIMEOUT`) to finish: the ``.rrd`` then holds every block, or the
run goes on without live signals and says so. A viewer is probed before
anything is started (:func:`viewer_reachable`): an absent viewer, or a frozen
one that accepts TCP but never answers, is a warning, not a stall.
"""

from __future__ import annotations

import json
import queue
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from . import rerun_process
from .observers import Observer
from .rerun_process import DEFAULT_URL, parse_rerun_mode, split_url
from .rerun_recording import (
    BEAM_COLOURS,
    BEAM_EXAGGERATION,
    BEAM_FRAME_INTERVAL,
    BEAM_VIEW_HALF_WIDTH,
    BLOCK,
    COLUMNS,
    END,
    HEADER,
    blueprint_for,
    frame,
)

__all__ = [
    "RerunSink", "BEAM_EXAGGERATION", "BEAM_FRAME_INTERVAL", "BEAM_VIEW_HALF_WIDTH",
    "BEAM_COLOURS", "DEFAULT_URL", "parse_rerun_mode", "blueprint_for",
    "viewer_reachable", "viewer_in_use", "split_url", "CLOSE_TIMEOUT",
]

#: How long the recording may take to finish after the run [s] (a signal cuts it short).
CLOSE_TIMEOUT = 10.0
#: How often that wait looks at the stop request [s].
_POLL = 0.05
#: The HTTP/2 connection preface and an empty SETTINGS frame (RFC 9113, 3.4).
_HTTP2_HELLO = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes([0, 0, 0, 4, 0, 0, 0, 0, 0])


def _warn_stderr(message: str) -> None:
    print(f"Warning: {message}", file=sys.stderr)


def viewer_reachable(url: str, timeout: float = 0.5) -> bool:
    """Whether a gRPC server (a Rerun viewer) answers at the URL's host and port.

    rerun's gRPC sink does not fail when nobody listens: it retries (about 5 s at
    connect and 5 s at exit), and a listener that accepts TCP but never answers
    (a frozen viewer) makes it wait forever at exit. So the master asks first: it
    opens an HTTP/2 connection and expects the server's SETTINGS frame.
    """
    host, port = split_url(url)
    try:
        with socket.create_connection((host, port), timeout=timeout) as conn:
            conn.settimeout(timeout)
            conn.sendall(_HTTP2_HELLO)
            reply = conn.recv(9)
    except OSError:
        return False
    return len(reply) >= 4 and reply[3] == 4  # frame type 4: SETTINGS


def viewer_in_use(port: int) -> str | None:
    """What ``--rerun spawn`` says when a viewer already listens on ``port`` (rerun then
    streams into it instead of starting another); ``None`` when none does."""
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    if not viewer_reachable(url):
        return None
    return (f"a Rerun viewer already listens at 127.0.0.1:{port}: the run streams into it "
            "(set FLEXLINK_RERUN_PORT to start one of its own on another port)")


class RerunSink(Observer):
    """Sends the blocks of a run to the recording process.

    Parameters
    ----------
    mode : str
        ``save`` (``run.rrd`` in ``out_dir``), ``spawn``, ``connect`` or ``off``.
    out_dir : Path
        Output folder (``save``).
    roles : dict
        Which instance is the plant, the controller and the observer.
    theta_d : float
        Set-point drawn on the hub-angle panel.
    plant_modes : int
        Elastic modes of the plant (for the beam picture).
    url : str, optional
        gRPC URL for ``connect``.
    warn : callable
        Where a warning goes (the run's stderr).
    stop : StopRequest, optional
        The run's stop request: a signal noted while :meth:`close` waits for the
        recording cuts the wait short.
    """

    def __init__(self, mode, out_dir: Path, roles, theta_d: float | None, plant_modes: int,
                 url: str | None = None, recording_id: str = "flexlink",
                 warn: Callable[[str], None] = _warn_stderr, stop=None) -> None:
        self.mode = mode
        self._stop = stop
        self.path = Path(out_dir) / "run.rrd" if mode == "save" else None
        self._warn = warn
        self._proc: subprocess.Popen | None = None
        self._queue: queue.Queue[bytes | None] = queue.Queue()
        self._writer: threading.Thread | None = None
        if mode == "connect":
            url = url or DEFAULT_URL
            if not viewer_reachable(url):
                warn(f"no Rerun viewer listening at {url}; the run goes on without live "
                     "signals")
                self.mode = "off"
        if mode == "spawn":
            notice = viewer_in_use(rerun_process.spawn_port())
            if notice:
                warn(notice)
        if self.mode == "off":
            return
        header = {"mode": mode, "out_dir": str(out_dir), "roles": roles, "theta_d": theta_d,
                  "plant_modes": plant_modes, "url": url, "recording_id": recording_id}
        self._proc = rerun_process.take_prestarted() or rerun_process.spawn()
        self._writer = threading.Thread(target=self._write, name="rerun-sink", daemon=True)
        self._writer.start()
        self._queue.put(frame(HEADER, json.dumps(header).encode()))

    def _write(self) -> None:
        stdin = self._proc.stdin
        try:
            while (message := self._queue.get()) is not None:
                stdin.write(message)
            stdin.close()
        except (BrokenPipeError, OSError):
            pass  # the recording process ended: close() says why

    def start(self, columns, grid=None) -> None:
        self._width = len(columns) + 1
        if self.mode != "off":
            self._queue.put(frame(COLUMNS, json.dumps(list(columns)).encode()))

    def block(self, times: np.ndarray, values: np.ndarray) -> None:
        """Queue one block (copied: the master reuses its buffer)."""
        if self.mode != "off" and len(times):
            data = np.column_stack((times, values)).astype(np.float64, copy=False)
            self._queue.put(frame(BLOCK, data.tobytes()))

    def finish(self, result=None) -> None:
        self.close()

    def close(self, timeout: float = CLOSE_TIMEOUT) -> None:
        """Tell the recording the run ended and wait (at most ``timeout``) for it."""
        if self.mode == "off" or self._proc is None:
            return
        self.mode = "off"
        self._queue.put(frame(END))
        self._queue.put(None)
        proc = self._proc
        deadline = time.monotonic() + timeout
        signals = self._stop.count if self._stop is not None else 0

        def give_up() -> bool:  # the bound, or a signal since the wait began
            return time.monotonic() >= deadline or (
                self._stop is not None and self._stop.count > signals)

        while self._writer.is_alive() and not give_up():
            self._writer.join(_POLL)
        late = self._writer.is_alive()
        if not late:
            proc.stdin = None  # the writer closed it
            while True:
                try:
                    out, err = proc.communicate(timeout=_POLL)
                    break
                except subprocess.TimeoutExpired:
                    if give_up():
                        late = True
                        break
        if late:
            proc.kill()
            self._writer.join()
            proc.stdin = None
            out, err = proc.communicate()
            cut = self._stop is not None and self._stop.count > signals
            why = (f"was cut short by {self._stop.name}" if cut else
                   f"did not finish within {timeout:g} s (a frozen viewer?)")
            self._warn(f"the Rerun recording {why}; the run's other results are written "
                       "without it")
        for line in out.decode(errors="replace").splitlines():
            if line.strip():
                self._warn(line.strip())
        if proc.returncode not in (0, -9):
            tail = (err.decode(errors="replace").strip().splitlines() or ["no message"])[-1]
            self._warn(f"the Rerun recording failed ({tail[:200]}); the run's other results "
                       "are written without it")
