"""A sweep never waits without end on its cluster: an address where no Dask scheduler
answers is refused within the connect timeout (a signal cuts it short), a lost worker's
points run again (said), a cluster without workers or a lost or frozen scheduler gives
the points left ``error`` rows within the cluster timeout, blaming the right part.

Listeners are local TCP servers on 127.0.0.1; clusters are ``dask scheduler`` and
``dask worker`` processes (or a ``LocalCluster``) whose processes the tests kill."""

from __future__ import annotations

import io
import os
import signal
import threading
import time

import distributed  # noqa: F401 - imported before any clock starts (it takes seconds)
import pytest
from flexlink.orchestrator.scenario import ScenarioOptions
from flexlink.orchestrator.stopping import StopRequest
from flexlink.orchestrator.sweep import SchedulerError, SweepSpec, dask_client, run_sweep
from flexlink.orchestrator.sweep.cluster import CLUSTER_TIMEOUT, CONNECT_TIMEOUT, probe_scheduler

from tests.orchestrator.listeners import closed_port, dask_processes, http_server, listener

#: Six points of about 0.3 s each on one worker: time to lose a part mid-sweep.
SPEC = SweepSpec.from_text(["plant.payload_mass=3:5:6"], base=ScenarioOptions(stop=1.0))


@pytest.fixture(autouse=True)
def _cache(fmu_cache, monkeypatch):
    monkeypatch.setenv("FLEXLINK_CACHE", str(fmu_cache))


def _refused(address: str, timeout: float = 2.0) -> tuple[str, float]:
    started = time.monotonic()
    with pytest.raises(SchedulerError) as caught:
        probe_scheduler(address, started + timeout, timeout)
    return str(caught.value), time.monotonic() - started


def test_the_documented_bounds():
    assert CONNECT_TIMEOUT == 10.0 and CLUSTER_TIMEOUT == 60.0  # the help and README say so


def test_a_listener_that_never_answers_is_refused_within_the_timeout():
    with listener(None) as (address, accepted):
        message, seconds = _refused(address, 1.5)
    assert accepted  # it did accept: the wait was for Dask's handshake
    assert message == (f"--scheduler {address}: accepted the connection but sent no Dask "
                       "handshake within 1.5 s (--connect-timeout): not a Dask scheduler, "
                       "or a frozen one")
    assert 1.4 < seconds < 2.5


@pytest.mark.parametrize("answer", [b"HTTP/1.1 400 Bad Request\r\n\r\n", os.urandom(4096),
                                    b"\x00" * 64, b"\xff" * 8 + b"x" * 100])
def test_a_listener_that_sends_anything_else_is_not_a_scheduler(answer):
    with listener(answer) as (address, _):
        message, seconds = _refused(address)
    assert message.startswith(f"--scheduler {address}: ")
    assert "not a Dask scheduler" in message
    assert seconds < 1.0  # no allocation of what the bytes spell, no wait


def test_an_http_server_is_not_a_scheduler():
    with http_server() as address:
        message, seconds = _refused(address)
    assert message == (f"--scheduler {address}: what answers there is not a Dask scheduler "
                       "(another protocol: a dashboard's HTTP port? a scheduler's is usually "
                       "8786)")
    assert seconds < 1.0


def test_a_closed_port_is_refused_at_once():
    address = closed_port()
    message, seconds = _refused(address)
    assert message == f"--scheduler {address}: nothing listens there (connection refused)"
    assert seconds < 0.5  # not Dask's 10 s of retries


@pytest.mark.parametrize("kind", ["closed", "junk", "silent"])
def test_connecting_through_the_client_is_refused_within_its_bound(kind):
    """The whole way in (probe, then Dask's client) as the sweep takes it."""
    started = time.monotonic()
    if kind == "closed":
        with pytest.raises(SchedulerError, match="connection refused"):
            with dask_client(scheduler=closed_port(), connect_timeout=10):
                pass
        assert time.monotonic() - started < 1.0  # Dask alone retried for 10 s
        return
    with listener(None if kind == "silent" else b"\xff" * 4096) as (address, _):
        with pytest.raises(SchedulerError, match=f"--scheduler {address}: "):
            with dask_client(scheduler=address, connect_timeout=1.0):
                pass
    assert time.monotonic() - started < (2.0 if kind == "silent" else 1.0)


