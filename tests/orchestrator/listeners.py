"""Local TCP listeners that are not Dask schedulers, and a Dask cluster of separate
processes, for the sweep's tests of its cluster (127.0.0.1 only)."""

from __future__ import annotations

import http.server
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def listener(answer: bytes | None) -> Iterator[tuple[str, list]]:
    """A TCP server on 127.0.0.1 that accepts and sends ``answer`` (None: stays silent,
    the connection open); its address and the connections it accepted."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(8)
    accepted: list[socket.socket] = []

    def serve() -> None:
        while True:
            try:
                conn, _ = server.accept()
            except OSError:
                return
            accepted.append(conn)
            if answer is not None:
                conn.sendall(answer)

    threading.Thread(target=serve, daemon=True).start()
    try:
        yield f"tcp://127.0.0.1:{server.getsockname()[1]}", accepted
    finally:
        server.close()
        for conn in accepted:
            conn.close()


@contextmanager
def http_server() -> Iterator[str]:
    """An HTTP server (a dashboard's port given as the scheduler's)."""
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0),
                                             http.server.SimpleHTTPRequestHandler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        yield f"tcp://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()


def closed_port() -> str:
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    sock.close()
    return f"tcp://127.0.0.1:{port}"


def _env(env: dict[str, str] | None) -> dict[str, str]:
    return {**(env if env is not None else os.environ), "PYTHONWARNINGS": "ignore"}


@contextmanager
def dask_processes(tmp_path: Path, worker: str | None,
                   env: dict[str, str] | None = None) -> Iterator[tuple[str, list]]:
    """A ``dask scheduler`` and (``worker``: ``"nanny"`` or ``"no-nanny"``) one
    ``dask worker`` of one thread, as processes of their own; killed at the end."""
    address_file = tmp_path / "scheduler.json"
    procs = [subprocess.Popen(
        [sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port", "0",
         "--no-dashboard", "--scheduler-file", str(address_file)],
        env=_env(env), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        deadline = time.monotonic() + 60
        while not address_file.is_file() or not address_file.read_text().strip():
            assert time.monotonic() < deadline and procs[0].poll() is None
            time.sleep(0.05)
        address = json.loads(address_file.read_text())["address"]
        if worker is not None:
            procs.append(subprocess.Popen(
                [sys.executable, "-m", "dask", "worker", address, "--nthreads", "1",
                 "--no-dashboard", f"--{worker}"],
                env=_env(env), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
            from distributed import Client

            with Client(address, timeout=30) as client:  # (a short cluster timeout must
                client.wait_for_workers(1, timeout=60)  # not count the worker's start-up)
        yield address, procs
    finally:
        for proc in procs:
            if proc.poll() is None:
                os.kill(proc.pid, signal.SIGCONT)
                proc.kill()
            proc.wait(timeout=30)
