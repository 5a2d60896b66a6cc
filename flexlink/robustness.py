"""The robustness map: which points of the uncertainty envelope hold, per loop and design.

A sweep over the envelope (:data:`flexlink.designs.DEFAULT_ENVELOPE`: Young's modulus
and payload) for each loop (CSMC / FSMC, on true states / on the observer's estimates)
and each named design, one row per point, judged by :func:`verdict`:

``hold``
    the run completed, the hub angle settled in the 2 % band around theta_d, and the
    arm is quiet at rest: rms tip deflection at rest <= :data:`TIP_RMS_LIMIT` and rms
    torque at rest <= :data:`TORQUE_RMS_LIMIT` (the summary's ``rms_*_at_rest``,
    over the run after :data:`flexlink.orchestrator.metrics.REST_FROM`);
``vibrates``
    it settled but is not quiet at rest (or ended before the rest window);
``unsettled``
    it completed without staying in the band;
``failed``
    an FMU failed (the instance is named in the cell).

:func:`run_map` runs the sweep through the sweep machinery
(:func:`~flexlink.orchestrator.sweep.run_sweep`) and writes the map into the sweep's
folder before it is put in place: ``map.md`` (a table per design and loop),
``map.json`` (the counts), and one PNG heat map per metric
(:data:`METRICS`: settling time, peak torque, rms torque at rest), every loop a row
and every design a column, side by side. This is what ``flexlink robustness`` runs.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from .designs import DEFAULT_ENVELOPE, DESIGNS, ENVELOPE_PARAMETERS, Envelope

__all__ = ["TIP_RMS_LIMIT", "TORQUE_RMS_LIMIT", "LOOPS", "VERDICTS", "MARKS", "METRICS",
           "GRID_POINTS", "E_AXIS", "PAYLOAD_AXIS", "verdict", "failed_instance",
           "envelope_grid", "RobustnessMap", "Cell", "map_table", "heat_map", "write_map",
           "map_spec", "run_map", "map_files", "loop_label", "loop_name", "MapRun"]

#: The limits of "quiet at rest": rms tip deflection [m] and rms torque [N m] at rest.
TIP_RMS_LIMIT = 1e-4
TORQUE_RMS_LIMIT = 5.0
#: The four loops: (controller, states).
LOOPS: tuple[tuple[str, str], ...] = tuple((c, s) for c in ("csmc", "fsmc")
                                           for s in ("true", "observer"))
#: The verdicts of a point, and "not run" for a point without a row (a stopped sweep).
VERDICTS = ("hold", "vibrates", "unsettled", "failed", "not run")
#: The mark of a cell of each verdict (a point that holds shows its value alone).
MARKS = {"hold": "", "vibrates": "V", "unsettled": "-", "failed": "F", "not run": "n/r"}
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


def _number(value: Any) -> float | None:
    """A ``sweep.csv`` cell (text) or a row's value as a float; ``None`` when missing."""
    if value is None or value == "":
        return None
    number = float(value)
    return number if math.isfinite(number) else None


def verdict(row: Mapping[str, Any]) -> str:
    """``hold``, ``vibrates``, ``unsettled`` or ``failed`` for one sweep row.

    Parameters
    ----------
    row : mapping
        A row of ``sweep.csv`` (text cells, as :class:`csv.DictReader` reads them) or
        :meth:`~flexlink.orchestrator.sweep.PointRow.as_dict` (numbers, ``None``):
        ``status``, ``settling_time``, ``rms_tip_deflection_at_rest`` [m],
        ``rms_torque_at_rest`` [N m].

    Returns
    -------
    str
        ``failed`` unless the status is ``complete``; ``unsettled`` without a settling
        time; ``vibrates`` when a rest metric is above its limit (or missing: the run
        ended before the rest window); else ``hold``.
    """
    if row["status"] != "complete":
        return "failed"
    if _number(row["settling_time"]) is None:
        return "unsettled"
    tip = _number(row["rms_tip_deflection_at_rest"])
    torque = _number(row["rms_torque_at_rest"])
    if tip is None or torque is None or tip > TIP_RMS_LIMIT or torque > TORQUE_RMS_LIMIT:
        return "vibrates"
    return "hold"


