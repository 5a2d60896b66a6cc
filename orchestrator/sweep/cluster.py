"""The sweep's Dask cluster: reaching it, starting a local one, watching its workers.

:func:`dask_client` gives a client of a new ``LocalCluster`` of worker *processes* on
this machine, one thread each (pythonfmu runs every FMU in its process's one
interpreter: threads would share its lock and add nothing), or of an existing cluster
through its scheduler's address. The local cluster's worker processes are started
with SIGINT blocked, so the Ctrl-C a terminal sends to its whole process group
reaches only the sweep process, which then stops the workers itself.

Nothing here waits without end. Reaching ``--scheduler`` takes at most
``connect_timeout`` (:data:`CONNECT_TIMEOUT`, 10 s) in all, and only succeeds if a
Dask scheduler answers there (:func:`probe_scheduler`); a signal cuts the wait
short. :class:`ClusterWatch` asks the scheduler for its workers every second
without blocking the sweep, and says when the cluster has had no worker, or the
scheduler has not answered, for ``cluster_timeout`` (:data:`CLUSTER_TIMEOUT`, 60 s).
"""

from __future__ import annotations

import logging
import math
import os
import signal
import socket
import struct
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from ..errors import ConfigError
from ..stopping import StopRequest

__all__ = ["dask_client", "default_workers", "probe_scheduler", "SchedulerError",
           "ClusterWatch", "bounded_call", "CONNECT_TIMEOUT", "CLUSTER_TIMEOUT"]

#: How often a connection's progress and the signals are looked at [s].
_CONNECT_POLL = 0.05
#: How long reaching ``--scheduler`` may take by default, every step included (the
#: connection, Dask's handshake, the client's registration) [s].
CONNECT_TIMEOUT = 10.0


#: How long a sweep waits by default with no worker on the cluster, or no answer from
#: its scheduler, before the points left get ``error`` rows [s].
CLUSTER_TIMEOUT = 60.0


#: How often the engine asks the scheduler for its workers [s].
_WATCH_INTERVAL = 1.0
#: How long the sweep's end waits for the scheduler's last answer [s].
_LAST_LOOK = 0.5


#: The longest handshake a scheduler sends (Dask's is about 100 bytes) [bytes].
_HANDSHAKE_BYTES = 64 * 1024


class SchedulerError(ConfigError):
    """The cluster named by ``--scheduler`` cannot be reached."""


class _StoppedConnecting(Exception):  # noqa: N818 - a stop, not an error
    """A signal was noted while the client connected."""


