"""The co-simulation master: one execution loop for every schedule and observer.

:class:`CoSimulation` is the execution, in the manner of libcosim's execution +
algorithm + observers: it loads and checks the system, instantiates the FMUs,
initializes them (FMI 2.0: instantiate, setup experiment, enter initialization
mode, set parameters, exchange initial values, exit initialization mode), steps
them on the communication points of a :class:`~flexlink.orchestrator.timegrid.TimeGrid`
and stops at the stop time, at an FMU failure or when a signal asks it to.

A diagnostic never ends the run: an instance whose outputs feed no other instance
(:attr:`CoSimulation.diagnostics`, e.g. the observer beside a controller on true
states) that fails while the loop runs is recorded as failed
(:attr:`RunResult.failed_instances`), its columns are NaN from the failed point
on, it is neither read, set nor stepped again, and the loop goes on. A failure of
an instance that feeds another one, or any failure while instantiating and
initializing, ends the run as before. What
is exchanged at each point, and in which order, is the schedule's
(:mod:`~flexlink.orchestrator.schedules`: Gauss-Seidel by default, Jacobi, and
step-then-pass, which steps the participants itself between its exchanges);
what is done with the results is the observers' (:mod:`~flexlink.orchestrator.observers`:
a recorder, the results writer, the Rerun sink, the progress bar, the summary).

Everything that runs FMUs together goes through it: ``flexlink cosim run``, the
reference runs of ``flexlink export`` and of ``flexlink fmus check``, the
sweep. The hand-written in-process runner :mod:`~flexlink.orchestrator.reference`
stays outside it on purpose: it is the independent oracle the tests hold this
master against.
"""

from __future__ import annotations

import signal
import time as clock
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..fmus.table import table_type
from .archive import FmuArchive, open_fmu
from .errors import FmuCallError
from .fmi import open_instance
from .observers import Observer, Recorder
from .pool import InstancePool
from .schedules import FailedPort, GaussSeidel, Port, Schedule
from .sources import SignalTable
from .stopping import StopRequest, status_for
from .system import SystemSpec
from .timegrid import TimeGrid, communication_points, step_length
from .validation import ParameterValidator, check_system

__all__ = ["CoSimulation", "RunResult", "communication_points", "step_length"]

#: Rows handed to the observers at a time (and kept in memory by the execution).
BLOCK_POINTS = 500


@dataclass
class RunResult:
    """What a run produced, complete or up to the last good communication point.

    Attributes
    ----------
    columns : list of str
        ``instance.variable`` of every output, in column order (time excluded).
    time : numpy.ndarray
        Communication points reached.
    values : numpy.ndarray
        Shape ``(len(time), len(columns))`` when the run was recorded (the
        default), else ``None``.
    error : FmuCallError or None
        Why the run stopped early, if an FMU failed.
    failed_instances : dict of str to FmuCallError
        The diagnostic instances (outputs feeding no other instance) that failed
        while the run went on, by name, with their failure: their columns are NaN
        from the point of the failure on.
    stop_signal : int or None
        The signal that stopped the run, if one did.
    schedule : str
        The schedule's name.
    """

    columns: list[str]
    time: np.ndarray
    values: np.ndarray | None
    error: FmuCallError | None = None
    stop_signal: int | None = None
    startup_time: float = 0.0
    loop_time: float = 0.0
    schedule: str = GaussSeidel.name
    failed_instances: dict[str, FmuCallError] = field(default_factory=dict)

    @property
    def interrupted(self) -> bool:
        """Stopped by a signal (Ctrl-C, SIGTERM, SIGHUP)."""
        return self.stop_signal is not None

    @property
    def complete(self) -> bool:
        return self.error is None and self.stop_signal is None

    @property
    def status(self) -> str:
        """``complete``, ``failed``, ``interrupted`` (Ctrl-C) or ``terminated``."""
        if self.error is not None:
            return "failed"
        if self.stop_signal is not None:
            return status_for(self.stop_signal)
        return "complete"

    @property
    def final_time(self) -> float | None:
        return float(self.time[-1]) if len(self.time) else None

    def column(self, name: str) -> np.ndarray:
        """One signal by ``instance.variable``."""
        if self.values is None:
            raise ValueError("the run was not recorded (run(record=False))")
        return self.values[:, self.columns.index(name)]