def failed_instance(row: Mapping[str, Any]) -> str:
    """The instance a failed row's error names (``plant``, ``observer``...), else ``?``."""
    error = row.get("error") or ""
    return error.split(" failed at ", 1)[0] if " failed at " in error else "?"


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
            values = {m: _number(row.get(m)) for m in (*METRICS, "rms_tip_deflection_at_rest")}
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


def _factor(value: float, name: str) -> str:
    return f"{value / ENVELOPE_PARAMETERS[name]:.3g}x"


def _table_cell(cell: Cell) -> str:
    """``2.79 s / 23.4 / 0.22`` (settling, peak torque, rms torque at rest) with the
    cell's mark in front; a failed point shows only whose failure it was."""
    if cell.verdict in ("failed", "not run"):
        return cell.mark
    settling = cell.values.get("settling_time")
    parts = [f"{settling:.2f} s" if settling is not None else "-"]
    for metric in ("max_abs_torque", "rms_torque_at_rest"):
        value = cell.values.get(metric)
        parts.append("n/a" if value is None else f"{value:.3g}")
    text = " / ".join(parts)
    if cell.verdict == "vibrates":
        tip = cell.values.get("rms_tip_deflection_at_rest")
        text = f"V {text} ({'n/a' if tip is None else f'{tip * 1e3:.2g}'} mm)"
    return text


def map_table(robustness: RobustnessMap) -> str:
    """``map.md``'s tables: per design, the counts and a table per loop (payload down,
    Young's modulus across)."""
    lines = ["| design | " + " | ".join(loop_label(loop) for loop in robustness.loops)
             + " | all |", "|" + " --- |" * (len(robustness.loops) + 2)]
    for design in robustness.designs:
        c = robustness.counts(design)
        per_loop = " | ".join(f"{c['per_loop_hold'][loop_name(loop)]}" for loop in robustness.loops)
        lines.append(f"| {design} | {per_loop} | {c['hold']} of {c['points']} |")
    lines.append("")
    header = ("| payload \\ E | "
              + " | ".join(_factor(e, "youngs_modulus") for e in robustness.youngs_modulus)
              + " |")
    rule = "|" + " --- |" * (len(robustness.youngs_modulus) + 1)
    for design in robustness.designs:
        c = robustness.counts(design)
        lines += [f"## {design}: {c['hold']} of {c['points']} hold", "",
                  f"{c['vibrates']} settle but vibrate; {c['unsettled']} do not settle; "
                  f"{c['failed']} failed" + (f"; {c['not run']} not run" if c["not run"] else ""),
                  ""]
        per_loop = len(robustness.youngs_modulus) * len(robustness.payload_mass)
        for loop in robustness.loops:
            held = c["per_loop_hold"][loop_name(loop)]
            lines += [f"**{loop_label(loop)}**: {held} of {per_loop} hold", "", header, rule]
            for payload, row in zip(robustness.payload_mass,
                                    robustness.loop_cells(design, loop), strict=True):
                lines.append(f"| {_factor(payload, 'payload_mass')} | "
                             + " | ".join(_table_cell(cell) for cell in row) + " |")
            lines.append("")
    return "\n".join(lines)


def _norm(values: list[float], logarithmic: bool):
    from matplotlib.colors import LogNorm, Normalize

    finite = [v for v in values if v is not None and (v > 0 or not logarithmic)]
    if not finite:
        return (LogNorm if logarithmic else Normalize)(1.0, 10.0)
    low, high = min(finite), max(finite)
    if logarithmic:
        if high <= low * 1.01:
            low, high = low / 1.5, high * 1.5
        return LogNorm(low, high)
    if high - low < 1e-9:
        low, high = low - 0.5, high + 0.5
    return Normalize(low, high)


