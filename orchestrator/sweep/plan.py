"""Every point of a sweep made and checked before anything is submitted.

:func:`plan_sweep` turns a :class:`~flexlink.orchestrator.sweep.spec.SweepSpec`
into one :class:`PointTask` per point: the point's scenario options go through
the same steps as ``flexlink cosim run``'s
(:func:`~flexlink.orchestrator.scenario.simulation_for`: the system built, then
checked with every parameter against the FMUs' model descriptions), so a point
runs exactly the system ``cosim run`` would run with the same options. Every problem of every
point is collected; a problem shared by several points is reported once, with
the points it concerns.

A sweep of more than :data:`~flexlink.orchestrator.sweep.spec.MAX_POINTS` points
(or the caller's ``max_points``) is refused before its first point is drawn, and
a signal noted while the points are checked ends the planning at the next point
(:class:`SweepStopped`): nothing has been written or started by then.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..archive import open_fmu
from ..errors import ConfigError
from ..scenario import simulation_for
from ..stopping import StopRequest
from ..system import SystemSpec
from .spec import MAX_POINTS, SweepSpec

__all__ = ["PointTask", "SweepPlan", "SweepStopped", "plan_sweep", "describe_point"]

#: Points named in a problem shared by many (the rest are counted).
_EXAMPLES = 3


@dataclass(frozen=True)
class PointTask:
    """What a worker needs to run one point (plain, picklable data).

    Attributes
    ----------
    index : int
        The point's place in the sweep (its ``point`` column).
    values : dict
        ``{axis name: value}``.
    spec : SystemSpec
        The point's system, every parameter bound.
    master : str
        The schedule's name.
    digests : dict
        SHA-256 of each FMU the client checked the system against, by FMU key
        (a worker refuses to run other FMUs).
    points, columns : int
        Communication points and result columns (sizes of a kept run).
    fmi : int
        The FMI standard of flexlink's FMUs (2 or 3): the worker builds or finds those.
    """

    index: int
    values: dict[str, Any]
    spec: SystemSpec
    master: str
    digests: dict[str, str]
    points: int
    columns: int
    fmi: int = 2


@dataclass
class SweepPlan:
    """A checked sweep: its spec, one task per point, and what to warn about."""

    spec: SweepSpec
    tasks: list[PointTask]
    warnings: list[str] = field(default_factory=list)
    fmus: dict[str, Path] = field(default_factory=dict)
    #: Seconds it took to make and check every point (FMU builds included).
    seconds: float = 0.0

    @property
    def digests(self) -> dict[str, str]:
        return {key: open_fmu(path).digest for key, path in sorted(self.fmus.items())}


class SweepStopped(Exception):  # noqa: N818 - a stop, not an error
    """A signal ended the planning before every point was checked.

    Attributes
    ----------
    signum : int
        The signal.
    checked : int
        The points checked before it.
    """

    def __init__(self, signum: int, checked: int) -> None:
        super().__init__(f"signal {signum} after {checked} points were checked")
        self.signum = signum
        self.checked = checked


def describe_point(values: dict[str, Any]) -> str:
    """``name=value, ...`` as ``--grid`` writes values."""
    return ", ".join(f"{k}={v if isinstance(v, str) else repr(v)}" for k, v in values.items())


def plan_sweep(spec: SweepSpec, stop: StopRequest | None = None,
               max_points: int = MAX_POINTS) -> SweepPlan:
    """Make and check every point of ``spec``.

    Parameters
    ----------
    spec : SweepSpec
    stop : StopRequest, optional
        Checked before each point: a noted signal raises :class:`SweepStopped`.
    max_points : int
        More points than this is a problem (found before any point is made).

    Raises
    ------
    ConfigError
        Every problem of the spec and of every point (a point's problems name
        the point).
    SweepStopped
        If ``stop`` notes a signal before every point is checked.
    UnusableEnvironmentError
        If the FMUs cannot be built or opened.
    """
    started = time.perf_counter()
    problems = spec.problems(max_points=max_points)
    if problems:
        raise ConfigError(problems)
    base_problems = spec.base.problems()
    if base_problems:
        raise ConfigError(base_problems)
    by_problem: dict[str, _Concerned] = {}
    warnings: list[str] = []
    paths: dict[str, Path] = {}
    tasks: list[PointTask] = []
    count = spec.count()

    def note(problem: str, index: int) -> None:
        by_problem.setdefault(problem, _Concerned()).add(index, values)

    def warn(message: str) -> None:
        if message not in warnings:
            warnings.append(message)

    for index, values in enumerate(spec.iter_points()):
        if stop:
            raise SweepStopped(stop.signum, index)
        options = spec.options_for(values)
        found = options.problems()
        if found:
            for problem in found:
                note(problem, index)
            continue
        try:
            sim = simulation_for(options, warn=warn, paths=paths)
        except ConfigError as exc:
            for problem in exc.problems:
                note(problem, index)
            continue
        system = sim.spec
        keys = sorted({i.fmu for i in system.instances.values()})
        tasks.append(PointTask(index, dict(values), system, options.master,
                               {k: sim.archives[k].digest for k in keys},
                               len(sim.grid), len(sim.columns), options.fmi))
    if by_problem:
        raise ConfigError([concerned.where(problem, count)
                           for problem, concerned in by_problem.items()])
    return SweepPlan(spec, tasks, warnings, paths, time.perf_counter() - started)


@dataclass
class _Concerned:
    """The points a problem concerns: how many, and the first few (named in it)."""

    count: int = 0
    examples: list[tuple[int, dict[str, Any]]] = field(default_factory=list)
    last: int = -1

    def add(self, index: int, values: dict[str, Any]) -> None:
        if index != self.last:
            self.last = index
            self.count += 1
            if len(self.examples) < _EXAMPLES:
                self.examples.append((index, values))

    def where(self, problem: str, points: int) -> str:
        if self.count == points and points > 1:
            return f"{problem} (every point)"
        shown_points = "; ".join(f"#{i} {describe_point(v)}" for i, v in self.examples)
        more = self.count - len(self.examples)
        suffix = f"; and {more} more" if more > 0 else ""
        which = "point" if self.count == 1 else f"{self.count} points"
        return f"{problem} ({which}: {shown_points}{suffix})"
