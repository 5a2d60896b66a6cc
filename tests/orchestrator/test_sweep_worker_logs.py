"""A local cluster's workers leave the shutdown heartbeat race out of the terminal, and
only that: the message is distributed's own, other errors still show."""

from __future__ import annotations

import inspect
import logging
import subprocess
import sys
import textwrap

import distributed.worker
from flexlink.orchestrator.sweep.worker_logs import (
    HEARTBEAT_LOST,
    WORKER_LOGGER,
    HeartbeatLostFilter,
)


def _record(name: str, msg: str) -> logging.LogRecord:
    return logging.LogRecord(name, logging.ERROR, __file__, 1, msg, None, None)


def test_the_filtered_message_is_the_one_distributed_logs_from_a_heartbeat():
    source = inspect.getsource(distributed.worker.Worker.heartbeat)
    assert f'logger.exception("{HEARTBEAT_LOST}' in source
    assert distributed.worker.logger.name == WORKER_LOGGER


def test_only_the_workers_heartbeat_record_is_dropped():
    keep = HeartbeatLostFilter().filter
    assert not keep(_record(WORKER_LOGGER, HEARTBEAT_LOST + "."))
    assert keep(_record(WORKER_LOGGER, "Compute Failed"))
    assert keep(_record("distributed.nanny", HEARTBEAT_LOST + "."))
    assert keep(_record("flexlink", HEARTBEAT_LOST + "."))


_SCRIPT = textwrap.dedent("""
    import logging

    from flexlink.orchestrator.sweep import dask_client

    def log_both():
        logger = logging.getLogger("distributed.worker")
        try:
            raise OSError("Stream is closed")
        except OSError:
            logger.exception("Failed to communicate with scheduler during heartbeat.")
            logger.error("flexlink test: another worker error")
        return True

    with dask_client(workers=1) as (client, _):
        assert all(client.run(log_both).values())
""")


def test_a_local_clusters_workers_log_other_errors_but_not_the_heartbeat_race():
    proc = subprocess.run([sys.executable, "-c", _SCRIPT], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "flexlink test: another worker error" in proc.stderr
    assert "during heartbeat" not in proc.stderr and "Traceback" not in proc.stderr
