"""Running a sweep's points on Dask and collecting one row per point.

:func:`run_sweep` checks the whole spec first
(:func:`~flexlink.orchestrator.sweep.plan.plan_sweep`), then submits one task
per point (:func:`~flexlink.orchestrator.sweep.worker.run_point`)
to a Dask cluster: by default a ``LocalCluster`` of worker *processes* on this
machine, one thread each (pythonfmu runs every FMU in its process's one
interpreter: threads would share its lock and add nothing), or an existing
cluster through its scheduler's address. Rows are written as points finish
(:class:`~flexlink.orchestrator.sweep.output.SweepFolder`); a point that fails is
a row with its status; a signal (Ctrl-C) cancels the points not yet finished and
the folder is written with the rows so far.

The local cluster's worker processes are started with SIGINT blocked, so the
Ctrl-C a terminal sends to its whole process group reaches only the sweep
process, which then stops the workers itself, and their logs leave out the
heartbeat that every shutdown races (:mod:`.worker_logs`).
"""

from __future__ import annotations

import logging
import os
import platform
import signal
import socket
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from ..errors import ConfigError
from ..stopping import StopRequest, status_for
from .output import FINISHED, PointRow, SweepFolder, finished_counts
from .plan import SweepPlan, plan_sweep
from .progress import SweepProgress
from .spec import SweepSpec
from .worker import run_point

__all__ = ["run_sweep", "SweepResult", "dask_client", "default_workers", "SchedulerError"]

#: How often the engine looks for finished points and signals [s].
_POLL = 0.05


class SchedulerError(ConfigError):
    """The cluster named by ``--scheduler`` cannot be reached."""


