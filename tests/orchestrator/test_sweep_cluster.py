"""A sweep never waits without end on its cluster: an address where no Dask scheduler
answers is refused within the connect timeout (a signal cuts it short), a lost worker's
points run again (said), a cluster without workers or a lost or frozen scheduler gives
the points left ``error`` rows within the cluster timeout, blaming the right part.

Listeners are local TCP servers on 127.0.0.1; clusters are ``dask scheduler`` and
``dask worker`` processes (or a ``LocalCluster``) whose processes the tests kill."""

from __future__ import annotations

import http.server
import io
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

import pytest
from flexlink.orchestrator.scenario import ScenarioOptions
from flexlink.orchestrator.stopping import StopRequest
from flexlink.orchestrator.sweep import SchedulerError, SweepSpec, dask_client, run_sweep
from flexlink.orchestrator.sweep.engine import CLUSTER_TIMEOUT, CONNECT_TIMEOUT, probe_scheduler

#: Six points of about 0.3 s each on one worker: time to lose a part mid-sweep.
SPEC = SweepSpec.from_text(["plant.payload_mass=3:5:6"], base=ScenarioOptions(stop=1.0))


@pytest.fixture(autouse=True)
def _cache(fmu_cache, monkeypatch):
    monkeypatch.setenv("FLEXLINK_CACHE", str(fmu_cache))


# ------------------------------------------------------------------ listeners
@contextmanager
def _listener(answer: bytes | None) -> Iterator[tuple[str, list]]:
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
def _http_server() -> Iterator[str]:
    """An HTTP server (a dashboard's port given as the scheduler's)."""
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0),
                                             http.server.SimpleHTTPRequestHandler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        yield f"tcp://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()


def _closed_port() -> str:
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    sock.close()
    return f"tcp://127.0.0.1:{port}"


def _refused(address: str, timeout: float = 2.0) -> tuple[str, float]:
    started = time.monotonic()
    with pytest.raises(SchedulerError) as caught:
        probe_scheduler(address, started + timeout, timeout)
    return str(caught.value), time.monotonic() - started


def test_the_documented_bounds():
    assert CONNECT_TIMEOUT == 10.0 and CLUSTER_TIMEOUT == 60.0  # the help and README say so


def test_a_listener_that_never_answers_is_refused_within_the_timeout():
    with _listener(None) as (address, accepted):
        message, seconds = _refused(address, 1.5)
    assert accepted  # it did accept: the wait was for Dask's handshake
    assert message == (f"--scheduler {address}: accepted the connection but sent no Dask "
                       "handshake within 1.5 s (--connect-timeout): not a Dask scheduler, "
                       "or a frozen one")
    assert 1.4 < seconds < 2.5


@pytest.mark.parametrize("answer", [b"HTTP/1.1 400 Bad Request\r\n\r\n", os.urandom(4096),
                                    b"\x00" * 64, b"\xff" * 8 + b"x" * 100])
def test_a_listener_that_sends_anything_else_is_not_a_scheduler(answer):
    with _listener(answer) as (address, _):
        message, seconds = _refused(address)
    assert message.startswith(f"--scheduler {address}: ")
    assert "not a Dask scheduler" in message
    assert seconds < 1.0  # no allocation of what the bytes spell, no wait


def test_an_http_server_is_not_a_scheduler():
    with _http_server() as address:
        message, seconds = _refused(address)
    assert message == (f"--scheduler {address}: what answers there is not a Dask scheduler "
                       "(another protocol: a dashboard's HTTP port? a scheduler's is usually "
                       "8786)")
    assert seconds < 1.0


def test_a_closed_port_is_refused_at_once():
    address = _closed_port()
    message, seconds = _refused(address)
    assert message == f"--scheduler {address}: nothing listens there (connection refused)"
    assert seconds < 0.5  # not Dask's 10 s of retries


def test_a_signal_cuts_the_connection_short():
    stop = StopRequest()
    with _listener(None) as (address, accepted):
        threading.Timer(0.5, stop.note, (signal.SIGINT,)).start()
        started = time.monotonic()
        with dask_client(scheduler=address, connect_timeout=60, stop=stop) as (client, what):
            seconds = time.monotonic() - started
    assert client is None and what == f"scheduler {address} (not connected: stopped)"
    assert accepted and 0.4 < seconds < 1.0


# ------------------------------------------------------------------ clusters
def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONWARNINGS": "ignore"}


