"""What a Dask worker does with one point: run it, return its summary (and run folder).

:func:`run_point` is the function the sweep submits. It runs in a worker
process, one point at a time per thread; the process keeps its FMU instances
between points (an :class:`~flexlink.orchestrator.pool.InstancePool` per
thread, reset with ``fmi2Reset``), so only its first point pays for loading the
FMUs. The point runs through the same job code as ``flexlink cosim run``
(:func:`~flexlink.orchestrator.job.run_job` into a temporary folder whose files
are returned when the run folder is kept, else
:func:`~flexlink.orchestrator.job.summarise_job`, which writes nothing), so its
summary is the one ``cosim run`` would write. An FMU failure is the point's
status (``failed``); anything else that stops it (its FMUs cannot be built here,
they differ from the client's) is status ``error`` with the reason. Nothing
raises out of :func:`run_point`.
"""

from __future__ import annotations

import io
import os
import socket
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from ..job import run_job, summarise_job
from ..pool import thread_pool
from ..scenario import fmu_paths, parameter_validators
from ..stopping import StopRequest
from .plan import PointTask

__all__ = ["PointOutcome", "run_point", "RUN_FILES"]

#: The files of a point's run folder (``cosim run --rerun off`` writes the same).
RUN_FILES = ("config.toml", "results.csv", "summary.json")
#: Built FMU paths of this process, by key.
_PATHS: dict[str, Path] = {}


@dataclass
class PointOutcome:
    """What came back from one point.

    Attributes
    ----------
    index : int
    status : str
        The run's (``complete``, ``failed``) or ``error`` (the point could not run).
    summary : dict or None
        The run's ``summary.json`` contents.
    error : str or None
    wall_time : float
        Seconds the worker spent on the point (making the simulation included).
    worker : str
        ``host:pid`` of the process that ran it.
    reused, instantiated : int
        FMU instances this point took from the worker's pool after ``fmi2Reset``
        and made anew.
    files : dict or None
        The run folder's files by name, when it is kept.
    """

    index: int
    status: str
    summary: dict | None
    error: str | None
    wall_time: float
    worker: str
    reused: int = 0
    instantiated: int = 0
    files: dict[str, bytes] | None = None


def _worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def run_point(task: PointTask, keep_run: bool = False, reuse: bool = True) -> PointOutcome:
    """Run one point (in a worker).

    Parameters
    ----------
    task : PointTask
    keep_run : bool
        Return the run folder's files (``config.toml``, ``results.csv``,
        ``summary.json``).
    reuse : bool
        Take the FMU instances from this thread's pool and give them back
        (default); ``False`` instantiates and frees them as ``cosim run`` does.
    """
    from ..master import CoSimulation
    from ..schedules import schedule_named

    started = time.perf_counter()
    pool = thread_pool() if reuse else None
    before = (pool.reused, pool.instantiated) if pool is not None else (0, 0)

    def outcome(status, summary=None, error=None, files=None) -> PointOutcome:
        after = (pool.reused, pool.instantiated) if pool is not None else (0, 0)
        return PointOutcome(task.index, status, summary, error,
                            time.perf_counter() - started, _worker_name(),
                            after[0] - before[0], after[1] - before[1], files)

    try:
        keys = sorted(task.digests)
        paths = fmu_paths(keys, _PATHS, task.fmi)
        sim = CoSimulation(task.spec, paths, schedule_named(task.master),
                           validators=parameter_validators(keys))
        differ = [k for k in keys if sim.archives[k].digest != task.digests[k]]
        if differ:
            return outcome("error", error=(
                f"this worker's {', '.join(differ)} FMU differs from the client's (another "
                "flexlink version or source tree on the worker): install the client's"))
        quiet = io.StringIO()
        if keep_run:
            with tempfile.TemporaryDirectory(prefix="flexlink-point-") as tmp:
                job = run_job(sim, Path(tmp), "off", progress_stream=quiet,
                              stop=StopRequest(), pool=pool)
                files = {name: (Path(tmp) / name).read_bytes() for name in RUN_FILES}
        else:
            job, files = summarise_job(sim, stop=StopRequest(), pool=pool), None
    except Exception as exc:  # noqa: BLE001 - a point's failure is its row, never the sweep's end
        return outcome("error", error=f"{type(exc).__name__}: {exc}")
    error = job.summary["error"] or "; ".join(
        f"diagnostic {failure['error']}" for failure in job.summary["failed_instances"].values())
    return outcome(job.summary["status"], job.summary, error or None, files)