class CoSimulation:
    """A system ready to run: FMUs opened, system checked, schedule's order derived.

    Parameters
    ----------
    spec : SystemSpec
        The system.
    fmus : mapping
        ``.fmu`` file (or opened :class:`~flexlink.orchestrator.archive.FmuArchive`)
        per FMU key used in ``spec``.
    schedule : Schedule, optional
        Default :class:`~flexlink.orchestrator.schedules.GaussSeidel`.
    sources : sequence of SignalTable, optional
        Signals from tables, connected by name like instances (``inputs.tau``).
    validators : mapping, optional
        Per FMU key, a check of parameter values beyond the model description
        (see :func:`~flexlink.orchestrator.validation.check_system`).

    Raises
    ------
    ConfigError
        Every problem of the system at once (see
        :func:`~flexlink.orchestrator.validation.check_system`), or an algebraic
        loop (Gauss-Seidel).
    """

    def __init__(self, spec: SystemSpec, fmus: Mapping[str, Path | str | FmuArchive],
                 schedule: Schedule | None = None,
                 sources: Sequence[SignalTable] = (),
                 validators: Mapping[str, ParameterValidator] | None = None) -> None:
        self.spec = spec
        self.schedule = schedule or GaussSeidel()
        self.archives: dict[str, FmuArchive] = {
            key: value if isinstance(value, FmuArchive) else open_fmu(value)
            for key, value in fmus.items()}
        self.descriptions = {key: a.description for key, a in self.archives.items()}
        self.sources = {s.name: s for s in sources}
        check_system(spec, self.descriptions, validators)
        self.order = self.schedule.order(spec, self.descriptions, list(self.sources))
        self.grid = TimeGrid(spec.step, spec.stop)
        self.outputs: dict[str, list[str]] = {}
        for name in self.order:
            if name in self.sources:
                self.outputs[name] = list(self.sources[name].signals)
            else:
                md = self.descriptions[spec.instances[name].fmu]
                self.outputs[name] = [v.name for v in md.modelVariables
                                      if v.causality == "output"
                                      and table_type(v.type) == "Real"]
        self.columns = [f"{n}.{v}" for n in self.order if n not in self.sources
                        for v in self.outputs[n]]
        fed = {c.source_instance for c in spec.connections}
        #: Instances whose outputs feed no other instance: a failure of one while the
        #: loop runs is recorded and the run goes on without it.
        self.diagnostics = frozenset(n for n in spec.instances if n not in fed)
        self.source_columns = [f"{n}.{v}" for n in self.order if n in self.sources
                               for v in self.outputs[n]]

    # ------------------------------------------------------------------ running
    def run(self, observers: Sequence[Observer] = (), *, record: bool = True,
            stop: StopRequest | None = None, block: int = BLOCK_POINTS,
            pool: InstancePool | None = None) -> RunResult:
        """Run the experiment.

        Parameters
        ----------
        observers : sequence of Observer
            Get the rows block by block (see :mod:`~flexlink.orchestrator.observers`).
        record : bool
            Keep every row in ``RunResult.values`` (default). A long run that only
            streams to observers passes ``False`` and holds one block in memory.
        stop : StopRequest, optional
            Checked between steps; a noted signal ends the run there. Without one,
            Ctrl-C (SIGINT) is caught for the duration of the run.
        block : int
            Points handed to the observers at a time (and held in memory).
        pool : InstancePool, optional
            Take the FMU instances from it (reset, when it holds them from an earlier
            run) and give them back at the end instead of freeing them; a run that
            an FMU failure ended frees them (see :mod:`~flexlink.orchestrator.pool`).

        Returns
        -------
        RunResult
            Complete, or up to the last good point with ``error`` or
            ``stop_signal`` set. FMU failures and signals do not raise.
        """
        if stop is None:
            request = StopRequest()
            with request.catching((signal.SIGINT,)):
                return self.run(observers, record=record, stop=request, block=block,
                                pool=pool)
        recorder = Recorder() if record else None
        watchers = [*observers, *([recorder] if recorder else [])]
        grid = self.grid
        width = len(self.source_columns) + len(self.columns)
        n_sources = len(self.source_columns)
        if block < 1:
            raise ValueError(f"block = {block!r}: must be at least 1 point")
        rows_buffer = np.full((min(block, len(grid)), width), np.nan)
        for watcher in watchers:
            watcher.start(self.columns, grid)
        result = RunResult(self.columns, grid.times(0, 0), None, schedule=self.schedule.name)
        participants: dict[str, object] = {}
        done = emitted = 0
        ended_cleanly = False

        def hand_over(upto: int) -> None:
            nonlocal emitted
            if upto > emitted:
                times = grid.times(emitted, upto)
                rows = rows_buffer[: upto - emitted, n_sources:]
                for watcher in watchers:
                    watcher.block(times, rows)
                emitted = upto

        started = clock.perf_counter()
        loop_start = None
        try:
            try:
                for name in self.order:
                    participants[name] = self._instantiate(name, pool)
                schedule = self.schedule
                schedule.bind(self._ports(participants))
                schedule.initial_exchange(rows_buffer[0], 0.0)
                for name in self.order:
                    if name not in self.sources:
                        participants[name].exit_initialization_mode()
                loop_start = clock.perf_counter()
                result.startup_time = loop_start - started
                steppers = [participants[name] for name in self.order]
                last = len(grid) - 1
                rows = len(rows_buffer)
                ports = list(schedule.ports)

                def drop(exc: FmuCallError) -> None:
                    """Go on without a failed diagnostic; re-raise any other failure."""
                    name = exc.instance
                    if name not in self.diagnostics or name in result.failed_instances:
                        raise exc
                    result.failed_instances[name] = exc
                    position = self.order.index(name)
                    ports[position] = FailedPort(ports[position])
                    schedule.bind(ports)
                    steppers.remove(participants[name])

                def step_all(t: float, h: float, first: int = 0) -> None:
                    for i in range(first, len(steppers)):
                        participant = steppers[i]
                        try:
                            participant.step(t, h)
                        except FmuCallError as exc:
                            drop(exc)
                            step_all(t, h, i)  # the failed one is gone: i is the next
                            return

                def step_interleaved(t: float, h: float) -> None:
                    first = 0
                    while True:
                        try:
                            schedule.step(t, h, first)
                            return
                        except FmuCallError as exc:
                            drop(exc)
                            first = self.order.index(exc.instance)  # now read as failed

                interleaved = schedule.interleaved
                for k in range(len(grid)):
                    t = grid.time(k)
                    try:
                        schedule.exchange(rows_buffer[k - emitted], t, k)
                    except FmuCallError as exc:
                        drop(exc)
                        # again without it: reading and setting the others is repeatable
                        while True:
                            try:
                                schedule.exchange(rows_buffer[k - emitted], t, k)
                                break
                            except FmuCallError as again:
                                drop(again)
                    done = k + 1
                    if done - emitted == rows:
                        hand_over(done)
                    if k == last:
                        break
                    if stop:
                        break
                    h = grid.step_from(k)
                    if interleaved:
                        step_interleaved(t, h)
                        continue
                    try:
                        for participant in steppers:
                            participant.step(t, h)
                    except FmuCallError as exc:
                        failed = steppers.index(participants[exc.instance]) \
                            if exc.instance in participants else -1
                        drop(exc)
                        step_all(t, h, failed)
            except FmuCallError as exc:
                result.error = exc
            except KeyboardInterrupt:  # a second Ctrl-C outside our handler
                stop.note(signal.SIGINT)
            if loop_start is not None:  # a failed run's loop counts up to its failure
                result.loop_time = clock.perf_counter() - loop_start
            if stop:
                result.stop_signal = stop.signum
            hand_over(done)
            ended_cleanly = result.error is None
        finally:
            for name, participant in participants.items():
                if pool is not None and name not in self.sources:
                    pool.release(participant, self.archives[self.spec.instances[name].fmu],
                                 reusable=ended_cleanly
                                 and name not in result.failed_instances)
                else:
                    participant.free()
        result.time = grid.times(0, done)
        if recorder is not None:
            recorder.finish(result)
            result.values = recorder.values
        for watcher in observers:
            watcher.finish(result)
        return result

    def _instantiate(self, name: str, pool: InstancePool | None):
        if name in self.sources:
            source = self.sources[name]
            source._row = 0
            return source
        spec = self.spec.instances[name]
        archive = self.archives[spec.fmu]
        instance = (open_instance(name, archive) if pool is None
                    else pool.acquire(name, archive))
        try:
            instance.setup(0.0, self.spec.stop)
            instance.enter_initialization_mode()
            instance.set_start_values(spec.parameters)
        except BaseException:
            instance.free()
            raise
        return instance

    def _ports(self, participants: Mapping[str, object]) -> list[Port]:
        position = {name: i for i, name in enumerate(self.order)}
        index = {c: i for i, c in enumerate(self.source_columns + self.columns)}
        ports, col = [], 0
        for name in self.order:
            outs = self.outputs[name]
            inputs = [(c.target_variable, index[c.source], position[c.source_instance])
                      for c in self.spec.connections if c.target_instance == name]
            ports.append(Port(participants[name], outs, slice(col, col + len(outs)), inputs,
                              position[name]))
            col += len(outs)
        return ports