def default_workers() -> int:
    """The number of cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


@dataclass
class SweepResult:
    """What a sweep produced.

    Attributes
    ----------
    plan : SweepPlan
        The checked spec and its points.
    rows : list of PointRow
        One per point that has a row (ran now or carried over by resume), in
        point order.
    status : str
        ``complete`` (every point has a row), ``interrupted`` (Ctrl-C) or
        ``terminated`` (SIGTERM, SIGHUP).
    out : Path or None
        The sweep's folder, if it wrote one.
    totals : dict
        Counts and times (``sweep.json``'s ``totals``).
    environment : dict
        Versions, FMU digests, the cluster (``sweep.json``'s ``environment``).
    stop_signal : int or None
    """

    plan: SweepPlan
    rows: list[PointRow]
    status: str
    out: Path | None
    totals: dict[str, Any]
    environment: dict[str, Any] = field(default_factory=dict)
    stop_signal: int | None = None

    @property
    def spec(self) -> SweepSpec:
        return self.plan.spec

    def find(self, values: dict[str, Any]) -> PointRow | None:
        """The row whose point has these values (a subset of its axes)."""
        for row in self.rows:
            if all(row.values.get(k) == v for k, v in values.items()):
                return row
        return None


def _environment(plan: SweepPlan, cluster: str) -> dict[str, Any]:
    from importlib.metadata import PackageNotFoundError, version

    versions = {}
    for package in ("flexlink", "numpy", "scipy", "fmpy", "pythonfmu", "dask", "distributed"):
        try:
            versions[package] = version(package)
        except PackageNotFoundError:
            versions[package] = None
    return {"python": platform.python_version(), "platform": platform.platform(),
            "host": socket.gethostname(), "cores": default_workers(), "packages": versions,
            "fmus": plan.digests, "cluster": cluster}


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


@contextmanager
def dask_client(workers: int | None = None, scheduler: str | None = None,
                connect_timeout: float = 10.0) -> Iterator[tuple[Any, str]]:
    """A Dask client and a description of its cluster: a new ``LocalCluster`` of
    ``workers`` processes (one thread each), or the cluster at ``scheduler``.

    Raises
    ------
    SchedulerError
        If ``scheduler`` cannot be reached within ``connect_timeout`` seconds.
    """
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=connect_timeout)
        except (OSError, TimeoutError, ValueError) as exc:
            raise SchedulerError(f"--scheduler {scheduler!r}: cannot connect "
                                 f"({type(exc).__name__}: {exc})") from None
        try:
            yield client, f"scheduler {scheduler}"
        finally:
            client.close()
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


def run_sweep(spec: SweepSpec | SweepPlan, *, out: Path | None = None,
              workers: int | None = None, scheduler: str | None = None,
              resume: bool = False, keep_runs: bool = False, reuse: bool = True,
              progress: TextIO | None = None, stop: StopRequest | None = None,
              client=None, on_row: Callable[[PointRow], None] | None = None,
              run_name: Callable[[int, dict[str, Any]], str] | None = None) -> SweepResult:
    """Run every point of a sweep; one row per point.

    Parameters
    ----------
    spec : SweepSpec or SweepPlan
        The sweep (checked first with :func:`plan_sweep` when a spec).
    out : Path, optional
        The sweep's folder (``sweep.csv``, ``sweep.json``, ``runs/``), written as a
        unit; without it nothing is written and the rows are only returned.
    workers : int, optional
        Processes of the local cluster (default: the number of cores).
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://host:8786``) to submit to.
    resume : bool
        Skip the points that already have a row in ``out`` (same spec hash).
    keep_runs : bool
        Write each point's run folder (``config.toml``, ``results.csv``,
        ``summary.json``: what ``cosim run --rerun off`` writes) in
        ``out/runs/point-NNNN``; needs ``out``.
    reuse : bool
        Workers keep their FMU instances between points and reset them
        (``fmi2Reset``) instead of loading them again (default).
    progress : text stream, optional
        Where to draw the progress bar (only drawn on a terminal).
    stop : StopRequest, optional
        Checked while waiting; a noted signal ends the sweep with the rows so far.
        Without one, Ctrl-C is caught for the duration of the sweep.
    client : distributed.Client, optional
        Use this client (its cluster) instead of making one.
    on_row : callable, optional
        Called with each new row as it arrives.
    run_name : callable, optional
        ``run_name(index, values)``: the name of a kept run folder below
        ``out/runs/`` (default ``point-NNNN``); one per point, the same in every
        session.

    Returns
    -------
    SweepResult

    Raises
    ------
    ConfigError
        Any problem of the spec (before anything runs), ``keep_runs`` without
        ``out``, an ``out`` in use or holding another sweep (with ``resume``), an
        unreachable scheduler.
    """
    if stop is None:
        request = StopRequest()
        with request.catching((signal.SIGINT,)):
            return run_sweep(spec, out=out, workers=workers, scheduler=scheduler,
                             resume=resume, keep_runs=keep_runs, reuse=reuse,
                             progress=progress, stop=request, client=client, on_row=on_row,
                             run_name=run_name)
    started = time.perf_counter()
    plan = spec if isinstance(spec, SweepPlan) else plan_sweep(spec, stop=stop)
    if keep_runs and out is None:
        raise ConfigError("keep_runs needs an output folder (--out)")
    if resume and out is None:
        raise ConfigError("resume needs an output folder (--out)")
    folder = (SweepFolder(out, plan.spec.names, plan.spec.spec_hash, run_name)
              if out is not None else None)
    try:
        carried = folder.open(resume=resume) if folder is not None else {}
        session = _Session(plan, folder, carried, progress or sys.stderr, on_row)
        todo = [t for t in plan.tasks if t.index not in carried]
        cluster = "none (nothing to run)"
        if todo and not stop:
            if client is not None:
                cluster = f"given client ({client.scheduler.address})"
                session.run(client, todo, keep_runs, reuse, stop)
            else:
                cluster = session.run_on_cluster(workers, scheduler, todo, keep_runs, reuse,
                                                 stop)
        session.meter.close()
        status = status_for(stop.signum) if stop else "complete"
        result = SweepResult(plan, session.ordered(), status,
                             Path(out) if out is not None else None,
                             session.totals(time.perf_counter() - started),
                             _environment(plan, cluster), stop.signum)
        if folder is not None:
            folder.commit({
                "status": status, "signal": stop.name, "spec": plan.spec.to_dict(),
                "points": len(plan.tasks), "warnings": plan.warnings,
                "totals": result.totals, "environment": result.environment,
                "keep_runs": keep_runs,
                "columns": {"point": "index of the point in the spec",
                            "status": f"{', '.join(FINISHED)} or error (the point could not run)",
                            "wall_time": "seconds the worker spent on the point"},
            })
    except BaseException:
        if folder is not None:
            folder.abandon()
        raise
    finally:
        if folder is not None:
            folder.release()
    return result


class _Session:
    """The rows of one sweep as they arrive, and what it counts."""

    def __init__(self, plan: SweepPlan, folder: SweepFolder | None,
                 carried: dict[int, PointRow], stream: TextIO,
                 on_row: Callable[[PointRow], None] | None) -> None:
        self.plan = plan
        self.folder = folder
        self.rows = dict(carried)
        self.meter = SweepProgress(stream, total=len(plan.tasks), carried=len(carried))
        self.on_row = on_row
        self.instances = {"reused": 0, "instantiated": 0}
        self.workers: set[str] = set()
        self.timing = {"plan_time": plan.seconds, "cluster_start_time": 0.0,
                       "run_time": 0.0, "cluster_close_time": 0.0}

    def add(self, row: PointRow, files: dict[str, bytes] | None = None) -> None:
        self.rows[row.index] = row
        if self.folder is not None:
            self.folder.add(row, files)
        if row.worker:
            self.workers.add(row.worker)
        self.meter.update(row)
        if self.on_row is not None:
            self.on_row(row)

    def run_on_cluster(self, workers, scheduler, todo, keep_runs, reuse, stop) -> str:
        """Run ``todo`` on a new local cluster or the one at ``scheduler``; its
        description."""
        mark = time.perf_counter()
        self.meter.show_phase(f"connecting to {scheduler}" if scheduler else
                              f"starting {workers or default_workers()} worker processes")
        with dask_client(workers, scheduler) as (client, cluster):
            self.timing["cluster_start_time"] = time.perf_counter() - mark
            self.meter.show_phase("" if client.scheduler_info().get("workers") else
                                  "the scheduler has no workers yet: waiting for them")
            self.run(client, todo, keep_runs, reuse, stop)
            mark = time.perf_counter()
        self.timing["cluster_close_time"] = time.perf_counter() - mark
        return cluster

    def run(self, client, todo, keep_runs, reuse, stop) -> None:
        """Submit ``todo`` and add a row for each point as it finishes, until all have
        or ``stop`` notes a signal (the rest are cancelled)."""
        from distributed import as_completed

        started = time.perf_counter()
        tag = f"{os.getpid()}-{time.time_ns()}"
        futures = {client.submit(run_point, task, keep_runs, reuse, pure=False,
                                 key=f"flexlink-point-{tag}-{task.index}",
                                 priority=-task.index): task for task in todo}
        waiting = as_completed(futures)
        try:
            while not waiting.is_empty() and not stop:
                if not waiting.has_ready():
                    time.sleep(_POLL)
                    self.meter.tick()
                    continue
                for future in waiting.next_batch(block=False):
                    self._finished(futures.pop(future), future)
        finally:
            self.timing["run_time"] = time.perf_counter() - started
            if futures:
                client.cancel(list(futures), force=True)

    def _finished(self, task, future) -> None:
        try:
            outcome = future.result()
        except Exception as exc:  # noqa: BLE001 - a lost worker is the point's row
            self.add(PointRow.from_summary(
                task.index, task.values, None, "error",
                f"the worker running it was lost ({type(exc).__name__}: {exc})", None, None))
            return
        self.instances["reused"] += outcome.reused
        self.instances["instantiated"] += outcome.instantiated
        self.add(PointRow.from_summary(task.index, task.values, outcome.summary,
                                       outcome.status, outcome.error, outcome.wall_time,
                                       outcome.worker), outcome.files)

    def ordered(self) -> list[PointRow]:
        return [self.rows[i] for i in sorted(self.rows)]

    def totals(self, wall_time: float) -> dict[str, Any]:
        """``sweep.json``'s totals: rows by status, times, FMU instances, workers."""
        ordered = self.ordered()
        by_status = finished_counts(ordered)
        resumed = sum(1 for r in ordered if r.resumed)
        return {
            "points": len(self.plan.tasks), "rows": len(ordered),
            "run": len(ordered) - resumed, "resumed": resumed,
            "not_run": len(self.plan.tasks) - len(ordered),
            "complete": by_status.get("complete", 0), "failed": by_status.get("failed", 0),
            "error": by_status.get("error", 0), "wall_time": wall_time, **self.timing,
            "point_wall_time": sum(r.wall_time or 0.0 for r in ordered if not r.resumed),
            "fmu_instances": dict(self.instances), "workers": len(self.workers),
        }
