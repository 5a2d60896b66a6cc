"""The FMI boundary: one FMU instance as the master drives it, and the status table.

Every FMI call of the master goes through :class:`FmuInstance`, and every status
it gets back goes through :meth:`FmuInstance.check`, the one place that turns a
failed status into :class:`~flexlink.orchestrator.errors.FmuCallError` with the
instance name, the time, the call and what the FMU logged (fmpy's ``_call`` is
the model). The life-cycle calls go through fmpy's ``FMU2Slave``; the per-step
calls (:meth:`FmuInstance.reader`, :meth:`FmuInstance.writer`,
:meth:`FmuInstance.step`) call the FMI functions of the library fmpy loaded
directly, with their arguments converted once into ctypes objects, and check the
status themselves. They keep the GIL over the call (``ctypes.PyDLL``): the master
calls one FMU at a time, and a Python FMU takes the GIL back at once, so
releasing it costs about 0.9 us a call for nothing.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from ctypes import PyDLL, byref, c_double, c_int, c_size_t, c_void_p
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

from .archive import FmuArchive
from .errors import FmuCallError

__all__ = ["FmuInstance", "logging_callbacks", "STATUS_NAMES", "status_name", "WARNING", "FATAL"]

#: ``fmi2Status`` codes by value, as FMI 2.0 names them.
STATUS_NAMES = ("fmi2OK", "fmi2Warning", "fmi2Discard", "fmi2Error", "fmi2Fatal", "fmi2Pending")
#: The worst status a call may return and still count as done.
WARNING = 1
#: The status after which no call to any instance of the FMU is allowed.
FATAL = 4


def status_name(status: int, short: bool = True) -> str:
    """``error`` for 3 (``fmi2Error`` with ``short=False``), and so on; the number
    itself for a value FMI does not define."""
    if not 0 <= status < len(STATUS_NAMES):
        return f"status {status}"
    return STATUS_NAMES[status][4:].lower() if short else STATUS_NAMES[status]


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
    archive : FmuArchive
        The FMU (model description and extracted files).
    """

    def __init__(self, name: str, archive: FmuArchive) -> None:
        md = archive.description
        self.name = name
        self.md = md
        self.variables = {v.name: v for v in md.modelVariables}
        self.time = 0.0
        self.messages: list[tuple[int, str]] = []
        self._live = False
        self._terminated = False
        self.slave = None
        self.slave = self.call("fmi2Instantiate (loading the binary)", lambda: FMU2Slave(
            guid=md.guid, unzipDirectory=str(archive.unzipdir),
            modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name))
        callbacks = logging_callbacks(self.messages)
        self._callbacks = callbacks  # must outlive the instance
        self.call("fmi2Instantiate", lambda: self.slave.instantiate(callbacks=callbacks))
        self._live = True
        # The same loaded library, its functions called with the GIL held and no
        # argtypes: every argument below is a ctypes object already.
        dll = PyDLL(self.slave.dll._name, handle=self.slave.dll._handle)
        self._get_real = dll.fmi2GetReal
        self._set_real = dll.fmi2SetReal
        self._do_step = dll.fmi2DoStep
        for function in (self._get_real, self._set_real, self._do_step):
            function.restype = c_int
        self._component = c_void_p(self.slave.component)
        self._step_args = (c_double(), c_double(), c_int(fmi2True))

    # ----------------------------------------------------------- status
    def last_message(self) -> str:
        """The most recent message the FMU logged with warning status or worse."""
        for status, text in reversed(self.messages):
            if status >= 1:
                return text
        return self.messages[-1][1] if self.messages else ""

    def check(self, what: str, status: int) -> None:
        """Raise :class:`FmuCallError` unless ``status`` is ``fmi2OK`` or ``fmi2Warning``."""
        if status > WARNING:
            raise FmuCallError(self.name, self.time, what, status_name(status),
                               self.last_message())

    def call(self, what: str, fn: Callable[[], Any]) -> Any:
        """Run one fmpy call; its failed status (or failure to load) becomes an error."""
        status, value = self.attempt(what, fn)
        self.check(what, status)
        return value

    def attempt(self, what: str, fn: Callable[[], Any]) -> tuple[int, Any]:
        """Run one fmpy call and hand back its status instead of raising on it.

        For callers that judge the status themselves: ``flexlink fmus check`` makes
        calls FMI forbids (setting an output, a non-finite input) and expects
        ``fmi2Error``. fmpy raises only above ``fmi2Warning``, so a call that
        returned ``fmi2OK`` or ``fmi2Warning`` gives 0.

        Returns
        -------
        (int, object)
            The status and, when it is 0, what ``fn`` returned (else ``None``).

        Raises
        ------
        FmuCallError
            If the call could not be made at all (a binary that cannot be loaded,
            a NULL instance).
        """
        try:
            return 0, fn()
        except FMICallException as exc:
            return int(exc.status), None
        except Exception as exc:  # noqa: BLE001 - e.g. a binary that cannot be loaded
            raise FmuCallError(self.name, self.time, what, "failure",
                               self.last_message() or str(exc)) from None

    # ------------------------------------------------------- life cycle
    def setup(self, start: float, stop: float) -> None:
        self.time = start
        self.call("fmi2SetupExperiment",
                  lambda: self.slave.setupExperiment(startTime=start, stopTime=stop))

    def enter_initialization_mode(self) -> None:
        self.call("fmi2EnterInitializationMode", self.slave.enterInitializationMode)

    def exit_initialization_mode(self) -> None:
        self.call("fmi2ExitInitializationMode", self.slave.exitInitializationMode)

    def reset(self) -> None:
        """``fmi2Reset``: back to the state after instantiation (the log starts afresh)."""
        self.time = 0.0
        self.call("fmi2Reset", self.slave.reset)
        self._terminated = False
        self.messages.clear()

    def terminate(self) -> None:
        """``fmi2Terminate``: the run is over; the instance may be reset or freed."""
        self.call("fmi2Terminate", self.slave.terminate)
        self._terminated = True

    def set_start_values(self, values: dict[str, Any]) -> None:
        """Set parameters by name, with the setter of each declared type."""
        setters = {"Real": self.slave.setReal, "Integer": self.slave.setInteger,
                   "Boolean": self.slave.setBoolean, "String": self.slave.setString}
        casts = {"Real": float, "Integer": int, "Boolean": bool, "String": str}
        for name, value in values.items():
            var = self.variables[name]
            setter, vr, typed = setters[var.type], [var.valueReference], casts[var.type](value)
            self.call(f"fmi2Set{var.type}({name})", lambda s=setter, r=vr, v=typed: s(r, [v]))

    def free(self) -> int:
        """Terminate and free; never raises (used on the way out of failures too).

        Returns ``fmi2Terminate``'s status (0 when it succeeded or the instance was
        already freed). After ``fmi2Fatal`` the instance is left alone: FMI 2.0
        allows no further call to it.
        """
        if not self._live:
            return 0
        self._live = False
        if self._terminated:  # terminated already (a pooled instance): only free it
            status = 0
        else:
            try:
                status = self.attempt("fmi2Terminate", self.slave.terminate)[0]
            except FmuCallError:  # an instance in error may refuse terminate
                status = STATUS_NAMES.index("fmi2Error")
        if status == FATAL:
            return status
        try:
            self.slave.freeInstance()
        except Exception:  # noqa: BLE001
            pass
        return status

    # -------------------------------------------------------- hot path
    def reader(self, names: Sequence[str]) -> tuple[Callable[[], None], np.ndarray]:
        """A function that reads the Real outputs ``names``, and the array it fills."""
        n = len(names)
        vrs = (fmi2ValueReference * n)(*[self.variables[v].valueReference for v in names])
        buffer = (fmi2Real * n)()
        view = np.frombuffer(buffer, dtype=np.float64)
        get, component, check, count = self._get_real, self._component, self.check, c_size_t(n)

        def read() -> None:
            status = get(component, vrs, count, buffer)
            if status:
                check("fmi2GetReal", status)

        return read, view

    def writer(self, names: Sequence[str]) -> tuple[Callable[[], None], np.ndarray]:
        """A function that sets the Real inputs ``names``, and the array it sends."""
        n = len(names)
        vrs = (fmi2ValueReference * n)(*[self.variables[v].valueReference for v in names])
        buffer = (fmi2Real * n)()
        view = np.frombuffer(buffer, dtype=np.float64)
        set_real, component, check = self._set_real, self._component, self.check
        count = c_size_t(n)
        what = f"fmi2SetReal({', '.join(names)})"

        def write() -> None:
            status = set_real(component, vrs, count, buffer)
            if status:
                check(what, status)

        return write, view

    def step(self, t: float, h: float) -> None:
        """``fmi2DoStep(t, h)``."""
        self.time = t
        current, size, no_set = self._step_args
        current.value = t
        size.value = h
        status = self._do_step(self._component, current, size, no_set)
        if status:
            self.check("fmi2DoStep", status)
        self.time = t + h
