"""What a local cluster's workers leave out of the terminal.

When a sweep ends (done or Ctrl-C), the local cluster's scheduler, which lives in
the sweep's own process, removes each worker and closes its connections. A
worker whose heartbeat was on its way at that moment finds the stream closed and
logs ``Failed to communicate with scheduler during heartbeat.`` at ERROR, with a
twenty-line traceback (distributed's ``Worker.heartbeat``). It is a race of
every shutdown, not a fault: the sweep has its rows already and tells the user
how it ended. :class:`QuietShutdownPlugin` drops that one record in the workers
of clusters the sweep starts itself; an external ``--scheduler``'s workers are
left alone, since there a lost scheduler is news.
"""

from __future__ import annotations

import logging

from distributed.diagnostics.plugin import WorkerPlugin

__all__ = ["HEARTBEAT_LOST", "WORKER_LOGGER", "HeartbeatLostFilter", "QuietShutdownPlugin"]

#: The start of the message distributed's worker logs when a heartbeat finds the
#: scheduler's stream closed.
HEARTBEAT_LOST = "Failed to communicate with scheduler during heartbeat"
#: The logger that emits it.
WORKER_LOGGER = "distributed.worker"


class HeartbeatLostFilter(logging.Filter):
    """Drops the worker's "failed to communicate ... during heartbeat" record."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not (record.name == WORKER_LOGGER and isinstance(record.msg, str)
                    and record.msg.startswith(HEARTBEAT_LOST))


class QuietShutdownPlugin(WorkerPlugin):
    """Installs :class:`HeartbeatLostFilter` on a worker's logger (also on a worker
    its nanny restarts)."""

    name = "flexlink-quiet-shutdown"

    def setup(self, worker) -> None:
        logger = logging.getLogger(WORKER_LOGGER)
        if not any(isinstance(f, HeartbeatLostFilter) for f in logger.filters):
            logger.addFilter(HeartbeatLostFilter())
