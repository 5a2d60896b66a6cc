"""The map's sweep (:func:`map_spec`) and :func:`run_map`, what ``flexlink robustness`` runs."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from ..designs import DEFAULT_ENVELOPE, DESIGNS
from .envelope_map import E_AXIS, LOOPS, PAYLOAD_AXIS, RobustnessMap, envelope_grid
from .report import write_map

__all__ = ["MapRun", "map_spec", "run_map"]


@dataclass
class MapRun:
    """What :func:`run_map` ran and wrote.

    Attributes
    ----------
    sweep : SweepResult
        The sweep (its rows, status, totals, the signal that stopped it).
    map : RobustnessMap
    out : Path
    """

    sweep: Any
    map: RobustnessMap
    out: Path


def map_spec(designs: Sequence[str] = ("paper", "robust"),
             loops: Sequence[tuple[str, str]] = LOOPS,
             points: Mapping[str, int] | None = None, *, master: str | None = None,
             step: float | None = None, stop: float | None = None,
             plant_modes: int | None = None):
    """The sweep of the map: axes ``design``, ``controller`` and ``states`` (the
    controllers and state sources of ``loops``, their product),
    ``plant.youngs_modulus``, ``plant.payload_mass`` (:func:`envelope_grid`) over the
    base scenario (default: the Gauss-Seidel master, 1 ms, 5 s, two-mode plant).

    Returns
    -------
    (SweepSpec, dict)
        The spec and the grid (:func:`envelope_grid`).
    """
    from ..orchestrator.scenario import ScenarioOptions
    from ..orchestrator.sweep import Axis, SweepSpec

    grid = envelope_grid(DEFAULT_ENVELOPE, points)
    controllers = list(dict.fromkeys(c for c, _ in loops))
    states = list(dict.fromkeys(s for _, s in loops))
    base = ScenarioOptions(step=step, stop=5.0 if stop is None else stop,
                           plant_modes=plant_modes,
                           **({"master": master} if master is not None else {}))
    axes = (Axis("design", tuple(designs)), Axis("controller", tuple(controllers)),
            Axis("states", tuple(states)), Axis(E_AXIS, tuple(grid["youngs_modulus"])),
            Axis(PAYLOAD_AXIS, tuple(grid["payload_mass"])))
    return SweepSpec(base, axes), grid


def run_map(out: Path, *, designs: Sequence[str] = ("paper", "robust"),
            loops: Sequence[tuple[str, str]] = LOOPS,
            points: Mapping[str, int] | None = None, master: str | None = None,
            step: float | None = None, stop: float | None = None,
            plant_modes: int | None = None, workers: int | None = None,
            scheduler: str | None = None, resume: bool = False, stop_request=None,
            progress: TextIO | None = None, plan=None,
            warn: Callable[[str], None] | None = None) -> MapRun:
    """Run the map's sweep (:func:`map_spec`) into ``out`` and write the map there.

    ``out`` is written as a unit, like ``flexlink sweep``'s folder: ``sweep.csv``,
    ``sweep.json``, ``map.md``, ``map.json`` and the heat maps; after a signal (noted
    in ``stop_request``) with the rows so far (the other points ``not run``).

    Parameters
    ----------
    plan : SweepPlan, optional
        The planned spec, when the caller planned it already.
    warn : callable, optional
        Called with each warning of the plan.

    Raises
    ------
    ConfigError
        A bad option, an ``out`` that is in use or holds files flexlink did not write.
    """
    from ..orchestrator.sweep import plan_sweep, run_sweep
    from ..orchestrator.system import DEFAULT_SCENARIO

    unknown = [d for d in designs if d not in DESIGNS]
    if unknown:
        from ..orchestrator.errors import ConfigError

        raise ConfigError(f"design {unknown[0]!r}: allowed: {', '.join(DESIGNS)}")
    spec, grid = map_spec(designs, loops, points, master=master, step=step, stop=stop,
                          plant_modes=plant_modes)
    if plan is None:
        plan = plan_sweep(spec, stop=stop_request)
    for warning in plan.warnings if warn is not None else ():
        warn(warning)
    made: dict[str, RobustnessMap] = {}

    def finish(folder: Path, result) -> None:
        made["map"] = robustness = RobustnessMap.from_rows(
            (row.as_dict() for row in result.rows), grid=grid, designs=designs,
            loops=loops)
        first = plan.tasks[0].spec if plan.tasks else None
        write_map(folder, robustness, {
            "master": spec.base.master, "step": first.step if first else step,
            "stop": first.stop if first else stop,
            "plant_modes": spec.base.plant_modes or DEFAULT_SCENARIO.plant_modes,
            "status": result.status})

    result = run_sweep(plan, out=Path(out), workers=workers, scheduler=scheduler,
                       resume=resume, stop=stop_request, progress=progress, finish=finish)
    return MapRun(result, made["map"], Path(out))
