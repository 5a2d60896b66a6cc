"""The FMU as the runtime checks drive it, through the master's one FMI boundary.

Every instance is an :class:`~flexlink.orchestrator.fmi.FmuInstance` (the same
loading, logger routing and status handling as a co-simulation). The checks
need more than a master does: the raw status of calls FMI forbids, which they
get from :meth:`FmuInstance.attempt`, and a driver that exercises every
variable with varying step sizes, which is :class:`CheckedInstance`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from flexlink.fmus.table import table_type
from flexlink.orchestrator.archive import open_fmu
from flexlink.orchestrator.errors import FmuCallError
from flexlink.orchestrator.fmi import FATAL, WARNING, fmi_major, open_instance

__all__ = ["CheckFailed", "CheckSkipped", "FatalStatus", "Session", "CheckedInstance",
           "start_value"]


class FatalStatus(Exception):  # noqa: N818 - named after the status it reports
    """The FMU answered fmi2Fatal (fmi3Fatal): no further call to any instance is allowed."""


class CheckFailed(Exception):  # noqa: N818 - an outcome, not an error of the checker
    """A check failed; the message is its detail."""


class CheckSkipped(Exception):  # noqa: N818 - an outcome, not an error of the checker
    """The check does not apply; the message says why."""


def start_value(v) -> Any:
    """The declared start value of an fmpy variable, typed (0 / False / "" without one)."""
    s = v.start
    kind = table_type(v.type)  # FMI 3.0's Float64 is a Real, its Int32 an Integer
    if kind == "Real":
        return float(s) if s is not None else 0.0
    if kind == "Integer":
        return int(float(s)) if s is not None else 0
    if v.type == "Boolean":
        return str(s).lower() in ("true", "1") if s is not None else False
    return "" if s is None else str(s)


#: The Real types of FMI 2.0 and FMI 3.0 (the checks drive Float64 as FMI 2.0's Real).
_REAL = ("Real", "Float64")
#: FMI 2.0's spelling of an FMU-state call -> FMI 3.0's.
_STATE_CALLS_3 = {"GetFMUstate": "GetFMUState", "SetFMUstate": "SetFMUState",
                  "FreeFMUstate": "FreeFMUState"}


class Session:
    """One FMU in a worker process: its description, variables and the step pattern."""

    #: Relative step sizes, cycled, when the FMU can handle variable steps.
    VARIABLE_STEPS = (1.0, 0.5, 2.0, 0.37, 1.5, 1.0, 0.25, 3.0)

    def __init__(self, fmu: Path) -> None:
        self.fmu = Path(fmu)
        self.archive = open_fmu(fmu)
        self.md = self.archive.description
        self.cs = self.md.coSimulation
        #: the FMU's standard (2 or 3) and the prefix of its calls' names
        self.fmi = fmi_major(self.archive)
        self.prefix = f"fmi{self.fmi}"
        self.vars = [v for v in self.md.modelVariables if v.causality != "independent"]
        de = self.md.defaultExperiment
        self.t0 = float(de.startTime) if de is not None and de.startTime is not None else 0.0
        self.h = float(de.stepSize) if de is not None and de.stepSize else 1e-3
        variable = bool(self.cs.canHandleVariableCommunicationStepSize)
        self._pattern = self.VARIABLE_STEPS if variable else (1.0,)
        self.steps = self.step_sizes(24)
        self.outputs = [v for v in self.vars if v.causality == "output"]
        self.real_outputs = [v for v in self.outputs if v.type in _REAL]
        self.inputs = [v for v in self.vars if v.causality == "input"]
        self.real_inputs = [v for v in self.inputs if v.type in _REAL]
        self.parameters = [v for v in self.vars if v.causality == "parameter"
                           and v.variability in ("fixed", "tunable") and v.start is not None]
        self.tunable = [v for v in self.parameters if v.variability == "tunable"]
        self._count = 0

    def step_sizes(self, n: int) -> list[float]:
        """``n`` communication steps: varying sizes when the FMU allows them."""
        return [self.h * self._pattern[k % len(self._pattern)] for k in range(n)]

    def new(self, label: str) -> CheckedInstance:
        self._count += 1
        return CheckedInstance(self, f"{label}{self._count}")


class CheckedInstance:
    """One instance, driven the way the checks need: every call's status judged here."""

    def __init__(self, session: Session, name: str) -> None:
        self.s = session
        try:
            self.fmu = open_instance(name, session.archive)
        except FmuCallError as exc:
            raise CheckFailed(f"{self.name_of('Instantiate', session)} failed"
                              + (f" ({exc.fmu_message[:160]})" if exc.fmu_message else "")
                              ) from None
        self.slave = self.fmu.slave
        self.fmu.time = session.t0

    @staticmethod
    def name_of(call: str, session: Session) -> str:
        """The FMI call ``call`` (FMI 2.0's spelling, no prefix) in the FMU's standard."""
        if session.fmi == 3:
            call = {"Instantiate": "InstantiateCoSimulation",
                    **_STATE_CALLS_3}.get(call, call)
        return session.prefix + call

    def named(self, call: str) -> str:
        """:meth:`name_of` for this instance's FMU."""
        return self.name_of(call, self.s)

    def status_name(self, status: int) -> str:
        """``fmi2Error`` or ``fmi3Error`` for 3, and so on."""
        names = self.fmu.status_names
        return names[status] if 0 <= status < len(names) else f"status {status}"

    # ------------------------------------------- the calls of either standard
    def get_reals(self, vrs: list[int]) -> list[float]:
        return (self.slave.getFloat64 if self.s.fmi == 3 else self.slave.getReal)(vrs)

    def get_state(self):
        return (self.slave.getFMUState if self.s.fmi == 3 else self.slave.getFMUstate)()

    def set_state(self, state) -> None:
        (self.slave.setFMUState if self.s.fmi == 3 else self.slave.setFMUstate)(state)

    def free_state(self, state) -> None:
        (self.slave.freeFMUState if self.s.fmi == 3 else self.slave.freeFMUstate)(state)

    def do_step(self, t: float, h: float):
        return self.slave.doStep(currentCommunicationPoint=t, communicationStepSize=h)

    @property
    def time(self) -> float:
        return self.fmu.time

    @time.setter
    def time(self, t: float) -> None:
        self.fmu.time = t

    def said(self) -> str:
        """`` (message)`` of the last warning or worse the FMU logged, or nothing."""
        for status, text in reversed(self.fmu.messages):
            if status >= WARNING:
                return f" ({text[:160]})"
        return ""

    def call(self, what: str, fn: Callable[[], Any]) -> int:
        """Run one call; return its status (raise :class:`FatalStatus` on fmi2Fatal)."""
        try:
            status = self.fmu.attempt(what, fn)[0]
        except FmuCallError as exc:
            raise CheckFailed(f"{what} failed: {exc.fmu_message or exc}") from None
        if status == FATAL:
            raise FatalStatus(f"{what} returned {self.status_name(FATAL)}{self.said()}")
        return status

    def must(self, what: str, fn: Callable[[], Any]) -> None:
        """Run one call that must succeed (fmi2OK or fmi2Warning)."""
        status = self.call(what, fn)
        if status > WARNING:
            raise CheckFailed(f"{what} returned {self.status_name(status)}{self.said()}")

    # ------------------------------------------------------ get / set
    def _setter(self, typ: str):
        sl = self.slave
        if self.s.fmi == 3:
            return getattr(sl, f"set{'Int64' if typ == 'Enumeration' else typ}")
        return {"Real": sl.setReal, "Integer": sl.setInteger, "Enumeration": sl.setInteger,
                "Boolean": sl.setBoolean, "String": sl.setString}[typ]

    def _getter(self, typ: str):
        sl = self.slave
        if self.s.fmi == 3:
            return getattr(sl, f"get{'Int64' if typ == 'Enumeration' else typ}")
        return {"Real": sl.getReal, "Integer": sl.getInteger, "Enumeration": sl.getInteger,
                "Boolean": sl.getBoolean, "String": sl.getString}[typ]

    def set_vars(self, variables, values=None) -> None:
        for i, v in enumerate(variables):
            value = start_value(v) if values is None else values[i]
            self.must(f"{self.s.prefix}Set{v.type}({v.name})",
                      lambda v=v, x=value: self._setter(v.type)([v.valueReference], [x]))

    def try_set(self, v, value) -> int:
        """Set one variable; return the status, whatever it is (but a fatal one)."""
        return self.call(f"{self.s.prefix}Set{v.type}({v.name})",
                         lambda: self._setter(v.type)([v.valueReference], [value]))

    def get_all(self, when: str) -> int:
        """Get every variable, one type at a time; return how many."""
        by_type: dict[str, list] = {}
        for v in self.s.vars:
            by_type.setdefault(v.type, []).append(v)
        for typ, vs in by_type.items():
            if table_type(typ) not in ("Real", "Integer", "Boolean", "String"):
                continue
            vrs = [v.valueReference for v in vs]
            getter = self._getter(typ)
            self.must(f"{self.s.prefix}Get{typ} of {len(vrs)} variable(s) {when}",
                      lambda g=getter, r=vrs: g(r))
        return len(self.s.vars)

    def outputs(self, when: str) -> list[float]:
        """The Real outputs; a non-finite one fails the check."""
        vs = self.s.real_outputs
        if not vs:
            return []
        values: list[float] = []
        what = "GetFloat64" if self.s.fmi == 3 else "GetReal"
        self.must(f"{self.s.prefix}{what}(outputs) {when}",
                  lambda: values.extend(self.get_reals([v.valueReference for v in vs])))
        for v, x in zip(vs, values, strict=True):
            if not math.isfinite(x):
                raise CheckFailed(f"output {v.name} = {x!r} {when}")
        return values

    # ------------------------------------------------------ life cycle
    def initialize(self) -> None:
        """Set up, set every parameter and input, get every variable, exit initialization."""
        s = self.s
        if s.fmi == 2:
            self.must("fmi2SetupExperiment", lambda: self.slave.setupExperiment(startTime=s.t0))
            enter = self.slave.enterInitializationMode
        else:  # FMI 3.0: the experiment's start comes with initialization mode
            def enter():
                return self.slave.enterInitializationMode(startTime=s.t0)
        self.set_vars(s.parameters)  # instantiated: initial exact/approx parameters
        self.must(f"{s.prefix}EnterInitializationMode", enter)
        self.set_vars(s.parameters)
        self.set_vars(s.inputs)
        self.get_all("in initialization mode")
        self.must(f"{s.prefix}ExitInitializationMode", self.slave.exitInitializationMode)
        self.time = s.t0

    def input_values(self, t: float, amplitude: float) -> list:
        """A 25 Hz sine around each Real input's start value, within its min/max."""
        vals = []
        for v in self.s.real_inputs:
            x0 = start_value(v)
            x = x0 + amplitude * max(1.0, abs(x0)) * math.sin(2 * math.pi * 25.0 * (t - self.s.t0))
            lo = float(v.min) if getattr(v, "min", None) is not None else -math.inf
            hi = float(v.max) if getattr(v, "max", None) is not None else math.inf
            vals.append(min(max(x, lo), hi))
        return vals

    def step(self, h: float) -> None:
        t = self.time
        self.must(f"{self.s.prefix}DoStep(t = {t:.6g}, h = {h:.6g})",
                  lambda: self.do_step(t, h))
        self.time = t + h

    def run(self, amplitude: float, steps: Sequence[float] | None = None) -> list[list[float]]:
        """Drive the inputs and step; return the Real outputs at every point."""
        rows = [self.outputs("after initialization")]
        for h in steps if steps is not None else self.s.steps:
            if self.s.real_inputs:
                self.set_vars(self.s.real_inputs, self.input_values(self.time, amplitude))
            self.step(h)
            rows.append(self.outputs(f"after {self.s.prefix}DoStep to t = {self.time:.6g}"))
        return rows

    def free(self) -> None:
        """Terminate and free (a fatal status from terminate is reported, the rest ignored)."""
        if self.fmu.free() == FATAL:
            raise FatalStatus(f"{self.s.prefix}Terminate returned {self.status_name(FATAL)}")