@contextmanager
def _cluster(tmp_path: Path, worker: str | None) -> Iterator[tuple[str, list]]:
    """A ``dask scheduler`` and (``worker``: ``"nanny"`` or ``"no-nanny"``) one
    ``dask worker`` of one thread, as processes of their own; killed at the end."""
    address_file = tmp_path / "scheduler.json"
    procs = [subprocess.Popen(
        [sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port", "0",
         "--no-dashboard", "--scheduler-file", str(address_file)],
        env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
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
                env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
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


class _OnFirstRow:
    """``on_row`` that does ``action(row)`` once, when the first point is complete."""

    def __init__(self, action) -> None:
        self.action = action
        self.at: float | None = None

    def __call__(self, row) -> None:
        if self.at is None and row.status == "complete":
            self.action(row)
            self.at = time.monotonic()


def _worker_pid(row) -> int:
    return int(row.worker.rpartition(":")[2])


def test_a_local_workers_points_run_again_when_it_is_killed_and_this_is_said():
    news = io.StringIO()
    kill = _OnFirstRow(lambda row: os.kill(_worker_pid(row), signal.SIGKILL))
    with dask_client(workers=1) as (client, _):
        result = run_sweep(SPEC, client=client, progress=news, on_row=kill,
                           cluster_timeout=60)
    rows = result.rows
    assert [r.status for r in rows] == ["complete"] * 6
    assert len({_worker_pid(r) for r in rows}) == 2  # the restarted worker ran the rest
    assert result.totals["lost_workers"] == 1
    assert "left the cluster: Dask runs its points again" in news.getvalue()


def test_the_only_worker_lost_gives_the_rest_error_rows_within_the_cluster_timeout(tmp_path):
    news = io.StringIO()
    kill = _OnFirstRow(lambda row: os.kill(_worker_pid(row), signal.SIGKILL))
    with _cluster(tmp_path, "no-nanny") as (address, _):
        result = run_sweep(SPEC, scheduler=address, progress=news, on_row=kill,
                           cluster_timeout=2)
        ended = time.monotonic()
    errors = [r for r in result.rows if r.status == "error"]
    assert result.rows[0].status == "complete" and len(errors) >= 4
    for row in errors:
        assert row.error == (f"no worker on the cluster at {address} for 2 s "
                             "(--cluster-timeout): its workers were lost or never came")
    # Noticed within one look at the scheduler (1 s) after the 2 s.
    assert ended - kill.at < 2 + 2.5
    assert f"waiting for workers on {address}" in news.getvalue()
    assert result.totals["lost_workers"] == 1


def test_a_scheduler_without_workers_is_said_and_bounded(tmp_path):
    news = io.StringIO()
    with _cluster(tmp_path, None) as (address, _):
        started = time.monotonic()
        result = run_sweep(SPEC, scheduler=address, progress=news, cluster_timeout=1)
        seconds = time.monotonic() - started
    assert news.getvalue().startswith(f"waiting for workers on {address} (up to 1 s: "
                                      "--cluster-timeout)\n")
    assert [r.status for r in result.rows] == ["error"] * 6
    assert seconds < 1 + 3  # connecting, one look at the scheduler after the 1 s


def test_a_lost_scheduler_is_blamed_not_the_worker(tmp_path, capfd):
    with _cluster(tmp_path, "nanny") as (address, procs):
        kill = _OnFirstRow(lambda row: procs[0].kill())
        result = run_sweep(SPEC, scheduler=address, progress=io.StringIO(), on_row=kill,
                           cluster_timeout=60)
        ended = time.monotonic()
    errors = [r for r in result.rows if r.status == "error"]
    assert len(errors) >= 4 and ended - kill.at < 5
    for row in errors:
        assert row.error == f"the scheduler at {address} was lost before the point finished"
    assert "Traceback" not in capfd.readouterr().err


def test_a_frozen_scheduler_gives_error_rows_within_the_cluster_timeout(tmp_path):
    with _cluster(tmp_path, "nanny") as (address, procs):
        freeze = _OnFirstRow(lambda row: os.kill(procs[0].pid, signal.SIGSTOP))
        result = run_sweep(SPEC, scheduler=address, progress=io.StringIO(), on_row=freeze,
                           cluster_timeout=2)
        ended = time.monotonic()
    errors = [r for r in result.rows if r.status == "error"]
    assert len(errors) >= 4 and ended - freeze.at < 2 + 7  # and the client's 5 s close
    for row in errors:
        assert row.error == (f"the scheduler at {address} has not answered for 2 s "
                             "(--cluster-timeout): lost or frozen")
