"""Reference runner: the paper's closed loop in one process, without FMI.

It runs the very slave objects the FMUs wrap (so the same cores and the same
parameter handling), calling their Python methods directly instead of going
through fmpy, ctypes, pythonfmu's C runtime and the status shim. The evaluation
order is written out by hand from ``closed-loop.md`` (plant, then the sensor if
there is one, then observer, then controller; then every instance steps with its
inputs held), independently of the master's dependency analysis. The
co-simulation must agree with it to 1e-9 at every communication point, and it is
the speed baseline of the master.
"""

from __future__ import annotations

import time as clock

import numpy as np

from ..fmus.build import FMU_SPECS
from .errors import ConfigError, FmuCallError
from .master import RunResult, communication_points, step_length
from .system import CONTROLLERS, OBSERVERS, SystemSpec

__all__ = ["run_reference"]

_ORDER = ("plant", "sensor", "observer", "controller")


def _role(fmu: str) -> str | None:
    if fmu == "plant":
        return fmu
    if fmu in OBSERVERS:
        return "observer"
    if fmu == "encoder":
        return "sensor"
    return "controller" if fmu in CONTROLLERS else None


class _Direct:
    """A slave object driven by name, the way the FMI calls would drive it."""

    def __init__(self, name: str, fmu: str, parameters: dict) -> None:
        self.name = name
        self.slave = FMU_SPECS[fmu].slave_class()(instance_name=name)
        self.variables = {v.name: (i, v) for i, v in enumerate(self.slave.VARIABLES)}
        self.outputs = [v.name for v in self.slave.VARIABLES
                        if v.causality == "output" and v.type == "Real"]
        self._out_vrs = [self.variables[n][0] for n in self.outputs]
        self.slave.setup_experiment(0.0, None, None)
        self.slave.enter_initialization_mode()
        setters = {"Real": self.slave.set_real, "Integer": self.slave.set_integer,
                   "Boolean": self.slave.set_boolean, "String": self.slave.set_string}
        for pname, value in parameters.items():
            vr, var = self.variables[pname]
            setters[var.type]([vr], [value])
        self._check(True, 0.0, "set parameters")

    def _check(self, ok, t: float, call: str) -> None:
        if ok is False or self.slave.failed:
            messages = [m.msg for m in self.slave.log_queue]
            raise FmuCallError(self.name, t, call, "error", messages[-1] if messages else "")

    def exit_initialization(self) -> None:
        self._check(self.slave.exit_initialization_mode(), 0.0, "exit_initialization_mode")

    def set(self, names: list[str], values) -> None:
        self.slave.set_real([self.variables[n][0] for n in names], list(values))

    def read(self) -> list[float]:
        return self.slave.get_real(self._out_vrs)

    def step(self, t: float, h: float) -> None:
        self._check(self.slave.do_step(t, h), t, "do_step")


def run_reference(spec: SystemSpec) -> RunResult:
    """Run a plant/(sensor/)observer/controller system (a preset or the same wiring).

    Raises
    ------
    ConfigError
        If the system is not made of (at most) one plant, one encoder, one
        observer and one controller.
    """
    roles: dict[str, str] = {}
    for name, inst in spec.instances.items():
        role = _role(inst.fmu)
        if role is None or role in roles:
            raise ConfigError(f"instances.{name}: the reference runner only runs one plant, "
                              "one encoder, one observer and one controller")
        roles[role] = name
    order = [roles[r] for r in _ORDER if r in roles]
    started = clock.perf_counter()
    instances = {n: _Direct(n, spec.instances[n].fmu, spec.instances[n].parameters)
                 for n in order}
    columns = [f"{n}.{v}" for n in order for v in instances[n].outputs]
    index = {c: i for i, c in enumerate(columns)}
    position = {n: i for i, n in enumerate(order)}
    # Inputs of each instance fed before its outputs are read (from earlier
    # instances) and after every output is known (from later ones).
    before: dict[str, list] = {n: [] for n in order}
    after: dict[str, list] = {n: [] for n in order}
    for conn in spec.connections:
        entry = (conn.target_variable, index[conn.source])
        if position[conn.source_instance] < position[conn.target_instance]:
            before[conn.target_instance].append(entry)
        else:
            after[conn.target_instance].append(entry)

    times = communication_points(spec.step, spec.stop)
    values = np.full((len(times), len(columns)), np.nan)
    offsets, col = {}, 0
    for n in order:
        offsets[n] = slice(col, col + len(instances[n].outputs))
        col += len(instances[n].outputs)

    def exchange(row):
        for n in order:
            if before[n]:
                instances[n].set([v for v, _ in before[n]], [row[c] for _, c in before[n]])
            row[offsets[n]] = instances[n].read()
        for n in order:
            if after[n]:
                instances[n].set([v for v, _ in after[n]], [row[c] for _, c in after[n]])

    result = RunResult(columns, times[:0], values[:0])
    done = 0
    try:
        exchange(values[0])
        for n in order:
            instances[n].exit_initialization()
        loop_start = clock.perf_counter()
        result.startup_time = loop_start - started
        for k, t in enumerate(times):
            exchange(values[k])
            done = k + 1
            if k == len(times) - 1:
                break
            h = step_length(times, k, spec.step)
            for n in order:
                instances[n].step(float(t), h)
        result.loop_time = clock.perf_counter() - loop_start
    except FmuCallError as exc:
        result.error = exc
    result.time = times[:done]
    result.values = values[:done]
    return result