def test_a_signal_cuts_the_connection_short():
    stop = StopRequest()
    with listener(None) as (address, accepted):
        threading.Timer(0.5, stop.note, (signal.SIGINT,)).start()
        started = time.monotonic()
        with dask_client(scheduler=address, connect_timeout=60, stop=stop) as (client, what):
            seconds = time.monotonic() - started
    assert client is None and what == f"scheduler {address} (not connected: stopped)"
    assert accepted and 0.4 < seconds < 1.0


# ------------------------------------------------------------------ clusters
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
    with dask_processes(tmp_path, "no-nanny") as (address, _):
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
    with dask_processes(tmp_path, None) as (address, _):
        started = time.monotonic()
        result = run_sweep(SPEC, scheduler=address, progress=news, cluster_timeout=1)
        seconds = time.monotonic() - started
    assert news.getvalue().startswith(f"waiting for workers on {address} (up to 1 s: "
                                      "--cluster-timeout)\n")
    assert [r.status for r in result.rows] == ["error"] * 6
    assert seconds < 1 + 3  # connecting, one look at the scheduler after the 1 s


def test_a_lost_scheduler_is_blamed_not_the_worker(tmp_path, capfd):
    with dask_processes(tmp_path, "nanny") as (address, procs):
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
    with dask_processes(tmp_path, "nanny") as (address, procs):
        freeze = _OnFirstRow(lambda row: os.kill(procs[0].pid, signal.SIGSTOP))
        result = run_sweep(SPEC, scheduler=address, progress=io.StringIO(), on_row=freeze,
                           cluster_timeout=2)
        ended = time.monotonic()
    errors = [r for r in result.rows if r.status == "error"]
    assert len(errors) >= 4 and ended - freeze.at < 2 + 7  # and the client's 5 s close
    for row in errors:
        assert row.error == (f"the scheduler at {address} has not answered for 2 s "
                             "(--cluster-timeout): lost or frozen")


def test_a_finished_point_whose_result_cannot_be_fetched_is_waited_for_again(all_fmus):
    """Dask may call a point finished whose worker is then lost with its result: the
    fetch is bounded (the point goes back to the waiting set) instead of blocking the
    sweep forever; a fetched result or a failure is the row."""
    import time as clock

    from flexlink.orchestrator.sweep import plan_sweep
    from flexlink.orchestrator.sweep.engine import _FETCH_WAIT, _Session

    plan = plan_sweep(SweepSpec.from_text(["plant.payload_mass=3,4"],
                                          base=ScenarioOptions(stop=0.01)))
    session = _Session(plan, None, {}, io.StringIO(), None)

    release = threading.Event()

    class Stranded:  # a lost worker's result, or a frozen scheduler: no answer (yet)
        calls = 0

        def result(self, timeout=None):
            Stranded.calls += 1
            release.wait(30)
            raise RuntimeError("worker said no")

    class Failed:
        def result(self, timeout=None):
            raise RuntimeError("worker said no")

    stranded = Stranded()
    for _ in range(3):  # asked on three turns of the loop: one fetch, each turn bounded
        started = clock.monotonic()
        assert session._finished(plan.tasks[0], stranded, "tcp://x:1") is False
        assert clock.monotonic() - started < _FETCH_WAIT + 0.5 and session.rows == {}
    assert Stranded.calls == 1
    release.set()
    assert session._finished(plan.tasks[0], stranded, "tcp://x:1") is True
    assert session.rows[0].status == "error"
    assert session._finished(plan.tasks[1], Failed(), "tcp://x:1") is True
    assert session.rows[1].status == "error"
    assert session.rows[1].error == ("the cluster could not run it (RuntimeError: worker "
                                     "said no)")

    class CommClosedError(OSError):  # distributed's, by name: the scheduler went mid-fetch
        pass

    class Cut:
        def result(self, timeout=None):
            raise CommClosedError("in <TCP (closed) ConnectionPool.gather local=tcp://"
                                  "127.0.0.1:2 remote=tcp://x:1>: ConnectionResetError")

    session.rows.clear()
    assert session._finished(plan.tasks[0], Cut(), "tcp://x:1") is True
    assert session.rows[0].error == "the scheduler at tcp://x:1 was lost before the point finished"