def default_workers() -> int:
    """The number of cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


@contextmanager
def _workers_without_sigint() -> Iterator[None]:
    """Processes started inside inherit SIGINT blocked (the sweep stops them itself)."""
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    # multiprocessing's resource tracker, when it starts, unblocks SIGINT in the thread
    # that starts it (bpo-33613): start it first, so the workers' spawns keep the mask.
    from multiprocessing import resource_tracker

    resource_tracker.ensure_running()
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def _receive(sock: socket.socket, count: int, deadline: float) -> bytes:
    data = bytearray()
    while len(data) < count:
        sock.settimeout(max(deadline - time.monotonic(), 1e-3))
        chunk = sock.recv(count - len(data))
        if not chunk:
            raise ConnectionResetError("the connection was closed")
        data += chunk
    return bytes(data)


def probe_scheduler(address: str, deadline: float, timeout: float = CONNECT_TIMEOUT) -> None:
    """Check that a Dask scheduler answers at ``address`` (``tcp://host:port``) before a
    client is made: one connection, Dask's handshake both ways, closed again.

    Dask's own client would wait without end for a listener that never answers, and
    allocate whatever size the first bytes of another protocol's answer spell (an HTTP
    server's ``HTTP/1.1`` is 3 EiB). Addresses of other schemes (``tls://``) are left to
    the client.

    Raises
    ------
    SchedulerError
        Naming the address and what answered there (nothing listening, no answer before
        ``deadline`` on :func:`time.monotonic`, something that is not Dask); ``timeout``
        is the time the deadline allowed in all (named in the message).
    """
    from distributed.comm.addressing import parse_address, parse_host_port
    from distributed.protocol.core import dumps, loads
    from distributed.protocol.utils import pack_frames, unpack_frames

    where = f"--scheduler {address}"
    try:
        scheme, location = parse_address(address)
        if scheme != "tcp":
            return
        host, port = parse_host_port(location, 8786)
    except (ValueError, TypeError) as exc:
        raise SchedulerError(f"{where}: not an address ({exc}); give tcp://host:port") from None
    try:
        sock = socket.create_connection((host, port),
                                        timeout=max(deadline - time.monotonic(), 1e-3))
    except ConnectionRefusedError:
        raise SchedulerError(f"{where}: nothing listens there (connection refused)") from None
    except TimeoutError:
        raise SchedulerError(f"{where}: no connection within {timeout:g} s "
                             "(--connect-timeout)") from None
    except OSError as exc:
        raise SchedulerError(f"{where}: cannot connect ({exc})") from None
    with sock:
        try:
            # Dask's handshake, plus a key Dask ignores whose blank line ends a request
            # for a line-reading server (HTTP), which then answers at once.
            mine = pack_frames(dumps({"compression": None,
                                      "python": tuple(sys.version_info)[:3],
                                      "pickle-protocol": 5,
                                      "flexlink-probe": "\r\n\r\n"}))
            sock.settimeout(max(deadline - time.monotonic(), 1e-3))
            sock.sendall(struct.pack("Q", len(mine)) + mine)
            (size,) = struct.unpack("Q", _receive(sock, 8, deadline))
            if not 0 < size <= _HANDSHAKE_BYTES:
                raise ValueError(f"a message of {size} bytes")
            theirs = loads(unpack_frames(_receive(sock, size, deadline)), deserialize=False)
            if not isinstance(theirs, dict) or "pickle-protocol" not in theirs:
                raise ValueError("not Dask's handshake")
        except TimeoutError:
            raise SchedulerError(
                f"{where}: accepted the connection but sent no Dask handshake within "
                f"{timeout:g} s (--connect-timeout): not a Dask scheduler, or a frozen "
                "one") from None
        except OSError as exc:
            raise SchedulerError(f"{where}: the connection was closed during Dask's "
                                 f"handshake ({exc}): not a Dask scheduler?") from None
        except Exception:  # noqa: BLE001 - whatever another protocol's bytes decode to
            raise SchedulerError(
                f"{where}: what answers there is not a Dask scheduler (another protocol: "
                "a dashboard's HTTP port? a scheduler's is usually 8786)") from None


def _connect(address: str, timeout: float, stop: StopRequest | None):
    """A client of the scheduler at ``address`` within ``timeout`` seconds in all; a
    signal noted in ``stop`` meanwhile raises :class:`_StoppedConnecting` at once.

    The connection is made in a thread of its own while this one watches the clock and
    the stop request (Dask's synchronous client blocks its caller and ignores both).
    """
    import threading

    from distributed import Client

    deadline = time.monotonic() + timeout
    made: dict[str, Any] = {}
    lock = threading.Lock()

    def connect() -> None:
        try:
            probe_scheduler(address, deadline, timeout)
            client = Client(address, timeout=max(deadline - time.monotonic(), 0.1))
        except BaseException as exc:  # noqa: BLE001 - handed to the waiting thread
            made["error"] = exc
            return
        with lock:
            if made.get("abandoned"):
                client.close()
            else:
                made["client"] = client

    thread = threading.Thread(target=connect, name="flexlink-connect", daemon=True)
    thread.start()
    while True:
        thread.join(_CONNECT_POLL)
        if not thread.is_alive():
            break
        if stop or time.monotonic() > deadline + 1.0:
            with lock:
                made["abandoned"] = True
            if stop:
                raise _StoppedConnecting
            raise SchedulerError(f"--scheduler {address}: no answer within {timeout:g} s "
                                 "(--connect-timeout)")
    if "client" in made:
        return made["client"]
    exc = made.get("error")
    if isinstance(exc, SchedulerError):
        raise exc
    if isinstance(exc, (OSError, TimeoutError, ValueError)):
        raise SchedulerError(f"--scheduler {address}: cannot connect "
                             f"({type(exc).__name__}: {exc})")
    raise SchedulerError(f"--scheduler {address}: the Dask client failed "
                         f"({type(exc).__name__}: {exc})")


def bounded_call(call: Callable[[], Any], seconds: float) -> None:
    """``call()`` in a thread of its own, waited for at most ``seconds`` (a frozen
    scheduler never answers Dask's synchronous calls)."""
    import threading

    def run() -> None:
        try:
            call()
        except Exception:  # noqa: BLE001, S110 - a lost scheduler: nothing left to tell it
            pass

    thread = threading.Thread(target=run, name="flexlink-bounded-call", daemon=True)
    thread.start()
    thread.join(seconds)


def _close_client(client) -> None:
    """Close a client in bounded time; after its scheduler was lost, without the
    tracebacks of the reconnection the close cancels."""
    logger = logging.getLogger("distributed.client")
    level = logger.level
    if client.status != "running":
        logger.setLevel(logging.CRITICAL)
    try:
        client.close(timeout=5)
    except Exception:  # noqa: BLE001, S110 - a scheduler that cannot be told: nothing to do
        pass
    finally:
        logger.setLevel(level)


@contextmanager
def dask_client(workers: int | None = None, scheduler: str | None = None,
                connect_timeout: float = CONNECT_TIMEOUT,
                stop: StopRequest | None = None) -> Iterator[tuple[Any, str]]:
    """A Dask client and a description of its cluster: a new ``LocalCluster`` of
    ``workers`` processes (one thread each), or the cluster at ``scheduler``.

    Raises
    ------
    SchedulerError
        If no Dask scheduler answers at ``scheduler`` within ``connect_timeout``
        seconds (all steps together).
    """
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            client = _connect(scheduler, connect_timeout, stop)
        except _StoppedConnecting:
            yield None, f"scheduler {scheduler} (not connected: stopped)"
            return
        try:
            yield client, f"scheduler {scheduler}"
        finally:
            _close_client(client)
        return
    n = workers or default_workers()
    with _workers_without_sigint():
        # No dashboard; the scheduler's HTTP endpoints on a free port of localhost (not
        # Dask's default 8787, which another cluster may hold).
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               dashboard_address=None, silence_logs=logging.ERROR,
                               host="127.0.0.1",
                               scheduler_kwargs={"dashboard_address": "127.0.0.1:0"})
        client = Client(cluster)
    try:
        from .worker_logs import QuietShutdownPlugin

        client.register_plugin(QuietShutdownPlugin())
        yield client, f"local: {n} worker process{'es' if n != 1 else ''}, 1 thread each"
    finally:
        client.close()
        cluster.close()


class ClusterWatch:
    """The cluster's workers and its scheduler's answers, asked for every
    :data:`_WATCH_INTERVAL` seconds without blocking the sweep (a frozen scheduler would
    block Dask's synchronous calls for good).

    :meth:`check` says a worker that leaves (Dask runs its points again elsewhere) and a
    cluster without workers (``waiting for workers on ADDRESS``), and returns why the
    sweep cannot go on once the cluster has had no worker, or the scheduler has not
    answered, for ``timeout`` seconds.
    """

    def __init__(self, client, address: str, timeout: float,
                 say: Callable[[str], None]) -> None:
        self.client = client
        self.address = address
        self.timeout = timeout
        self.say = say
        self.workers: set[str] | None = None
        self.lost = 0
        self.pending = None
        self.asked = -math.inf
        self.answered = time.monotonic()
        self.idle_since: float | None = None

    def _ask(self) -> None:
        import asyncio

        scheduler = self.client.scheduler
        if self.client.status != "running" or scheduler is None:
            return
        self.pending = asyncio.run_coroutine_threadsafe(
            scheduler.identity(n_workers=-1), self.client.loop.asyncio_loop)
        self.asked = time.monotonic()

    def _answer(self, info: dict[str, Any]) -> None:
        now = self.answered = time.monotonic()
        workers = set(info.get("workers", ()))
        for gone in sorted((self.workers or set()) - workers):
            self.lost += 1
            self.say(f"worker {gone} left the cluster: Dask runs its points again (on the "
                     "other workers, or on this one once its nanny restarts it; a point that "
                     "loses 3 workers gets an error row)")
        if not workers and self.idle_since is None:
            self.idle_since = now
            self.say(f"waiting for workers on {self.address} (up to {self.timeout:g} s: "
                     "--cluster-timeout)")
        elif workers:
            self.idle_since = None
        self.workers = workers

    def worked(self) -> None:
        """A point finished: the scheduler and some worker were there (whatever the last
        answer said)."""
        self.idle_since = None
        self.answered = max(self.answered, time.monotonic())

    def check(self) -> str | None:
        """``None`` while the sweep can go on, else why it cannot."""
        now = time.monotonic()
        if self.pending is not None and self.pending.done():
            try:
                self._answer(self.pending.result())
            except Exception:  # noqa: BLE001, S110 - unanswered: the clock below decides
                pass
            self.pending = None
        if self.pending is None and now - self.asked >= _WATCH_INTERVAL:
            self._ask()
        if now - self.answered > self.timeout:
            return (f"the scheduler at {self.address} has not answered for "
                    f"{self.timeout:g} s (--cluster-timeout): lost or frozen")
        # (An answer must confirm the whole time without workers: a stale one does not.)
        if self.idle_since is not None and self.answered - self.idle_since > self.timeout:
            return (f"no worker on the cluster at {self.address} for {self.timeout:g} s "
                    "(--cluster-timeout): its workers were lost or never came")
        return None

    def last_look(self, wait: float = _LAST_LOOK) -> None:
        """One more answer at the end, to a question asked now and waited for up to
        ``wait`` seconds: a worker lost and replaced between two looks (points faster
        than :data:`_WATCH_INTERVAL`) is said and counted all the same."""
        if self.pending is not None:  # asked before the last points ended: not this look
            self.pending.cancel()
            self.pending = None
        self._ask()
        if self.pending is None:
            return
        try:
            self._answer(self.pending.result(timeout=wait))
        except Exception:  # noqa: BLE001, S110 - unanswered: nothing more to say
            pass
        self.pending = None

    def close(self) -> None:
        if self.pending is not None:
            self.pending.cancel()
