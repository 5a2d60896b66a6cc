"""What a sweep runs: a base scenario, the axes that vary, and how points are drawn.

An axis is a name and its values. The name is ``INSTANCE.PARAMETER`` (any
parameter of an instance) or a scenario option: ``step``, ``stop``, ``master``,
``controller``, ``states``, ``plant_modes``, ``sensor``. Values are a list (``1.7,3.4,6.8``;
each read as TOML like ``--param``: ``2`` an integer, ``2.0`` a float, a bare
word a string) or a range ``start:stop:count`` (``count`` evenly spaced values
from ``start`` to ``stop``, both included, rounded to 15 significant digits so
that ``0.001:0.005:5`` gives the values a user would type; integers when
``start`` and ``stop`` are integers and every value is whole).

Several axes form their product (the last one varies fastest). With ``samples``,
the sweep instead draws that many random points: each range axis uniformly
between its ends (integers for an integer range), each list axis among its
values, from ``numpy.random.default_rng(seed)``, so the same seed gives the same
points.

The same spec can come from a TOML file: a ``[sweep]`` table with the base
scenario (``controller``, ``states``, ``plant_modes``, ``sensor``, ``step``, ``stop``,
``theta_d``, ``master``, ``params``), ``samples``, ``seed`` and a ``[sweep.grid]``
table of axes (a list of values, a ``"start:stop:count"`` string or a table
``{start, stop, count}``); see :func:`sweep_from_table`. A file that also holds a
system (``[experiment]``, ``[instances]``, ``[[connections]]``) sweeps that
system instead of a preset.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import re
import tomllib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ...designs import DESIGNS
from ..errors import ConfigError, shown
from ..scenario import ScenarioOptions
from ..schedules import SCHEDULES
from ..system import CONTROLLERS, PLANT_MODES, SENSORS, STATE_SOURCES

__all__ = ["Axis", "SweepSpec", "parse_axis", "axis_from_value", "sweep_from_table",
           "SCENARIO_AXES", "SWEEP_KEYS", "MAX_POINTS", "points_bound_problem"]

#: The most points a sweep makes unless ``max_points`` (``--max-points``) allows more:
#: every point is made and checked in this process before anything runs (about 0.5 ms
#: and some kilobytes each), so a count is refused before any point is drawn.
MAX_POINTS = 100_000

#: The scenario options an axis may vary, with the values each allows (``None``:
#: a positive number, checked with the experiment).
SCENARIO_AXES: dict[str, tuple | None] = {
    "step": None,
    "stop": None,
    "master": tuple(SCHEDULES),
    "controller": CONTROLLERS,
    "states": STATE_SOURCES,
    "plant_modes": PLANT_MODES,
    "sensor": SENSORS,
    "design": tuple(DESIGNS),
}
#: The names that only mean something for a preset (a ``--config`` system is wired
#: and parametrised by its file).
_PRESET_ONLY = ("controller", "states", "plant_modes", "sensor")
_PARAMETER_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\.[A-Za-z_][A-Za-z0-9_]*\Z")
#: Keys of a ``[sweep]`` table.
SWEEP_KEYS = ("controller", "states", "plant_modes", "sensor", "step", "stop", "theta_d",
              "master", "design", "params", "samples", "seed", "grid")
_ALLOWED_NAMES = ("INSTANCE.PARAMETER, " + ", ".join(SCENARIO_AXES))


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _is_finite(value: Any) -> bool:
    try:
        return _is_number(value) and math.isfinite(value)
    except OverflowError:  # an integer beyond a float
        return False


@dataclass(frozen=True)
class Axis:
    """One varied name and its values.

    Attributes
    ----------
    name : str
        ``INSTANCE.PARAMETER`` or a key of :data:`SCENARIO_AXES`.
    values : tuple
        The grid's values, in order.
    span : tuple of (number, number), or None
        For a range: its ends (where ``samples`` draws from).
    """

    name: str
    values: tuple
    span: tuple[float, float] | None = None

    @property
    def integer(self) -> bool:
        """A range of integers (sampled as integers)."""
        return self.span is not None and all(isinstance(v, int) for v in self.span)

    def to_dict(self) -> dict[str, Any]:
        data: dict[str, Any] = {"name": self.name, "values": list(self.values)}
        if self.span is not None:
            data["range"] = list(self.span)
        return data


def _read_value(raw: str) -> Any:
    """One list value, read as TOML (a bare word that is not TOML is a string)."""
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw
    except (ValueError, RecursionError):  # a huge integer, a deep array
        raise ConfigError(f"<{len(raw)} characters>: cannot be read") from None


def points_bound_problem(what: str, count: int, max_points: int) -> str | None:
    """The problem of ``count`` points above ``max_points`` (``None`` if within)."""
    if count <= max_points:
        return None
    return (f"{what} {count:,} points, above the bound of {max_points:,} (--max-points "
            f"{count} raises it; every point is made and checked before anything runs)")


def _range(where: str, start: Any, stop: Any, count: Any,
           max_points: int = MAX_POINTS) -> tuple[list, tuple]:
    """The values and ends of ``start:stop:count`` (a count above ``max_points`` is
    refused before any value is made).

    Raises
    ------
    ConfigError
        Every problem of the range.
    """
    problems = []
    for label, value in (("start", start), ("stop", stop)):
        if not _is_finite(value):
            problems.append(f"{where}: the range's {label} {shown(value)} must be a finite "
                            "number")
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        problems.append(f"{where}: the range's count {shown(count)} must be a whole "
                        "number >= 1 (an empty range runs nothing)")
    elif count == 1 and not problems and start != stop:
        problems.append(f"{where}: a range of count 1 holds one value: write start = stop, "
                        "or a count >= 2")
    else:
        bound = points_bound_problem(f"{where}: the range makes", count, max_points)
        if bound:
            problems.append(bound)
    if problems:
        raise ConfigError(problems)
    values = [float(f"{v:.15g}") for v in np.linspace(float(start), float(stop), count)]
    if isinstance(start, int) and isinstance(stop, int) and all(v.is_integer() for v in values):
        values = [int(v) for v in values]
    return values, (start, stop)


def _check_axis(where: str, name: str, values: Sequence[Any]) -> list[str]:
    problems = []
    if name not in SCENARIO_AXES and not _PARAMETER_NAME.match(name):
        problems.append(f"{where}: unknown name {name!r}; allowed: {_ALLOWED_NAMES}")
        return problems
    if not values:
        problems.append(f"{where}: no values (an empty axis runs nothing)")
    allowed = SCENARIO_AXES.get(name)
    if allowed is not None:
        bad = [v for v in values if v not in allowed or isinstance(v, bool)]
        if bad:
            problems.append(f"{where}: {', '.join(shown(v) for v in bad)} not allowed; "
                            f"allowed: {', '.join(map(str, allowed))}")
    elif name in SCENARIO_AXES:  # step, stop: numbers (their bounds are the experiment's)
        bad = [v for v in values if not _is_number(v)]
        if bad:
            problems.append(f"{where}: {', '.join(shown(v) for v in bad)}: must be numbers [s]")
    if len(set(map(repr, values))) < len(values):
        problems.append(f"{where}: a value is given twice")
    return problems


def parse_axis(text: str, max_points: int = MAX_POINTS) -> Axis:
    """``NAME=V1,V2,...`` or ``NAME=start:stop:count`` (the ``--grid`` option).

    Raises
    ------
    ConfigError
        Every problem of the axis: no ``=``, an unknown name, no values, a
        malformed or empty range, a range of more than ``max_points`` values, a
        value a scenario option does not allow.
    """
    where = f"--grid {text!r}" if len(text) <= 60 else f"--grid {text[:57]!r}..."
    name, sep, raw = text.partition("=")
    name = name.strip()
    if not sep or not name:
        raise ConfigError(f"{where}: expected NAME=V1,V2,... or NAME=START:STOP:COUNT")
    raw = raw.strip()
    if raw.count(":") == 2 and "," not in raw:
        parts = [p.strip() for p in raw.split(":")]
        try:
            start, stop, count = (_read_value(p) if p else None for p in parts)
        except ConfigError as exc:
            raise ConfigError(f"{where}: {exc}") from None
        values, span = _range(where, start, stop, count, max_points)
    else:
        entries = [p.strip() for p in raw.split(",")] if raw else []
        if any(not e for e in entries) and entries:
            raise ConfigError(f"{where}: an empty value between commas")
        words = isinstance(SCENARIO_AXES.get(name), tuple) and name != "plant_modes"
        try:  # states=true,observer: the word "true", not a TOML boolean
            values = entries if words else [_read_value(e) for e in entries]
        except ConfigError as exc:
            raise ConfigError(f"{where}: {exc}") from None
        span = None
    problems = _check_axis(where, name, values)
    if problems:
        raise ConfigError(problems)
    return Axis(name, tuple(values), span)


def axis_from_value(name: str, value: Any, max_points: int = MAX_POINTS) -> Axis:
    """An axis from a ``[sweep.grid]`` entry: a list, a ``"start:stop:count"`` string
    or a table ``{start, stop, count}``.

    Raises
    ------
    ConfigError
        Every problem of the entry.
    """
    where = f"sweep.grid.{name}"
    span = None
    if isinstance(value, str):
        if value.count(":") != 2:
            raise ConfigError(f"{where} = {shown(value)}: a string is a range "
                              "\"start:stop:count\"; give a list of values as [..]")
        return parse_axis(f"{name}={value}", max_points)
    if isinstance(value, dict):
        unknown = sorted(set(value) - {"start", "stop", "count"})
        if unknown:
            raise ConfigError(f"{where}: unknown key {unknown[0]!r}; allowed: start, stop, "
                              "count")
        values, span = _range(where, value.get("start"), value.get("stop"),
                              value.get("count"), max_points)
    elif isinstance(value, list):
        values = value
    else:
        raise ConfigError(f"{where} = {shown(value)}: must be a list of values, "
                          "\"start:stop:count\" or {start, stop, count}")
    problems = _check_axis(where, name, values)
    if problems:
        raise ConfigError(problems)
    return Axis(name, tuple(values), span)


@dataclass(frozen=True)
class SweepSpec:
    """A sweep: the base scenario, the axes, and how the points are drawn.

    Parameters
    ----------
    base : ScenarioOptions
        The scenario every point starts from (the options of ``cosim run``).
    axes : sequence of Axis
        What varies; their product is the grid.
    samples : int, optional
        Draw this many random points in the axes' ranges instead of the grid.
    seed : int
        Seed of the random draws (default 0).
    """

    base: ScenarioOptions
    axes: tuple[Axis, ...]
    samples: int | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "axes", tuple(self.axes))

    @classmethod
    def from_text(cls, grid: Sequence[str], base: ScenarioOptions | None = None,
                  samples: int | None = None, seed: int = 0) -> SweepSpec:
        """A spec from ``--grid`` texts (``NAME=V1,V2`` or ``NAME=start:stop:count``).

        Raises
        ------
        ConfigError
            Every problem of every axis.
        """
        axes, problems = [], []
        for text in grid:
            try:
                axes.append(parse_axis(text))
            except ConfigError as exc:
                problems.extend(exc.problems)
        if problems:
            raise ConfigError(problems)
        return cls(base or ScenarioOptions(), tuple(axes), samples, seed)

    @property
    def names(self) -> list[str]:
        return [a.name for a in self.axes]

    def count(self) -> int:
        """The number of points, without making them."""
        if self.samples is not None:
            return self.samples
        return math.prod(len(a.values) for a in self.axes)

    def problems(self, require_axes: bool = True, max_points: int = MAX_POINTS) -> list[str]:
        """What is wrong with the spec as a whole (before any point is made); with
        ``require_axes=False`` an empty spec is not one (its axes were refused). More
        than ``max_points`` points is a problem."""
        problems = []
        seen: set[str] = set()
        for axis in self.axes:
            if axis.name in seen:
                problems.append(f"--grid {axis.name}: given twice; give each name once")
            seen.add(axis.name)
        if self.base.from_file:
            used = [n for n in self.names if n in _PRESET_ONLY]
            if used:
                problems.append(
                    f"--grid {', '.join(used)}: only for a preset; a --config system is "
                    "wired by its file (vary its instances' parameters, e.g. plant.n_modes)")
        given = {}
        for text in self.base.params:
            target = text.partition("=")[0].strip()
            given[target] = text
        for name in self.names:
            if name in given:
                problems.append(f"--grid {name} and --param {given[name]}: the axis sets it; "
                                "give it once")
        for name in ("step", "stop"):
            if name in self.names and getattr(self.base, name) is not None:
                problems.append(f"--grid {name} and --{name}: the axis sets it; give it once")
        if "theta_d" in {n.partition(".")[2] for n in self.names} \
                and self.base.theta_d is not None:
            problems.append("--theta-d and a controller.theta_d axis: give the set-point once")
        if not self.axes and require_axes:
            problems.append("no --grid axis: a sweep needs at least one (NAME=V1,V2,...)")
        if self.samples is not None:
            if isinstance(self.samples, bool) or not isinstance(self.samples, int) \
                    or self.samples < 1:
                problems.append(f"--samples {shown(self.samples)}: must be a whole number >= 1")
            else:
                bound = points_bound_problem(f"--samples {self.samples}: draws", self.samples,
                                             max_points)
                if bound:
                    problems.append(bound)
        elif self.axes:
            sizes = " x ".join(str(len(a.values)) for a in self.axes)
            bound = points_bound_problem(
                f"the grid ({' x '.join(self.names)}: {sizes} values) makes", self.count(),
                max_points)
            if bound:
                problems.append(bound)
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            problems.append(f"--seed {shown(self.seed)}: must be a whole number >= 0")
        return problems

    def points(self) -> list[dict[str, Any]]:
        """Every point as ``{axis name: value}``, in order (index = row ``point``)."""
        return list(self.iter_points())

    def iter_points(self) -> Iterator[dict[str, Any]]:
        """The points of :meth:`points` one by one (none is made before it is asked for)."""
        names = self.names
        if self.samples is None:
            for combo in itertools.product(*(a.values for a in self.axes)):
                yield dict(zip(names, combo, strict=True))
            return
        rng = np.random.default_rng(self.seed)
        for _ in range(self.samples):
            point = {}
            for axis in self.axes:
                if axis.span is None:
                    point[axis.name] = axis.values[int(rng.integers(len(axis.values)))]
                elif axis.integer:
                    low, high = sorted(axis.span)
                    point[axis.name] = int(rng.integers(low, high + 1))
                else:
                    low, high = sorted(float(v) for v in axis.span)
                    point[axis.name] = float(rng.uniform(low, high))
            yield point

    def options_for(self, point: Mapping[str, Any]) -> ScenarioOptions:
        """The scenario options of one point: the base with the point's values."""
        changes: dict[str, Any] = {}
        extra = list(self.base.extra)
        for name, value in point.items():
            if "." in name:
                instance, parameter = name.split(".", 1)
                extra.append((instance, parameter, value))
            elif name in ("step", "stop"):
                changes[name] = float(value)
            else:
                changes[name] = value
        return self.base.with_values(extra=tuple(extra), **changes)

    def to_dict(self) -> dict[str, Any]:
        """The spec as ``sweep.json`` records it (and :attr:`spec_hash` hashes)."""
        base = self.base
        data = {
            "base": {
                "controller": base.controller, "states": base.states,
                "plant_modes": base.plant_modes, "step": base.step, "stop": base.stop,
                "theta_d": base.theta_d, "master": base.master, "design": base.design,
                "params": list(base.params),
                "config": str(base.config) if base.config is not None else None,
                "system": base.system,
            },
            "axes": [a.to_dict() for a in self.axes],
            "samples": self.samples,
            "seed": self.seed if self.samples is not None else None,
        }
        if base.sensor is not None:  # (absent otherwise: the hash of older sweeps holds)
            data["base"]["sensor"] = base.sensor
        return data

    @property
    def spec_hash(self) -> str:
        """SHA-256 of what determines the points and their systems (not the file's
        path: the same sweep read from a moved file is the same sweep)."""
        data = self.to_dict()
        data["base"].pop("config")
        text = json.dumps(data, sort_keys=True, default=str, allow_nan=True)
        return hashlib.sha256(text.encode()).hexdigest()