def _value_text(value: float, unit: str) -> str:
    return f"{value:.2f}" if unit == "s" else f"{value:.3g}"


def heat_map(robustness: RobustnessMap, metric: str):
    """The heat map of one metric: a row per loop, a column per design (side by side),
    each cell coloured by the metric and annotated with its value and mark.

    Returns
    -------
    matplotlib.figure.Figure
        Not attached to pyplot. Every cell's annotation is a text of its axes whose
        ``gid`` is ``cell:<payload index>:<E index>`` (what the tests read back).
    """
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    title, unit, scale, logarithmic = METRICS[metric]
    rows, cols = len(robustness.loops), len(robustness.designs)
    n_e, n_p = len(robustness.youngs_modulus), len(robustness.payload_mass)
    # A fixed layout [inches]: the constrained one took more than half the drawing time.
    ax_w, ax_h = 0.85 * n_e, 0.5 * n_p
    gap_w, gap_h = 0.75, 0.6  # tick labels and each panel's title
    left, right, top, bottom = 0.75, 1.25, 0.55, 0.55
    width = left + cols * ax_w + (cols - 1) * gap_w + right
    height = bottom + rows * ax_h + (rows - 1) * gap_h + top
    fig = Figure(figsize=(width, height))
    axes = np.asarray(fig.subplots(rows, cols, squeeze=False, gridspec_kw={
        "left": left / width, "right": 1 - right / width, "bottom": bottom / height,
        "top": 1 - top / height, "wspace": gap_w / ax_w, "hspace": gap_h / ax_h}))
    everything = [c.shown(metric) for c in robustness.cells.values()]
    norm = _norm([v * scale for v in everything if v is not None], logarithmic)
    cmap = _colour_map()
    image = None
    for i, loop in enumerate(robustness.loops):
        for j, design in enumerate(robustness.designs):
            ax = axes[i, j]
            grid = robustness.loop_cells(design, loop)
            data = np.ma.masked_invalid(np.array(
                [[np.nan if c.shown(metric) is None else c.shown(metric) * scale for c in row]
                 for row in grid], dtype=float))
            image = ax.imshow(data, cmap=cmap, norm=norm, origin="lower", aspect="auto")
            for p, row in enumerate(grid):
                for e, cell in enumerate(row):
                    value = cell.shown(metric)
                    if value is None:
                        hatch = "xx" if cell.verdict == "failed" else ""
                        ax.add_patch(Rectangle((e - 0.5, p - 0.5), 1, 1, facecolor="0.85",
                                               hatch=hatch, edgecolor="0.6", linewidth=0))
                        text, colour = cell.mark, "black"
                    else:
                        text = _value_text(value * scale, unit)
                        if cell.mark:
                            text += f"\n{cell.mark}"
                        colour = _ink(cmap(norm(value * scale)))
                    if cell.verdict != "hold":
                        ax.add_patch(Rectangle((e - 0.47, p - 0.47), 0.94, 0.94, fill=False,
                                               edgecolor="crimson", linewidth=1.2))
                    ax.text(e, p, text, ha="center", va="center", fontsize=7, color=colour,
                            gid=f"cell:{p}:{e}")
            held = sum(c.verdict == "hold" for row in grid for c in row)
            ax.set_title(f"{design}: {loop_label(loop)} ({held}/{n_e * n_p} hold)",
                         fontsize=8)
            ax.set_xticks(range(n_e), [_factor(v, "youngs_modulus")
                                       for v in robustness.youngs_modulus], fontsize=7)
            ax.set_yticks(range(n_p), [_factor(v, "payload_mass")
                                       for v in robustness.payload_mass], fontsize=7)
            if i == rows - 1:
                ax.set_xlabel("Young's modulus (x 71.70 GPa)", fontsize=7)
            if j == 0:
                ax.set_ylabel("payload (x 3.405 kg)", fontsize=7)
    if image is not None:
        bar_axes = fig.add_axes((1 - (right - 0.2) / width, bottom / height, 0.15 / width,
                                 1 - (top + bottom) / height))
        bar = fig.colorbar(image, cax=bar_axes)
        bar.set_label(f"{title} [{unit}]")
    fig.suptitle(f"{title}; marks: V settles but vibrates at rest, - does not settle, "
                 "F failed (instance), n/r not run; outlined: does not hold", fontsize=8)
    return fig


