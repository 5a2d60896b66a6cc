"""The map as data: the loops, the grid over the envelope, one :class:`Cell` per point.

:class:`RobustnessMap` gathers a sweep's rows (design, loop, Young's modulus and
payload) into cells judged by :func:`~flexlink.robustness.verdicts.verdict`, and
counts them per design and loop.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..designs import DEFAULT_ENVELOPE, ENVELOPE_PARAMETERS, Envelope
from .verdicts import MARKS, VERDICTS, failed_instance, metric_value, verdict

__all__ = ["LOOPS", "METRICS", "GRID_POINTS", "E_AXIS", "PAYLOAD_AXIS", "envelope_grid", "Cell",
           "RobustnessMap", "loop_name", "loop_label"]

#: The four loops: (controller, states).
LOOPS: tuple[tuple[str, str], ...] = tuple((c, s) for c in ("csmc", "fsmc")
                                           for s in ("true", "observer"))

#: The heat maps: summary metric -> (title, unit, scale factor, logarithmic colours).
METRICS: dict[str, tuple[str, str, float, bool]] = {
    "settling_time": ("2 % settling time", "s", 1.0, False),
    "max_abs_torque": ("peak |torque|", "N m", 1.0, True),
    "rms_torque_at_rest": ("rms torque at rest", "N m", 1.0, True),
}

#: Grid points across the envelope per parameter (the default map: 5 x 4).
GRID_POINTS = {"youngs_modulus": 5, "payload_mass": 4}

#: Parameters whose grid is spaced geometrically: the payload spans a factor of 8
#: (0.25, 0.5, 1, 2 x), Young's modulus is spaced evenly (0.8, 0.9, 1, 1.1, 1.2 x).
_GEOMETRIC = frozenset({"payload_mass"})

#: The sweep's axis names of the map's two parameters.
E_AXIS = "plant.youngs_modulus"
PAYLOAD_AXIS = "plant.payload_mass"


def envelope_grid(envelope: Envelope = DEFAULT_ENVELOPE,
                  points: Mapping[str, int] | None = None) -> dict[str, list[float]]:
    """The map's grid over ``envelope``: per plant parameter, its values [SI units].

    Each parameter gets ``points[name]`` values (default :data:`GRID_POINTS`) from its
    lower to its upper bound, both included, evenly spaced or (the payload)
    geometrically; one point is the nominal value. Values are rounded to 15
    significant digits, as a sweep's ranges are (``0.8 x 71.70e9`` is ``57.36e9``).
    """
    counts = {**GRID_POINTS, **(points or {})}
    grid = {}
    for name in envelope.factors:
        low, high = envelope.bounds(name)
        count = counts[name]
        if count == 1:
            values = [ENVELOPE_PARAMETERS[name]]
        elif name in _GEOMETRIC:
            values = np.geomspace(low, high, count)
        else:
            values = np.linspace(low, high, count)
        grid[name] = [float(f"{v:.15g}") for v in values]
    return grid


@dataclass(frozen=True)
class Cell:
    """One point of the map.

    Attributes
    ----------
    verdict : str
        One of :data:`VERDICTS`.
    values : dict
        ``{metric of METRICS or rms_tip_deflection_at_rest: value or None}`` (SI).
    failed : str or None
        The instance that failed (a ``failed`` cell).
    """

    verdict: str
    values: dict[str, float | None] = field(default_factory=dict)
    failed: str | None = None

    @property
    def mark(self) -> str:
        """What the cell shows beside its value: ``V``, ``-``, ``F plant``, ``n/r`` or
        nothing (a point that holds)."""
        if self.verdict == "failed":
            return f"F {self.failed}"
        return MARKS[self.verdict]

    def shown(self, metric: str) -> float | None:
        """The value a heat map colours (none for a failed point: its peaks are those of
        a run cut short)."""
        return None if self.verdict in ("failed", "not run") else self.values.get(metric)


_NOT_RUN = Cell("not run")


@dataclass
class RobustnessMap:
    """The rows of a map's sweep, arranged by design, loop, Young's modulus and payload.

    Attributes
    ----------
    designs : list of str
    loops : list of (str, str)
        ``(controller, states)``.
    youngs_modulus, payload_mass : list of float
        The grid's values [Pa], [kg], ascending.
    cells : dict
        ``{(design, controller, states, E, payload): Cell}``; a point without a row is
        missing (:meth:`cell` gives it as ``not run``).
    """

    designs: list[str]
    loops: list[tuple[str, str]]
    youngs_modulus: list[float]
    payload_mass: list[float]
    cells: dict[tuple[str, str, str, float, float], Cell]

    @classmethod
    def from_rows(cls, rows: Iterable[Mapping[str, Any]], design: str = "",
                  grid: Mapping[str, Sequence[float]] | None = None,
                  designs: Sequence[str] | None = None,
                  loops: Sequence[tuple[str, str]] | None = None) -> RobustnessMap:
        """The map of sweep rows (``sweep.csv`` rows or ``PointRow.as_dict()``).

        Parameters
        ----------
        rows : iterable of mapping
            With the columns ``controller``, ``states``, ``plant.youngs_modulus``,
            ``plant.payload_mass`` and (a sweep with a ``design`` axis) ``design``.
        design : str
            The design of rows without a ``design`` column.
        grid, designs, loops : optional
            The sweep's full grid (``{"youngs_modulus": [...], "payload_mass": [...]}``),
            designs and loops, so that points without a row are ``not run``; by default
            those the rows have.
        """
        cells = {}
        for row in rows:
            key = (row.get("design") or design, row["controller"], row["states"],
                   float(row[E_AXIS]), float(row[PAYLOAD_AXIS]))
            kind = verdict(row)
            values = {m: metric_value(row.get(m)) for m in (*METRICS, "rms_tip_deflection_at_rest")}
            cells[key] = Cell(kind, values, failed_instance(row) if kind == "failed" else None)
        grid = grid or {}
        e_values = grid.get("youngs_modulus") or sorted({k[3] for k in cells})
        payloads = grid.get("payload_mass") or sorted({k[4] for k in cells})
        found_designs = list(dict.fromkeys(k[0] for k in cells))
        found_loops = [loop for loop in LOOPS if any(k[1:3] == loop for k in cells)]
        found_loops += sorted({k[1:3] for k in cells} - set(found_loops))
        return cls(list(designs or found_designs), list(loops or found_loops),
                   sorted(map(float, e_values)), sorted(map(float, payloads)), cells)

    def cell(self, design: str, loop: tuple[str, str], e: float, payload: float) -> Cell:
        return self.cells.get((design, *loop, e, payload), _NOT_RUN)

    def loop_cells(self, design: str, loop: tuple[str, str]) -> list[list[Cell]]:
        """The cells of one design and loop: a row per payload, a column per E."""
        return [[self.cell(design, loop, e, p) for e in self.youngs_modulus]
                for p in self.payload_mass]

    def counts(self, design: str) -> dict[str, Any]:
        """Points per verdict of one design, and the points that hold per loop."""
        total: dict[str, Any] = {"points": 0, **dict.fromkeys(VERDICTS, 0)}
        per_loop = {}
        for loop in self.loops:
            cells = [c for row in self.loop_cells(design, loop) for c in row]
            for c in cells:
                total[c.verdict] += 1
            total["points"] += len(cells)
            per_loop[loop_name(loop)] = sum(c.verdict == "hold" for c in cells)
        total["per_loop_hold"] = per_loop
        return total


def loop_name(loop: tuple[str, str]) -> str:
    """``csmc/true``: a loop's key in ``map.json``."""
    return "/".join(loop)


def loop_label(loop: tuple[str, str]) -> str:
    """``CSMC on true states``."""
    return f"{loop[0].upper()} on {loop[1]} states"
