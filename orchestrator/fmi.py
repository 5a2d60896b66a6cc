"""One FMU instance as the master drives it: fmpy's FMU2Slave plus log capture.

Every FMI call goes through :meth:`FmuInstance.call`, the one place that turns a
failed status into :class:`~flexlink.orchestrator.errors.FmuCallError` carrying
the instance name, the time and what the FMU logged. The per-step calls
(:meth:`read`, :meth:`write`, :meth:`step`) reuse preallocated ctypes buffers.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from ctypes import byref
from pathlib import Path
from typing import Any

import numpy as np
from fmpy import calloc, free
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2Real,
    fmi2True,
    fmi2ValueReference,
)
from fmpy.logging import addLoggerProxy
from fmpy.model_description import ModelDescription

from .errors import FmuCallError

__all__ = ["FmuInstance", "logging_callbacks"]

_STATUS = ["ok", "warning", "discard", "error", "fatal", "pending"]

# fmpy's logger proxy (which formats the variadic message) keeps ONE Python
# logger in a C global, whatever the instance: every instance must therefore
# share one callback that lives as long as the process, and messages are routed
# to their instance by ``componentEnvironment``.
_SINKS: dict[int, list[tuple[int, str]]] = {}
_NEXT_SINK = [1]


def _dispatch(env, _instance, status, _category, message) -> None:
    sink = _SINKS.get(env or 0)
    if sink is not None:
        sink.append((status, message.decode("utf-8", "replace") if message else ""))


_LOGGER = fmi2CallbackLoggerTYPE(_dispatch)


def logging_callbacks(sink: list[tuple[int, str]]) -> fmi2CallbackFunctions:
    """FMI callbacks whose logger appends ``(status, message)`` to ``sink``.

    Keep the returned structure alive as long as the FMU instance.
    """
    key = _NEXT_SINK[0]
    _NEXT_SINK[0] += 1
    _SINKS[key] = sink
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = _LOGGER
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    callbacks.componentEnvironment = key
    addLoggerProxy(byref(callbacks))
    return callbacks


class FmuInstance:
    """An instantiated co-simulation FMU.

    Parameters
    ----------
    name : str
        Instance name (used in messages and result columns).
    md : ModelDescription
        The FMU's model description.
    unzipdir : str
        Where the FMU is extracted.
    """

    def __init__(self, name: str, md: ModelDescription, unzipdir: str | Path) -> None:
        self.name = name
        self.md = md
        self.variables = {v.name: v for v in md.modelVariables}
        self.time = 0.0
        self.messages: list[tuple[int, str]] = []
        self.slave = FMU2Slave(
            guid=md.guid, unzipDirectory=str(unzipdir),
            modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name,
        )

        callbacks = logging_callbacks(self.messages)
        self._callbacks = callbacks  # must outlive the instance
        self.call("fmi2Instantiate", lambda: self.slave.instantiate(callbacks=callbacks))
        self._live = True

    # ----------------------------------------------------------- status
    def last_message(self) -> str:
        """The most recent message the FMU logged with warning status or worse."""
        for status, text in reversed(self.messages):
            if status >= 1:
                return text
        return self.messages[-1][1] if self.messages else ""

    def call(self, what: str, fn: Callable[[], Any]) -> Any:
        """Run one FMI call; turn a failed status into :class:`FmuCallError`."""
        try:
            return fn()
        except FMICallException as exc:
            status = _STATUS[exc.status] if 0 <= exc.status < len(_STATUS) else str(exc.status)
            raise FmuCallError(self.name, self.time, what, status, self.last_message()) from None
        except Exception as exc:  # noqa: BLE001 - e.g. a failed instantiation
            raise FmuCallError(self.name, self.time, what, "failure",
                               self.last_message() or str(exc)) from None

    # ------------------------------------------------------- life cycle
    def setup(self, start: float, stop: float) -> None:
        self.time = start
        self.call("fmi2SetupExperiment",
                  lambda: self.slave.setupExperiment(startTime=start, stopTime=stop))

    def enter_initialization(self) -> None:
        self.call("fmi2EnterInitializationMode", self.slave.enterInitializationMode)

    def exit_initialization(self) -> None:
        self.call("fmi2ExitInitializationMode", self.slave.exitInitializationMode)

    def set_start_values(self, values: dict[str, Any]) -> None:
        """Set parameters by name, with the setter of each declared type."""
        for name, value in values.items():
            var = self.variables[name]
            vr = [var.valueReference]
            setter = {"Real": self.slave.setReal, "Integer": self.slave.setInteger,
                      "Boolean": self.slave.setBoolean, "String": self.slave.setString}[var.type]
            if var.type == "Real":
                value = float(value)
            elif var.type == "String":
                value = str(value)
            self.call(f"fmi2Set{var.type}({name})",
                      lambda s=setter, r=vr, v=value: s(r, [v]))

    def free(self) -> None:
        """Terminate and free; never raises (used on the way out of failures too)."""
        if not self._live:
            return
        self._live = False
        try:
            self.slave.terminate()
        except Exception:  # noqa: BLE001 - an instance in error may refuse terminate
            pass
        try:
            self.slave.freeInstance()
        except Exception:  # noqa: BLE001
            pass

    # -------------------------------------------------------- hot path
    def reader(self, names: Sequence[str]) -> Callable[[np.ndarray], None]:
        """A function that reads the Real ``names`` into a float64 array view."""
        n = len(names)
        vrs = (fmi2ValueReference * n)(*[self.variables[v].valueReference for v in names])
        buffer = (fmi2Real * n)()
        view = np.frombuffer(buffer, dtype=np.float64)
        get = self.slave.fmi2GetReal
        component = self.slave.component

        def read(out: np.ndarray) -> None:
            try:
                get(component, vrs, n, buffer)
            except FMICallException as exc:
                raise FmuCallError(self.name, self.time, "fmi2GetReal", _STATUS[exc.status],
                                   self.last_message()) from None
            out[:] = view

        return read

    def writer(self, names: Sequence[str]) -> Callable[[np.ndarray], None]:
        """A function that sets the Real inputs ``names`` from an array."""
        n = len(names)
        vrs = (fmi2ValueReference * n)(*[self.variables[v].valueReference for v in names])
        buffer = (fmi2Real * n)()
        view = np.frombuffer(buffer, dtype=np.float64)
        set_real = self.slave.fmi2SetReal
        component = self.slave.component

        def write(values: np.ndarray) -> None:
            view[:] = values
            try:
                set_real(component, vrs, n, buffer)
            except FMICallException as exc:
                raise FmuCallError(self.name, self.time, f"fmi2SetReal({', '.join(names)})",
                                   _STATUS[exc.status], self.last_message()) from None

        return write

    def step(self, t: float, h: float) -> None:
        """``fmi2DoStep(t, h)``."""
        self.time = t
        try:
            self.slave.fmi2DoStep(self.slave.component, t, h, fmi2True)
        except FMICallException as exc:
            raise FmuCallError(self.name, t, "fmi2DoStep", _STATUS[exc.status],
                               self.last_message()) from None
        self.time = t + h

