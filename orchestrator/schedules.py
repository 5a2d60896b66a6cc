"""Schedules: in which order a master reads outputs and sets inputs at a communication point.

The execution (:class:`~flexlink.orchestrator.master.CoSimulation`) instantiates,
initializes and steps the participants; a schedule decides the exchange. For
:class:`GaussSeidel` and :class:`Jacobi` every participant steps ``t_k -> t_k+1``
with its inputs held, after the exchange at ``t_k``. An *interleaved* schedule
(:attr:`Schedule.interleaved`, :class:`StepThenPass`) also steps the participants
itself, between exchanges (:meth:`Schedule.step`). The row of results at ``t_k``
holds the outputs the schedule read at ``t_k``.

:class:`GaussSeidel` (flexlink's own master)
    visits the participants in the order of their declared direct feedthrough:
    each gets the inputs whose sources were already read at ``t_k``, then its
    outputs are read; the inputs fed by later participants (no feedthrough, e.g.
    the torque into the plant) are set once every output at ``t_k`` is known. For
    the paper's loop: plant -> observer -> controller, the torque at ``t_k`` from
    the estimates at ``t_k``.
:class:`Jacobi` (libcosim, fmpy's ``simulate_ssp``, most other tools)
    reads every output after the step that reached ``t_k``, then sets every
    input from those values. An output with direct feedthrough read at ``t_k``
    therefore still reflects the inputs of ``t_k-1``: each feedthrough stage adds
    one step of delay.
:class:`StepThenPass` (CoFmuPy's Gauss-Seidel)
    steps the participants one after the other, in the order of the declared
    direct feedthrough, and passes each one's outputs at ``t_k+1`` on as soon as
    it has stepped. A participant therefore steps ``t_k -> t_k+1`` with the
    inputs from the participants before it already at ``t_k+1`` (one step
    early), and those from itself or the ones after it at ``t_k``. For the
    paper's loop: the observer steps with the measurement of ``t_k+1``, the
    controller with the estimates of ``t_k+1``, and the torque it then outputs
    at ``t_k+1`` from them is held by the plant over ``t_k+1 -> t_k+2``.

A new schedule subclasses :class:`Schedule` and implements :meth:`~Schedule.order`,
:meth:`~Schedule.initial_exchange` and :meth:`~Schedule.exchange` on the
:class:`Port` objects it is bound to.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from typing import ClassVar

import numpy as np
from fmpy.model_description import ModelDescription

from .errors import FmuCallError
from .system import SystemSpec
from .validation import evaluation_order

__all__ = ["Schedule", "GaussSeidel", "Jacobi", "StepThenPass", "Port", "FailedPort",
           "SCHEDULES", "schedule_named"]


class Port:
    """One participant as a schedule sees it: its outputs' place in the row, its inputs.

    Parameters
    ----------
    participant
        An :class:`~flexlink.orchestrator.fmi.FmuInstance` or a
        :class:`~flexlink.orchestrator.sources.SignalTable`.
    outputs : sequence of str
        The Real outputs read into the row, in column order.
    columns : slice
        Where they go in the row.
    inputs : sequence of (str, int, int)
        ``(input name, source column, position of the source in the order)``.
    position : int
        This participant's place in the schedule's order.
    """

    def __init__(self, participant, outputs: Sequence[str], columns: slice,
                 inputs: Sequence[tuple[str, int, int]], position: int) -> None:
        self.participant = participant
        self.failed = False
        self.name = participant.name
        self.outputs = list(outputs)
        self.columns = columns
        self.inputs = list(inputs)
        self.position = position
        self._read, self._view = participant.reader(self.outputs) if self.outputs \
            else (None, np.empty(0))
        self._zero = np.zeros(len(self.outputs))

    def read(self, row: np.ndarray, t: float) -> None:
        """Read the outputs at ``t`` into ``row``; a non-finite value is an error."""
        self.participant.time = t
        if self._read is None:
            return
        self._read()
        view = self._view
        if not math.isfinite(view.dot(self._zero)):  # NaN or inf anywhere, no allocation
            bad = [f"{self.name}.{n} = {v!r}" for n, v in zip(self.outputs, view.tolist(),
                                                             strict=True) if not math.isfinite(v)]
            raise FmuCallError(self.name, t, "fmi2GetReal", "a non-finite output",
                               ", ".join(bad))
        row[self.columns] = view

    def writer(self, entries: Sequence[tuple[str, int, int]]) -> Callable[[np.ndarray], None]:
        """A function that sets the inputs of ``entries`` from a row (no-op when empty)."""
        if not entries:
            return _nothing
        write, view = self.participant.writer([name for name, _, _ in entries])
        columns = [column for _, column, _ in entries]
        # The cheapest copy for the shape of the columns (one, two, a run, a few, any): a
        # per-step ``np.take`` through numpy's wrapper costs ten times a scalar copy.
        if len(columns) == 1:
            column = columns[0]

            def set_from(row: np.ndarray) -> None:
                view[0] = row[column]
                write()
        elif len(columns) == 2:  # a value and its time stamp
            first, second = columns

            def set_from(row: np.ndarray) -> None:
                view[0] = row[first]
                view[1] = row[second]
                write()
        elif columns == list(range(columns[0], columns[0] + len(columns))):
            run = slice(columns[0], columns[0] + len(columns))

            def set_from(row: np.ndarray) -> None:
                view[:] = row[run]
                write()
        elif len(columns) <= _SCALAR_COPIES:  # a few scattered (values and their stamps)
            pairs = list(enumerate(columns))

            def set_from(row: np.ndarray) -> None:
                for into, column in pairs:
                    view[into] = row[column]
                write()
        else:
            runs = _runs(columns)
            if len(runs) <= 3:  # a few runs (the states and their stamp): slices
                def set_from(row: np.ndarray) -> None:
                    for into, source in runs:
                        view[into] = row[source]
                    write()
            else:
                indices = np.array(columns, dtype=np.intp)

                def set_from(row: np.ndarray) -> None:
                    row.take(indices, out=view)
                    write()

        return set_from


#: Up to this many scattered columns a writer copies them one by one: for five (an
#: observer's measurement, torque and their stamps) half the cost of ``ndarray.take``.
_SCALAR_COPIES = 8


def _nothing(_row: np.ndarray) -> None:
    return None


def _runs(columns: Sequence[int]) -> list[tuple[slice, slice]]:
    """``columns`` as runs of consecutive columns: (slice of the view, slice of the row)."""
    runs: list[tuple[slice, slice]] = []
    first = 0
    for i in range(1, len(columns) + 1):
        if i == len(columns) or columns[i] != columns[i - 1] + 1:
            runs.append((slice(first, i), slice(columns[first], columns[i - 1] + 1)))
            first = i
    return runs


class FailedPort(Port):
    """A failed participant's place: its outputs read as NaN, its inputs are not set.

    The master puts one in place of the port of a diagnostic instance that failed
    (see :mod:`~flexlink.orchestrator.master`) and binds the schedule again.
    """

    #: A failed participant is not stepped again (see :meth:`Schedule.step`).
    failed = True

    def __init__(self, port: Port) -> None:
        self.participant = port.participant
        self.name = port.name
        self.outputs = port.outputs
        self.columns = port.columns
        self.inputs = port.inputs
        self.position = port.position

    def read(self, row: np.ndarray, t: float) -> None:
        row[self.columns] = np.nan

    def writer(self, entries: Sequence[tuple[str, int, int]]) -> Callable[[np.ndarray], None]:
        return _nothing


class Schedule(ABC):
    """How the participants exchange values at a communication point."""

    #: The name users give (``--master NAME``).
    name: ClassVar[str]
    #: Whether the schedule steps the participants itself (:meth:`step`); otherwise
    #: the execution steps every participant after each :meth:`exchange`.
    interleaved: ClassVar[bool] = False

    @abstractmethod
    def order(self, spec: SystemSpec, descriptions: Mapping[str, ModelDescription],
              sources: Sequence[str] = ()) -> list[str]:
        """The participants in the order the schedule visits them (``sources`` first)."""

    def bind(self, ports: Sequence[Port]) -> None:
        """Prepare the exchange for these ports (in :meth:`order`)."""
        self.ports = list(ports)

    @abstractmethod
    def initial_exchange(self, row: np.ndarray, t: float) -> None:
        """In initialization mode: make the inputs consistent with the start values."""

    @abstractmethod
    def exchange(self, row: np.ndarray, t: float, k: int) -> None:
        """At ``t_k``: read the outputs into ``row``, set every input for the next step."""

    def step(self, t: float, h: float, first: int = 0) -> None:
        """An interleaved schedule's step ``t -> t + h`` of the ports from ``first`` on
        (after a failed one the execution resumes with the next)."""
        raise NotImplementedError(f"the {self.name} schedule is not interleaved")


class GaussSeidel(Schedule):
    """Outputs in the order of the declared direct feedthrough, no delay along it."""

    name = "gauss-seidel"

    def order(self, spec, descriptions, sources=()):
        return [*sources, *evaluation_order(spec, descriptions, ignore=sources)]

    def bind(self, ports):
        super().bind(ports)
        self._plan = [(port, port.writer([e for e in port.inputs if e[2] < port.position]))
                      for port in self.ports]
        self._late = [port.writer([e for e in port.inputs if e[2] >= port.position])
                      for port in self.ports]

    def initial_exchange(self, row, t):
        self.exchange(row, t, 0)

    def exchange(self, row, t, k):
        for port, early in self._plan:
            early(row)
            port.read(row, t)
        for late in self._late:
            late(row)


class Jacobi(Schedule):
    """Every participant reads, then every input is set: one step of delay per connection.

    Parameters
    ----------
    zero_start : bool
        Give every input 0.0 for the first step instead of the initial values, as
        fmpy's ``simulate_ssp`` does (its connectors start at 0.0). By default, as
        libcosim does, as many exchange iterations as there are participants make
        the initial values consistent.
    """

    name = "jacobi"

    def __init__(self, zero_start: bool = False) -> None:
        self.zero_start = zero_start

    def order(self, spec, descriptions, sources=()):
        return [*sources, *spec.instances]

    def bind(self, ports):
        super().bind(ports)
        self._writers = [port.writer(port.inputs) for port in self.ports]

    def _read_all(self, row, t):
        for port in self.ports:
            port.read(row, t)

    def _write_all(self, row):
        for write in self._writers:
            write(row)

    def initial_exchange(self, row, t):
        self._read_all(row, t)
        for _ in self.ports:  # libcosim's initial value iterations
            self._write_all(row)
            self._read_all(row, t)

    def exchange(self, row, t, k):
        self._read_all(row, t)
        self._write_all(np.zeros_like(row) if self.zero_start and k == 0 else row)


class StepThenPass(Schedule):
    """Each participant steps, then its outputs are passed on, before the next steps.

    The order is :class:`GaussSeidel`'s (the declared direct feedthrough), so the
    connections along it are one step early and those against it (the torque
    back to the plant) hold the value of ``t_k``: no connection is late. At the
    start the exchange is :class:`GaussSeidel`'s; from then on the inputs are set
    while stepping, and :meth:`exchange` only hands over the row read then.

    Parameters
    ----------
    order : sequence of str, optional
        Step the instances in this order instead (CoFmuPy steps the FMUs of a loop
        in the order of a Python set: any order may meet a user).
    """

    name = "step-then-pass"
    interleaved = True
    #: The row being read while stepping (the next point's).
    _next: np.ndarray | None = None

    def __init__(self, order: Sequence[str] | None = None) -> None:
        self._order = list(order) if order is not None else None

    def order(self, spec, descriptions, sources=()):
        if self._order is not None:
            if sorted(self._order) != sorted(spec.instances):
                raise ValueError(f"step-then-pass order = {self._order!r}: must name each "
                                 f"instance once ({', '.join(spec.instances)})")
            return [*sources, *self._order]
        return [*sources, *evaluation_order(spec, descriptions, ignore=sources)]

    def bind(self, ports):
        super().bind(ports)
        self._gauss_seidel = GaussSeidel()
        self._gauss_seidel.bind(self.ports)
        # what each port passes on once stepped: its consumers' inputs it feeds
        self._passes = [[target.writer([e for e in target.inputs if e[2] == port.position])
                         for target in self.ports
                         if any(e[2] == port.position for e in target.inputs)]
                        for port in self.ports]

    def initial_exchange(self, row, t):
        self._gauss_seidel.initial_exchange(row, t)

    def exchange(self, row, t, k):
        if k == 0 or self._next is None:
            self._gauss_seidel.exchange(row, t, k)
            self._next = row.copy()  # the columns no participant reads (none) stay as here
        else:
            row[:] = self._next

    def step(self, t, h, first=0):
        row, end = self._next, t + h
        for port, passes in zip(self.ports[first:], self._passes[first:], strict=True):
            if not port.failed:
                port.participant.step(t, h)
            port.read(row, end)
            for write in passes:
                write(row)


#: The schedules by user-facing name.
SCHEDULES: dict[str, type[Schedule]] = {s.name: s for s in (GaussSeidel, Jacobi, StepThenPass)}


def schedule_named(name: str) -> Schedule:
    """A new schedule by its name (``gauss-seidel``, ``jacobi`` or ``step-then-pass``)."""
    try:
        return SCHEDULES[name]()
    except KeyError:
        raise ValueError(f"master = {name!r}: allowed: {', '.join(SCHEDULES)}") from None
