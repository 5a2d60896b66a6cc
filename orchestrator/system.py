"""The system a co-simulation runs: FMU instances, parameters, connections, experiment.

A system is plain data, the same whether it comes from a preset (the paper's four
scenarios on a one- or two-mode plant) or from a user's TOML file::

    [experiment]
    step = 0.001          # communication step [s]
    stop = 5.0            # stop time [s]

    [instances.plant]
    fmu = "plant"         # a key of flexlink.fmus.build.FMU_SPECS
    parameters = { n_modes = 2 }

    [instances.controller]
    fmu = "fsmc"

    [[connections]]
    from = "plant.theta"
    to = "controller.theta"

:func:`parse_system` turns such a mapping into a :class:`SystemSpec`, reporting
every structural problem at once; checks against the FMUs' model descriptions
are in :mod:`flexlink.orchestrator.validation`.
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import ConfigError

__all__ = [
    "Connection",
    "InstanceSpec",
    "SystemSpec",
    "parse_system",
    "load_system",
    "preset",
    "apply_parameter",
    "parse_parameter_override",
    "CONTROLLERS",
    "STATE_SOURCES",
]

CONTROLLERS = ("csmc", "fsmc")
STATE_SOURCES = ("observer", "true")
#: The controller's four inputs and where each comes from, by state source.
_STATE_WIRING = {
    "observer": {"theta": "observer.theta_hat", "q1": "observer.q1_hat",
                 "theta_dot": "observer.theta_dot_hat", "q1_dot": "observer.q1_dot_hat"},
    "true": {"theta": "plant.theta", "q1": "plant.q1",
             "theta_dot": "plant.theta_dot", "q1_dot": "plant.q1_dot"},
}


@dataclass(frozen=True)
class Connection:
    """``source`` (``instance.output``) drives ``target`` (``instance.input``)."""

    source: str
    target: str

    @property
    def source_instance(self) -> str:
        return self.source.split(".", 1)[0]

    @property
    def source_variable(self) -> str:
        return self.source.split(".", 1)[1]

    @property
    def target_instance(self) -> str:
        return self.target.split(".", 1)[0]

    @property
    def target_variable(self) -> str:
        return self.target.split(".", 1)[1]


@dataclass
class InstanceSpec:
    """One FMU instance: which FMU, and the start values of its parameters."""

    name: str
    fmu: str
    parameters: dict[str, Any] = field(default_factory=dict)


@dataclass
class SystemSpec:
    """A whole co-simulation: instances, connections and the experiment."""

    instances: dict[str, InstanceSpec]
    connections: list[Connection]
    step: float
    stop: float

    def to_dict(self) -> dict[str, Any]:
        """The mapping :func:`parse_system` reads (the file layout)."""
        return {
            "experiment": {"step": self.step, "stop": self.stop},
            "instances": {
                name: {"fmu": inst.fmu, "parameters": dict(inst.parameters)}
                for name, inst in self.instances.items()
            },
            "connections": [{"from": c.source, "to": c.target} for c in self.connections],
        }

    def to_toml(self) -> str:
        """The system as TOML text that :func:`load_system` reads back unchanged."""
        lines = ["[experiment]", f"step = {_toml_value(self.step)}",
                 f"stop = {_toml_value(self.stop)}", ""]
        for name, inst in self.instances.items():
            lines += [f"[instances.{name}]", f"fmu = {_toml_value(inst.fmu)}"]
            if inst.parameters:
                lines.append(f"[instances.{name}.parameters]")
                lines += [f"{k} = {_toml_value(v)}" for k, v in inst.parameters.items()]
            lines.append("")
        for conn in self.connections:
            lines += ["[[connections]]", f"from = {_toml_value(conn.source)}",
                      f"to = {_toml_value(conn.target)}", ""]
        return "\n".join(lines)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)  # shortest repr round-trips exactly
    return json.dumps(str(value))


def _check_keys(where: str, mapping: dict, allowed: set[str], problems: list[str]) -> None:
    for key in mapping:
        if key not in allowed:
            problems.append(f"{where}: unknown key {key!r}; allowed: {', '.join(sorted(allowed))}")


def _number(where: str, value: Any, problems: list[str]) -> float | None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        problems.append(f"{where} = {value!r}: must be a number")
        return None
    return float(value)


def parse_system(data: dict[str, Any]) -> SystemSpec:
    """Turn the file layout into a :class:`SystemSpec`, reporting every problem.

    Raises
    ------
    ConfigError
        With one entry per problem: unknown keys, a step or stop time that is
        not finite and positive, a step larger than the stop time, malformed
        connection ends, unknown instances in connections.
    """
    problems: list[str] = []
    if not isinstance(data, dict):
        raise ConfigError(f"the system must be a table, got {type(data).__name__}")
    _check_keys("system", data, {"experiment", "instances", "connections"}, problems)
    experiment = data.get("experiment", {})
    _check_keys("experiment", experiment, {"step", "stop"}, problems)
    step = _number("experiment.step", experiment.get("step", 1e-3), problems)
    stop = _number("experiment.stop", experiment.get("stop", 5.0), problems)
    if step is not None and not (math.isfinite(step) and step > 0):
        problems.append(f"experiment.step = {step!r}: must be finite and > 0")
    if stop is not None and not (math.isfinite(stop) and stop > 0):
        problems.append(f"experiment.stop = {stop!r}: must be finite and > 0")
    if step is not None and stop is not None and math.isfinite(step) and step > stop > 0:
        problems.append(f"experiment.step = {step!r}: must not exceed experiment.stop = {stop!r}")

    instances: dict[str, InstanceSpec] = {}
    raw_instances = data.get("instances", {})
    if not raw_instances:
        problems.append("instances: the system has no FMU instance")
    for name, raw in raw_instances.items():
        where = f"instances.{name}"
        if not isinstance(raw, dict):
            problems.append(f"{where}: must be a table with 'fmu' and 'parameters'")
            continue
        _check_keys(where, raw, {"fmu", "parameters"}, problems)
        if "." in name or not name:
            problems.append(f"{where}: an instance name must be non-empty and contain no '.'")
        if "fmu" not in raw:
            problems.append(f"{where}.fmu: missing (which FMU this instance runs)")
        params = raw.get("parameters", {})
        if not isinstance(params, dict):
            problems.append(f"{where}.parameters: must be a table of name = value")
            params = {}
        instances[name] = InstanceSpec(name, str(raw.get("fmu", "")), dict(params))

    connections: list[Connection] = []
    for i, raw in enumerate(data.get("connections", [])):
        where = f"connections[{i}]"
        if not isinstance(raw, dict):
            problems.append(f"{where}: must be a table with 'from' and 'to'")
            continue
        _check_keys(where, raw, {"from", "to"}, problems)
        ends = []
        for key in ("from", "to"):
            value = raw.get(key)
            if not isinstance(value, str) or value.count(".") < 1 or value.startswith("."):
                problems.append(f"{where}.{key} = {value!r}: must be 'instance.variable'")
                continue
            inst = value.split(".", 1)[0]
            if inst not in instances:
                problems.append(f"{where}.{key} = {value!r}: unknown instance {inst!r}; "
                                f"known: {', '.join(sorted(instances)) or 'none'}")
            ends.append(value)
        if len(ends) == 2:
            connections.append(Connection(*ends))
    if problems:
        raise ConfigError(problems)
    return SystemSpec(instances, connections, float(step), float(stop))


def load_system(path: Path) -> SystemSpec:
    """Read a system from a TOML file (see the module docstring for the layout)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"config file {str(path)!r} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file {str(path)!r} is not valid TOML: {exc}") from None
    return parse_system(data)