def sweep_from_table(table: Any, system: Mapping[str, Any] | None = None,
                     config=None, max_points: int = MAX_POINTS
                     ) -> tuple[ScenarioOptions, list[Axis], int | None, int, list[str]]:
    """Read a ``[sweep]`` table: the base options, the axes, ``samples``, ``seed``.

    Returns
    -------
    base, axes, samples, seed, problems
        ``problems`` lists everything wrong with the table (unknown keys, wrong
        types, bad axes); the other values are what could be read.
    """
    problems: list[str] = []
    if not isinstance(table, dict):
        return ScenarioOptions(), [], None, 0, [f"sweep = {shown(table)}: must be a table"]
    for key in table:
        if key not in SWEEP_KEYS:
            problems.append(f"sweep: unknown key {key!r}; allowed: {', '.join(SWEEP_KEYS)}")
    kinds = {"controller": str, "states": str, "master": str, "plant_modes": int, "sensor": str,
             "design": str,
             "step": (int, float), "stop": (int, float), "theta_d": (int, float),
             "samples": int, "seed": int}
    values: dict[str, Any] = {}
    for key, kind in kinds.items():
        if key in table:
            value = table[key]
            if isinstance(value, bool) or not isinstance(value, kind):
                problems.append(f"sweep.{key} = {shown(value)}: must be "
                                f"{'a string' if kind is str else 'a number'}")
            else:
                values[key] = value
    for key, allowed in (("controller", CONTROLLERS), ("states", STATE_SOURCES),
                         ("master", tuple(SCHEDULES)), ("plant_modes", PLANT_MODES),
                         ("sensor", SENSORS), ("design", tuple(DESIGNS))):
        if key in values and values[key] not in allowed:
            problems.append(f"sweep.{key} = {shown(values.pop(key))}: allowed: "
                            f"{', '.join(map(str, allowed))}")
    params = table.get("params", {})
    texts: list[str] = []
    if not isinstance(params, dict):
        problems.append(f"sweep.params = {shown(params)}: must be a table of "
                        "\"INSTANCE.NAME\" = value")
    else:
        for target, value in params.items():
            texts.append(f"{target}={_toml(value)}")
    axes: list[Axis] = []
    grid = table.get("grid", {})
    if not isinstance(grid, dict):
        problems.append(f"sweep.grid = {shown(grid)}: must be a table of NAME = values")
        grid = {}
    for name, value in grid.items():
        try:
            axes.append(axis_from_value(name, value, max_points))
        except ConfigError as exc:
            problems.extend(exc.problems)
    base = ScenarioOptions(
        controller=values.get("controller"), states=values.get("states"),
        plant_modes=values.get("plant_modes"), sensor=values.get("sensor"),
        step=float(values["step"]) if "step" in values else None,
        stop=float(values["stop"]) if "stop" in values else None,
        theta_d=float(values["theta_d"]) if "theta_d" in values else None,
        master=values.get("master", ScenarioOptions.master), params=tuple(texts),
        config=config, system=system, design=values.get("design"))
    return base, axes, values.get("samples"), values.get("seed", 0), problems


def _toml(value: Any) -> str:
    from ..system import _toml_value

    return _toml_value(value)
