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

The sweep never waits without end on its cluster (:mod:`.cluster`: reaching
``--scheduler`` takes at most ``connect_timeout``, 10 s, in all). While points run,
the scheduler is asked for its workers every second: a worker that leaves is said
(Dask runs its points again, on another worker or on the same one once its nanny
restarts it; a point that loses three workers is an ``error`` row), and once the
cluster has had no worker, or the scheduler has not answered, for
``cluster_timeout`` (60 s) the points left get ``error`` rows that say which
(within about a second more). A point that Dask cancels because the scheduler's
connection was lost is an ``error`` row at once, blaming the scheduler.

The sweep process stops a local cluster's workers itself on a signal, and their
logs leave out the heartbeat that every shutdown races (:mod:`.worker_logs`).
"""

from __future__ import annotations

import os
import platform
import signal
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from ..errors import ConfigError
from ..stopping import StopRequest, status_for
from .cluster import (
    CLUSTER_TIMEOUT,
    CONNECT_TIMEOUT,
    ClusterWatch,
    bounded_call,
    dask_client,
    default_workers,
)
from .output import FINISHED, PointRow, SweepFolder, finished_counts
from .plan import SweepPlan, plan_sweep
from .progress import SweepProgress
from .spec import SweepSpec
from .worker import run_point

__all__ = ["run_sweep", "SweepResult"]

#: How often the engine looks for finished points and signals [s].
_POLL = 0.05
#: The longest wait for the scheduler to cancel the points left after a stop [s].
_CANCEL_WAIT = 5.0
#: Seconds a finished point's result is waited for on a turn of the loop: it is on a
#: worker, which may have been lost since (Dask then runs the point again), and the
#: fetch needs the scheduler, which may be frozen (no Dask call returns then, even one
#: given a timeout): the fetch runs in a thread of its own, asked again next turn.
_FETCH_WAIT = 1.0
#: Dask's reason for the futures it cancels when the scheduler's connection is lost.
_SCHEDULER_LOST = "scheduler-connection-lost"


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


def run_sweep(spec: SweepSpec | SweepPlan, *, out: Path | None = None,
              workers: int | None = None, scheduler: str | None = None,
              resume: bool = False, keep_runs: bool = False, reuse: bool = True,
              progress: TextIO | None = None, stop: StopRequest | None = None,
              client=None, on_row: Callable[[PointRow], None] | None = None,
              run_name: Callable[[int, dict[str, Any]], str] | None = None,
              connect_timeout: float = CONNECT_TIMEOUT,
              cluster_timeout: float = CLUSTER_TIMEOUT,
              finish: Callable[[Path, SweepResult], None] | None = None) -> SweepResult:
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
    connect_timeout : float
        Seconds that reaching ``scheduler`` may take, all steps together
        (:data:`CONNECT_TIMEOUT`); a signal cuts it short.
    cluster_timeout : float
        Seconds without a worker on the cluster, or without an answer from its
        scheduler, after which the points left get ``error`` rows
        (:data:`CLUSTER_TIMEOUT`). A worker that leaves while others stay (or a local
        cluster's worker that its nanny restarts) only has its points run again, said
        on ``progress``; a lost scheduler's points are ``error`` rows at once.
    finish : callable, optional
        ``finish(folder, result)``, with ``out``: called once the rows are in (after a
        signal too, with the rows so far), before the folder is put in place; the files
        it writes into ``folder`` (the staging folder) are part of the sweep's folder,
        committed with it as a unit. If it raises, ``out`` keeps the previous sweep.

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
                             run_name=run_name, connect_timeout=connect_timeout,
                             cluster_timeout=cluster_timeout, finish=finish)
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
                session.run(client, todo, keep_runs, reuse, stop, cluster_timeout)
            else:
                cluster = session.run_on_cluster(workers, scheduler, todo, keep_runs, reuse,
                                                 stop, connect_timeout, cluster_timeout)
        session.meter.close()
        status = status_for(stop.signum) if stop else "complete"
        result = SweepResult(plan, session.ordered(), status,
                             Path(out) if out is not None else None,
                             session.totals(time.perf_counter() - started),
                             _environment(plan, cluster), stop.signum)
        if folder is not None:
            if finish is not None:
                finish(folder.staging, result)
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
        self.lost_workers = 0
        self._fetches: dict[Any, tuple[Any, dict[str, Any]]] = {}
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

    def run_on_cluster(self, workers, scheduler, todo, keep_runs, reuse, stop,
                       connect_timeout: float = CONNECT_TIMEOUT,
                       cluster_timeout: float = CLUSTER_TIMEOUT) -> str:
        """Run ``todo`` on a new local cluster or the one at ``scheduler``; its
        description."""
        mark = time.perf_counter()
        self.meter.show_phase(f"connecting to {scheduler}" if scheduler else
                              f"starting {workers or default_workers()} worker processes")
        with dask_client(workers, scheduler, connect_timeout, stop) as (client, cluster):
            self.timing["cluster_start_time"] = time.perf_counter() - mark
            if client is not None:
                self.run(client, todo, keep_runs, reuse, stop, cluster_timeout)
            mark = time.perf_counter()
        self.timing["cluster_close_time"] = time.perf_counter() - mark
        return cluster

    def run(self, client, todo, keep_runs, reuse, stop,
            cluster_timeout: float = CLUSTER_TIMEOUT) -> None:
        """Submit ``todo`` and add a row for each point as it finishes, until all have,
        ``stop`` notes a signal (the rest are cancelled) or the cluster is lost (the rest
        get ``error`` rows that say why)."""
        from distributed import as_completed

        started = time.perf_counter()
        tag = f"{os.getpid()}-{time.time_ns()}"
        address = client.scheduler.address
        watch = ClusterWatch(client, address, cluster_timeout, self.meter.say)
        futures = {client.submit(run_point, task, keep_runs, reuse, pure=False,
                                 key=f"flexlink-point-{tag}-{task.index}",
                                 priority=-task.index): task for task in todo}
        waiting = as_completed(futures)
        try:
            while not waiting.is_empty() and not stop:
                ready = waiting.has_ready()
                if ready:
                    rows = 0
                    for future in waiting.next_batch(block=False):
                        if self._finished(futures[future], future, address):
                            del futures[future]
                            rows += 1
                        else:  # its result is not here yet: wait for it again
                            waiting.add(future)
                    if rows:
                        watch.worked()
                lost = watch.check()
                if lost is not None:
                    self.meter.say(f"{lost}: the {len(futures)} points left get error rows")
                    for task in sorted(futures.values(), key=lambda t: t.index):
                        self._error(task, lost)
                    break
                if not ready:
                    time.sleep(_POLL)
                    self.meter.tick()
        finally:
            self.timing["run_time"] = time.perf_counter() - started
            if not stop:
                watch.last_look()
            self.lost_workers = watch.lost
            watch.close()
            if futures and client.status == "running":
                bounded_call(lambda: client.cancel(list(futures), force=True), _CANCEL_WAIT)

    def _error(self, task, reason: str) -> None:
        self.add(PointRow.from_summary(task.index, task.values, None, "error", reason,
                                       None, None))

    def _fetch(self, future) -> dict[str, Any] | None:
        """``{"outcome": ...}`` or ``{"error": exc}`` of a finished point, or ``None``
        while its fetch (one thread a point, kept across turns) has not returned within
        :data:`_FETCH_WAIT`."""
        import threading

        entry = self._fetches.get(future)
        if entry is None:
            box: dict[str, Any] = {}

            def fetch() -> None:
                try:
                    box["outcome"] = future.result()
                except BaseException as exc:  # noqa: BLE001 - handed to the loop
                    box["error"] = exc

            thread = threading.Thread(target=fetch, name="flexlink-fetch", daemon=True)
            thread.start()
            entry = self._fetches[future] = (thread, box)
        thread, box = entry
        thread.join(_FETCH_WAIT)
        if thread.is_alive():
            return None
        del self._fetches[future]
        return box

    def _finished(self, task, future, address: str) -> bool:
        """Add the row of a point Dask says is finished; ``False`` while its result has
        not arrived (see :data:`_FETCH_WAIT`)."""
        got = self._fetch(future)
        if got is None:
            return False
        try:
            if "error" in got:
                raise got["error"]
            outcome = got["outcome"]
        except Exception as exc:  # noqa: BLE001 - a lost worker or scheduler is the row
            if getattr(exc, "reason", None) == _SCHEDULER_LOST or (
                    type(exc).__name__ == "CommClosedError" and address in str(exc)):
                # (the second: the scheduler went while the result was being fetched)
                reason = f"the scheduler at {address} was lost before the point finished"
            elif type(exc).__name__ == "KilledWorker":
                reason = f"every worker that ran it was lost ({exc})"
            else:
                reason = f"the cluster could not run it ({type(exc).__name__}: {exc})"
            self._error(task, reason)
            return True
        self.instances["reused"] += outcome.reused
        self.instances["instantiated"] += outcome.instantiated
        self.add(PointRow.from_summary(task.index, task.values, outcome.summary,
                                       outcome.status, outcome.error, outcome.wall_time,
                                       outcome.worker), outcome.files)
        return True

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
            "lost_workers": self.lost_workers,
        }