def preset(
    controller: str = "fsmc",
    states: str = "observer",
    plant_modes: int = 2,
    step: float = 1e-3,
    stop: float = 5.0,
) -> SystemSpec:
    """One of the paper's closed loops: plant, observer and a controller.

    Parameters
    ----------
    controller : {"csmc", "fsmc"}
        Which controller FMU.
    states : {"observer", "true"}
        Where the controller's four states come from. With ``"true"`` the
        observer still runs alongside (its errors are diagnostics).
    plant_modes : {1, 2}
        Elastic modes of the plant.
    step, stop : float
        Communication step and stop time [s].
    """
    problems = []
    if controller not in CONTROLLERS:
        problems.append(f"controller = {controller!r}: allowed: {', '.join(CONTROLLERS)}")
    if states not in STATE_SOURCES:
        problems.append(f"states = {states!r}: allowed: {', '.join(STATE_SOURCES)}")
    if plant_modes not in (1, 2):
        problems.append(f"plant_modes = {plant_modes!r}: allowed: 1, 2")
    if problems:
        raise ConfigError(problems)
    connections = [
        {"from": "plant.theta", "to": "observer.theta"},
        {"from": "controller.tau", "to": "observer.tau"},
        {"from": "controller.tau", "to": "plant.tau"},
    ]
    connections += [{"from": src, "to": f"controller.{dst}"}
                    for dst, src in _STATE_WIRING[states].items()]
    return parse_system({
        "experiment": {"step": step, "stop": stop},
        "instances": {
            "plant": {"fmu": "plant", "parameters": {"n_modes": plant_modes}},
            "observer": {"fmu": "observer", "parameters": {}},
            "controller": {"fmu": controller, "parameters": {}},
        },
        "connections": connections,
    })


def parse_parameter_override(text: str) -> tuple[str, str, Any]:
    """Parse ``INSTANCE.NAME=VALUE`` (the ``--param`` option).

    The value is read as TOML (``1``, ``2.5``, ``true``, ``"text"``); a bare
    word that is not TOML is taken as a string.
    """
    target, sep, raw = text.partition("=")
    inst, dot, name = target.strip().partition(".")
    if not sep or not dot or not inst or not name or not raw.strip():
        raise ConfigError(f"--param {text!r}: expected INSTANCE.NAME=VALUE")
    raw = raw.strip()
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return inst, name, value


def apply_parameter(spec: SystemSpec, instance: str, name: str, value: Any) -> None:
    """Set a parameter's start value on an instance of ``spec``."""
    if instance not in spec.instances:
        raise ConfigError(f"--param {instance}.{name}: unknown instance {instance!r}; "
                          f"known: {', '.join(sorted(spec.instances))}")
    spec.instances[instance].parameters[name] = value
