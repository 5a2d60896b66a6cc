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

    design = "robust"     # optional: the named design (flexlink.designs), "paper"

    [uncertainty]         # optional: the envelope the design is made for
    youngs_modulus = [0.8, 1.2]    # factors of the nominal 71.70 GPa
    payload_mass = [0.25, 2.0]     # factors of the nominal 3.405 kg

:func:`parse_system` turns such a mapping into a :class:`SystemSpec`, reporting
every structural problem at once; checks against the FMUs' model descriptions
are in :mod:`flexlink.orchestrator.validation`.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import ConfigError, shown
from .timegrid import experiment_problems

__all__ = [
    "Connection",
    "TIME_STAMP_INPUTS",
    "drop_time_stamps",
    "use_kalman_observer_fmu",
    "InstanceSpec",
    "SystemSpec",
    "Binding",
    "parse_system",
    "load_system",
    "read_toml",
    "preset",
    "apply_parameter",
    "parse_parameter_override",
    "CONTROLLERS",
    "OBSERVERS",
    "STATE_SOURCES",
    "PLANT_MODES",
    "SENSORS",
    "SENSOR_INSTANCE",
    "Scenario",
    "DEFAULT_SCENARIO",
]

CONTROLLERS = ("csmc", "fsmc")
#: The observer FMUs: every kind, and the Kalman kind alone (all its parameters numbers).
OBSERVERS = ("observer", "kalman_observer")
STATE_SOURCES = ("observer", "true")
PLANT_MODES = (1, 2)
#: What measures the hub angle for the observer: the plant's own output (``ideal``,
#: no instance) or an encoder FMU instance between them.
SENSORS = ("ideal", "encoder")
#: The preset's name of the encoder instance (``--param sensor.NAME=VALUE``).
SENSOR_INSTANCE = "sensor"
#: What an instance may be called: it becomes a column prefix, a Rerun path and a
#: TOML key, so a plain identifier.
#: The largest TOML file read (``--config``, a sweep spec): a system is a few kB.
MAX_TOML_BYTES = 1_000_000
#: The deepest nesting of arrays and tables accepted in a TOML file.
MAX_TOML_DEPTH = 16

_INSTANCE_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


@dataclass(frozen=True)
class Scenario:
    """The choices of a preset run: the one place of flexlink's defaults.

    Attributes
    ----------
    controller : {"csmc", "fsmc"}
    states : {"observer", "true"}
    plant_modes : {1, 2}
    step, stop : float
        Communication step and stop time [s] (the paper's 1 ms, 5 s).
    master : str
        The master schedule (``gauss-seidel``, flexlink's own).
    sensor : {"ideal", "encoder"}
        What the observer measures: the plant's ``theta`` itself, or an encoder
        instance ``sensor`` between them.
    """

    controller: str = "fsmc"
    states: str = "observer"
    plant_modes: int = 2
    step: float = 1e-3
    stop: float = 5.0
    master: str = "gauss-seidel"
    sensor: str = "ideal"