def _colour_map():
    from matplotlib import colormaps

    return colormaps["viridis"]


def _ink(rgba) -> str:
    """Black on a light cell, white on a dark one."""
    r, g, b = rgba[:3]
    return "black" if 0.299 * r + 0.587 * g + 0.114 * b > 0.5 else "white"


def map_files(metric: str) -> str:
    """The PNG of a metric's heat map (``map-settling_time.png``...)."""
    return f"map-{metric}.png"


def write_map(folder: Path, robustness: RobustnessMap,
              settings: Mapping[str, Any] | None = None) -> list[Path]:
    """Write ``map.md``, ``map.json`` and the heat maps (:func:`map_files`) into
    ``folder``.

    Parameters
    ----------
    folder : Path
    robustness : RobustnessMap
    settings : mapping, optional
        What ran (``master``, ``step``, ``stop``, ``plant_modes``, ``status``), for
        the header of ``map.md`` and ``map.json``.

    Returns
    -------
    list of Path
        The files written.
    """
    folder = Path(folder)
    settings = dict(settings or {})
    written = []
    for metric in METRICS:
        fig = heat_map(robustness, metric)
        path = folder / map_files(metric)
        fig.savefig(path, dpi=110, format="png", metadata={"Software": None})
        written.append(path)
    ran = ", ".join(f"{k} {v}" for k, v in settings.items() if v is not None)
    lines = [
        "# The robustness map", "",
        f"Written by `flexlink robustness` ({ran}). A point **holds** when its run "
        "completes, the hub angle settles in the 2 % band and the arm is quiet at rest "
        f"(rms tip deflection <= {TIP_RMS_LIMIT * 1e3:g} mm and rms torque <= "
        f"{TORQUE_RMS_LIMIT:g} N m at rest). Points that hold, per loop:", "",
        map_table(robustness), "",
        "Cells: 2 % settling time / peak |torque| [N m] / rms torque at rest [N m]; "
        "`V` settles but vibrates (its rms tip deflection at rest in brackets), `-` does "
        "not settle, `F instance` that FMU failed, `n/r` not run. Every point's metrics "
        "are in `sweep.csv`.", "",
        "## Heat maps", "",
    ]
    for metric, (title, unit, _, _) in METRICS.items():
        lines += [f"![{title} [{unit}]]({map_files(metric)})", ""]
    md = folder / "map.md"
    md.write_text("\n".join(lines))
    data = {
        "settings": settings,
        "limits": {"rms_tip_deflection_at_rest": TIP_RMS_LIMIT,
                   "rms_torque_at_rest": TORQUE_RMS_LIMIT},
        "grid": {"youngs_modulus": robustness.youngs_modulus,
                 "payload_mass": robustness.payload_mass},
        "loops": [loop_name(loop) for loop in robustness.loops],
        "designs": {d: robustness.counts(d) for d in robustness.designs},
        "figures": {metric: map_files(metric) for metric in METRICS},
    }
    js = folder / "map.json"
    js.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n")
    return [md, js, *written]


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
    from .orchestrator.scenario import ScenarioOptions
    from .orchestrator.sweep import Axis, SweepSpec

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
    from .orchestrator.sweep import plan_sweep, run_sweep
    from .orchestrator.system import DEFAULT_SCENARIO

    unknown = [d for d in designs if d not in DESIGNS]
    if unknown:
        from .orchestrator.errors import ConfigError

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
