"""Every point of a sweep made and checked before anything is submitted.

:func:`plan_sweep` turns a :class:`~flexlink.orchestrator.sweep.spec.SweepSpec`
into one :class:`PointTask` per point: the point's scenario options go through
the same steps as ``flexlink cosim run``'s
(:func:`~flexlink.orchestrator.scenario.simulation_for`: the system built, then
checked with every parameter against the FMUs' model descriptions), so a point
runs exactly the system ``cosim run`` would run with the same options. Every problem of every
point is collected; a problem shared by several points is reported once, with
the points it concerns.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..archive import open_fmu
from ..errors import ConfigError
from ..scenario import simulation_for
from ..system import SystemSpec
from .spec import SweepSpec

__all__ = ["PointTask", "SweepPlan", "plan_sweep", "describe_point"]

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
    """

    index: int
    values: dict[str, Any]
    spec: SystemSpec
    master: str
    digests: dict[str, str]
    points: int
    columns: int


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


def describe_point(values: dict[str, Any]) -> str:
    """``name=value, ...`` as ``--grid`` writes values."""
    return ", ".join(f"{k}={v if isinstance(v, str) else repr(v)}" for k, v in values.items())


def plan_sweep(spec: SweepSpec) -> SweepPlan:
    """Make and check every point of ``spec``.

    Raises
    ------
    ConfigError
        Every problem of the spec and of every point (a point's problems name
        the point).
    UnusableEnvironmentError
        If the FMUs cannot be built or opened.
    """
    started = time.perf_counter()
    problems = spec.problems()
    if problems:
        raise ConfigError(problems)
    base_problems = spec.base.problems()
    if base_problems:
        raise ConfigError(base_problems)
    by_problem: dict[str, list[int]] = {}
    warnings: list[str] = []
    paths: dict[str, Path] = {}
    tasks: list[PointTask] = []
    points = spec.points()

    def note(problem: str, index: int) -> None:
        by_problem.setdefault(problem, []).append(index)

    def warn(message: str) -> None:
        if message not in warnings:
            warnings.append(message)

    for index, values in enumerate(points):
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
                               len(sim.grid), len(sim.columns)))
    if by_problem:
        raise ConfigError([_where(problem, indices, points)
                           for problem, indices in by_problem.items()])
    return SweepPlan(spec, tasks, warnings, paths, time.perf_counter() - started)


def _where(problem: str, indices: list[int], points: list[dict[str, Any]]) -> str:
    if len(indices) == len(points) and len(points) > 1:
        return f"{problem} (every point)"
    shown_points = "; ".join(f"#{i} {describe_point(points[i])}" for i in indices[:_EXAMPLES])
    more = len(indices) - _EXAMPLES
    suffix = f"; and {more} more" if more > 0 else ""
    which = "point" if len(indices) == 1 else f"{len(indices)} points"
    return f"{problem} ({which}: {shown_points}{suffix})"