#: The default job: FSMC on the observer's estimates, two-mode plant, 5 s at 1 ms.
DEFAULT_SCENARIO = Scenario()
#: The controller's four inputs and where each comes from, by state source.
_STATE_WIRING = {
    "observer": {"theta": "observer.theta_hat", "q1": "observer.q1_hat",
                 "theta_dot": "observer.theta_dot_hat", "q1_dot": "observer.q1_dot_hat",
                 "state_time": "observer.estimate_time"},
    "true": {"theta": "plant.theta", "q1": "plant.q1",
             "theta_dot": "plant.theta_dot", "q1_dot": "plant.q1_dot",
             "state_time": "plant.sample_time"},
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


@dataclass(frozen=True)
class Binding:
    """A parameter value an option set without the user naming the parameter.

    ``--sensor encoder`` switches the observer to the Kalman kind, ``--master jacobi``
    binds its validated parameter set, the step sets the observer's
    ``communication_step``: the summary lists each, and a value the FMU refuses is
    reported as the option's problem (:attr:`option`), not as a parameter the user
    never wrote.

    Attributes
    ----------
    instance, parameter : str
        Where the value went.
    value : object
        The value.
    option : str
        What set it, as the user gave it (``--sensor encoder``, ``--step 0.01``).
    """

    instance: str
    parameter: str
    value: Any
    option: str

    def as_dict(self) -> dict[str, Any]:
        """``{"parameter": "observer.kind", "value": "kalman", "bound_by": ...}``."""
        return {"parameter": f"{self.instance}.{self.parameter}", "value": self.value,
                "bound_by": self.option}


@dataclass
class SystemSpec:
    """A whole co-simulation: instances, connections and the experiment.

    ``bindings`` records the parameters an option set implicitly (see
    :class:`Binding`); it is not part of the system's file layout.
    """

    instances: dict[str, InstanceSpec]
    connections: list[Connection]
    step: float
    stop: float
    bindings: list[Binding] = field(default_factory=list, compare=False)
    #: The named design (:data:`flexlink.designs.DESIGNS`); ``None``: not chosen yet.
    design: str | None = None
    #: The ``[uncertainty]`` table as given (factors of the nominal values), or ``None``.
    uncertainty: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        """The mapping :func:`parse_system` reads (the file layout)."""
        data = self._layout()
        if self.design is not None:
            data["design"] = self.design
        if self.uncertainty is not None:
            data["uncertainty"] = {k: list(v) for k, v in self.uncertainty.items()}
        return data

    def _layout(self) -> dict[str, Any]:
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
        lines = [f"design = {_toml_value(self.design)}", ""] if self.design is not None else []
        lines += ["[experiment]", f"step = {_toml_value(self.step)}",
                  f"stop = {_toml_value(self.stop)}", ""]
        if self.uncertainty is not None:
            lines.append("[uncertainty]")
            lines += [f"{k} = [{', '.join(_toml_value(float(x)) for x in v)}]"
                      for k, v in self.uncertainty.items()]
            lines.append("")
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


def _table(where: str, value: Any, problems: list[str], what: str) -> dict:
    if isinstance(value, dict):
        return value
    problems.append(f"{where} = {shown(value)}: must be a table ({what})")
    return {}


def parse_system(data: dict[str, Any]) -> SystemSpec:
    """Turn the file layout into a :class:`SystemSpec`, reporting every problem.

    Raises
    ------
    ConfigError
        With one entry per problem: unknown keys, a table that is not a table, a
        step or stop time that is not a finite positive number (see
        :func:`~flexlink.orchestrator.timegrid.experiment_problems`), an instance
        name that is not an identifier, malformed connection ends, unknown
        instances in connections.
    """
    problems: list[str] = []
    if not isinstance(data, dict):
        raise ConfigError(f"the system must be a table, got {type(data).__name__}")
    _check_keys("system", data, {"experiment", "instances", "connections", "design",
                                 "uncertainty"}, problems)
    from ..designs import DESIGNS, parse_envelope

    design = data.get("design")
    if design is not None and design not in DESIGNS:
        problems.append(f"design = {shown(design)}: allowed: {', '.join(DESIGNS)}")
    uncertainty = data.get("uncertainty")
    if uncertainty is not None:
        problems += parse_envelope(uncertainty)[1]
    experiment = _table("experiment", data.get("experiment", {}), problems, "step, stop")
    _check_keys("experiment", experiment, {"step", "stop"}, problems)
    step = experiment.get("step", DEFAULT_SCENARIO.step)
    stop = experiment.get("stop", DEFAULT_SCENARIO.stop)
    problems += experiment_problems(step, stop, step_name="experiment.step",
                                    stop_name="experiment.stop")

    instances: dict[str, InstanceSpec] = {}
    raw_instances = _table("instances", data.get("instances", {}), problems,
                           "one table per instance")
    if not raw_instances:
        problems.append("instances: the system has no FMU instance")
    for name, raw in raw_instances.items():
        where = f"instances.{name}"
        if not isinstance(raw, dict):
            problems.append(f"{where}: must be a table with 'fmu' and 'parameters'")
            continue
        _check_keys(where, raw, {"fmu", "parameters"}, problems)
        if not _INSTANCE_NAME.match(name):
            problems.append(f"instances.{name!r}: an instance name must be an identifier "
                            "(letters, digits and '_', not starting with a digit)")
        if "fmu" not in raw:
            problems.append(f"{where}.fmu: missing (which FMU this instance runs)")
        elif not isinstance(raw["fmu"], str):
            problems.append(f"{where}.fmu = {shown(raw['fmu'])}: must be the name of an FMU")
        params = raw.get("parameters", {})
        if not isinstance(params, dict):
            problems.append(f"{where}.parameters: must be a table of name = value")
            params = {}
        instances[name] = InstanceSpec(name, str(raw.get("fmu", "")), dict(params))

    connections: list[Connection] = []
    raw_connections = data.get("connections", [])
    if not isinstance(raw_connections, list):
        problems.append(f"connections = {shown(raw_connections)}: must be an array of "
                        "tables ([[connections]] with 'from' and 'to')")
        raw_connections = []
    for i, raw in enumerate(raw_connections):
        where = f"connections[{i}]"
        if not isinstance(raw, dict):
            problems.append(f"{where}: must be a table with 'from' and 'to'")
            continue
        _check_keys(where, raw, {"from", "to"}, problems)
        ends = []
        for key in ("from", "to"):
            value = raw.get(key)
            if not isinstance(value, str) or value.count(".") < 1 or value.startswith("."):
                problems.append(f"{where}.{key} = {shown(value)}: must be 'instance.variable'")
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
    return SystemSpec(instances, connections, float(step), float(stop), design=design,
                      uncertainty=dict(uncertainty) if uncertainty is not None else None)


def load_system(path: Path) -> SystemSpec:
    """Read a system from a TOML file (see the module docstring for the layout)."""
    return parse_system(read_toml(path))


def read_toml(path: Path, what: str = "a system") -> dict[str, Any]:
    """The tables of the TOML file given as ``--config`` (``what`` it should hold, for
    the message when it is not text).

    Raises
    ------
    ConfigError
        The file is missing, a folder, unreadable, not UTF-8, not TOML.
    """
    path = Path(path)
    where = f"--config {str(path)!r}"
    try:
        with open(path, "rb") as fh:
            data = fh.read(MAX_TOML_BYTES + 1)  # bounded: a device or a pipe never ends
    except FileNotFoundError:
        raise ConfigError(f"{where}: the file does not exist") from None
    except IsADirectoryError:
        raise ConfigError(f"{where}: is a folder, not a TOML file") from None
    except OSError as exc:
        raise ConfigError(f"{where}: cannot be read ({exc.strerror})") from None
    if len(data) > MAX_TOML_BYTES:
        raise ConfigError(f"{where}: is larger than {MAX_TOML_BYTES // 1000:,} kB; {what} is a "
                          "TOML file of a few kB")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{where}: is not UTF-8 text (byte {exc.start}); {what} is a "
                          "TOML file") from None
    import tomllib  # here: a run without a TOML file does not pay for its import

    try:
        tables = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{where}: is not valid TOML: {exc}") from None
    except RecursionError:
        tables = None
    except ValueError as exc:  # e.g. an integer beyond Python's digit limit
        raise ConfigError(f"{where}: a value cannot be read: {exc}") from None
    if tables is None or _depth(tables) > MAX_TOML_DEPTH:
        raise ConfigError(f"{where}: arrays or tables are nested more than {MAX_TOML_DEPTH} "
                          f"deep; {what} nests a few levels")
    return tables


def _depth(value: Any) -> int:
    """How deeply ``value``'s arrays and tables nest (iterative: any depth is safe)."""
    deepest, stack = 0, [(value, 0)]
    while stack:
        item, depth = stack.pop()
        deepest = max(deepest, depth)
        if depth > MAX_TOML_DEPTH:
            break
        children = item.values() if isinstance(item, dict) else \
            item if isinstance(item, list) else ()
        stack.extend((child, depth + 1) for child in children)
    return deepest


def preset(
    controller: str = DEFAULT_SCENARIO.controller,
    states: str = DEFAULT_SCENARIO.states,
    plant_modes: int = DEFAULT_SCENARIO.plant_modes,
    step: float = DEFAULT_SCENARIO.step,
    stop: float = DEFAULT_SCENARIO.stop,
    sensor: str = DEFAULT_SCENARIO.sensor,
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
    sensor : {"ideal", "encoder"}
        ``ideal``: the observer reads ``plant.theta`` and its time stamp
        ``plant.sample_time`` (no sensor instance). ``encoder``: an
        instance :data:`SENSOR_INSTANCE` of the encoder FMU between them
        (``plant.theta -> sensor.theta``, ``sensor.theta_measured ->
        observer.theta``, the stamp through it: ``sensor.measured_time ->
        observer.theta_time``); a controller on true states still reads the plant.
        The controller reads its states' time stamp (``observer.estimate_time`` or
        ``plant.sample_time``) with them.
    """
    problems = []
    if controller not in CONTROLLERS:
        problems.append(f"controller = {controller!r}: allowed: {', '.join(CONTROLLERS)}")
    if states not in STATE_SOURCES:
        problems.append(f"states = {states!r}: allowed: {', '.join(STATE_SOURCES)}")
    if plant_modes not in PLANT_MODES:
        problems.append(f"plant_modes = {plant_modes!r}: allowed: 1, 2")
    if sensor not in SENSORS:
        problems.append(f"sensor = {sensor!r}: allowed: {', '.join(SENSORS)}")
    if problems:
        raise ConfigError(problems)
    instances = {"plant": {"fmu": "plant", "parameters": {"n_modes": plant_modes}}}
    measured = "plant.theta"
    connections = []
    measured_time = "plant.sample_time"
    if sensor == "encoder":
        instances[SENSOR_INSTANCE] = {"fmu": "encoder", "parameters": {}}
        connections.append({"from": "plant.theta", "to": f"{SENSOR_INSTANCE}.theta"})
        connections.append({"from": "plant.sample_time", "to": f"{SENSOR_INSTANCE}.theta_time"})
        measured = f"{SENSOR_INSTANCE}.theta_measured"
        measured_time = f"{SENSOR_INSTANCE}.measured_time"
    instances["observer"] = {"fmu": "observer", "parameters": {}}
    # on the plant's true states, a late controller predicts them on the plant's own model
    instances["controller"] = {"fmu": controller, "parameters": (
        {"state_model_modes": plant_modes} if states == "true" else {})}
    # the measurement's time stamp: the observer compensates the lag the master gives
    connections.append({"from": measured_time, "to": "observer.theta_time"})
    connections += [
        {"from": measured, "to": "observer.theta"},
        {"from": "controller.tau", "to": "observer.tau"},
        {"from": "controller.tau", "to": "plant.tau"},
    ]
    # the torque's stamp to the plant, and how early the plant applies it back
    connections += [{"from": "controller.tau_time", "to": "plant.tau_time"},
                    {"from": "plant.torque_lead", "to": "controller.torque_lead"},
                    {"from": "controller.tau_time", "to": "observer.tau_time"},
                    {"from": "plant.torque_lead", "to": "observer.torque_lead"}]
    connections += [{"from": src, "to": f"controller.{dst}"}
                    for dst, src in _STATE_WIRING[states].items()]
    return parse_system({
        "experiment": {"step": step, "stop": stop},
        "instances": instances,
        "connections": connections,
    })


#: The inputs that take a time stamp (the observer's and the controllers').
TIME_STAMP_INPUTS = ("theta_time", "state_time", "tau_time", "torque_lead")


def drop_time_stamps(spec: SystemSpec) -> SystemSpec:
    """``spec`` without its time-stamp connections (changed in place, returned): the loop
    as a system that does not wire them runs it, each FMU taking its inputs as of its
    own time (the controllers' ``predict_steps`` and the observer's
    ``prediction_estimator`` then decide the form)."""
    spec.connections[:] = [c for c in spec.connections
                           if c.target_variable not in TIME_STAMP_INPUTS]
    return spec


def use_kalman_observer_fmu(spec: SystemSpec) -> SystemSpec:
    """``spec`` with each observer of the Kalman kind as the Kalman observer FMU (changed in
    place, returned): the same slave bit for bit, with numbers for all its parameters, for
    masters that set no String (fmpy's ``simulate_ssp``; CoFmuPy sets every parameter as
    a Real). An observer given parameters of the other kinds is left as it is."""
    from ..fmus.observer.slave import KALMAN_VARIABLES

    kalman = {v.name for v in KALMAN_VARIABLES if v.causality == "parameter"}
    for inst in spec.instances.values():
        given = inst.parameters
        if inst.fmu == "observer" and given.get("kind") == "kalman" and set(given) - {
                "kind"} <= kalman:
            inst.fmu = "kalman_observer"
            del given["kind"]
            spec.bindings[:] = [b for b in spec.bindings
                                if (b.instance, b.parameter) != (inst.name, "kind")]
    return spec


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
    import tomllib

    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    except (ValueError, RecursionError) as exc:  # a huge integer, a deep array
        raise ConfigError(f"--param {target.strip()}=<{len(raw)} characters>: the value "
                          f"cannot be read ({exc})") from None
    return inst, name, value


def apply_parameter(spec: SystemSpec, instance: str, name: str, value: Any,
                    given_as: str = "--param") -> None:
    """Set a parameter's start value on an instance of ``spec`` (``given_as``: how the
    message names the option that gave it)."""
    if instance not in spec.instances:
        hint = (" (the sensor is ideal: --sensor encoder places one)"
                if instance == SENSOR_INSTANCE else "")
        raise ConfigError(f"{given_as} {instance}.{name}: unknown instance {instance!r}; "
                          f"known: {', '.join(sorted(spec.instances))}{hint}")
    spec.instances[instance].parameters[name] = value
