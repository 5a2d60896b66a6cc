"""The FMI boundary: one FMU instance as the master drives it, and the status table.

Every FMI call of the master goes through :class:`FmuInstance`, and every status
it gets back goes through :meth:`FmuInstance.check`, the one place that turns a
failed status into :class:`~flexlink.orchestrator.errors.FmuCallError` with the
instance name, the time, the call and what the FMU logged (fmpy's ``_call`` is
the model). The life-cycle calls go through fmpy's ``FMU2Slave`` (an FMI 3.0 FMU:
``FMU3Slave``, in :class:`FmuInstance3`; :func:`open_instance` picks the class from
the model description, so a system may mix both); the per-step calls
(:meth:`FmuInstance.reader`, :meth:`FmuInstance.writer`, :meth:`FmuInstance.step`)
call the FMI functions of the library fmpy loaded directly, with their arguments
converted once into ctypes objects, and check the status themselves. They keep the
GIL over the call (``ctypes.PyDLL``): the master calls one FMU at a time, and a
Python FMU takes the GIL back at once, so releasing it costs about 0.9 us a call for
nothing.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from ctypes import PyDLL, byref, c_bool, c_double, c_int, c_size_t, c_void_p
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

__all__ = ["FmuInstance", "FmuInstance3", "open_instance", "fmi_major", "logging_callbacks",
           "STATUS_NAMES", "STATUS_NAMES_3", "status_name", "WARNING", "FATAL"]

#: ``fmi2Status`` codes by value, as FMI 2.0 names them.
STATUS_NAMES = ("fmi2OK", "fmi2Warning", "fmi2Discard", "fmi2Error", "fmi2Fatal", "fmi2Pending")
#: ``fmi3Status`` codes by value (the same codes; FMI 3.0 has no pending status).
STATUS_NAMES_3 = ("fmi3OK", "fmi3Warning", "fmi3Discard", "fmi3Error", "fmi3Fatal")
#: The worst status a call may return and still count as done.
WARNING = 1
#: The status after which no call to any instance of the FMU is allowed.
FATAL = 4


def status_name(status: int, short: bool = True, names: tuple[str, ...] = STATUS_NAMES) -> str:
    """``error`` for 3 (``fmi2Error`` with ``short=False``, ``fmi3Error`` with
    ``names=STATUS_NAMES_3``), and so on; the number itself for a value FMI does not
    define."""
    if not 0 <= status < len(names):
        return f"status {status}"
    return names[status][4:].lower() if short else names[status]


def fmi_major(archive: FmuArchive) -> int:
    """The FMI standard of an FMU: 2 or 3 (what its model description says)."""
    version = str(archive.description.fmiVersion)
    return 3 if version.startswith("3") else 2


def open_instance(name: str, archive: FmuArchive) -> FmuInstance:
    """Instantiate ``archive`` as ``name`` through the class of its FMI standard."""
    return (FmuInstance3 if fmi_major(archive) == 3 else FmuInstance)(name, archive)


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
        self._value_types = (fmi2ValueReference, fmi2Real)

    # ----------------------------------------------------------- status
    def last_message(self) -> str:
        """The most recent message the FMU logged with warning status or worse."""
        for status, text in reversed(self.messages):
            if status >= 1:
                return text
        return self.messages[-1][1] if self.messages else ""

    #: the status names of the instance's standard
    status_names: tuple[str, ...] = STATUS_NAMES
    #: the prefix of the standard's function names
    api = "fmi2"
    #: declared type -> (the slave's setter, the cast of a value): the types flexlink sets
    setters: dict[str, tuple[str, type]] = {
        "Real": ("setReal", float), "Integer": ("setInteger", int),
        "Boolean": ("setBoolean", bool), "String": ("setString", str)}

    def check(self, what: str, status: int) -> None:
        """Raise :class:`FmuCallError` unless ``status`` is OK or a warning: the one place
        where a status of either standard becomes an error."""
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
        self.call(f"{self.api}ExitInitializationMode", self.slave.exitInitializationMode)

    def reset(self) -> None:
        """``fmi2Reset`` (``fmi3Reset``): back to the state after instantiation (the log
        starts afresh)."""
        self.time = 0.0
        self.call(f"{self.api}Reset", self.slave.reset)
        self._terminated = False
        self.messages.clear()

    def terminate(self) -> None:
        """``fmi2Terminate`` (``fmi3Terminate``): the run is over; the instance may be
        reset or freed."""
        self.call(f"{self.api}Terminate", self.slave.terminate)
        self._terminated = True

    def set_start_values(self, values: dict[str, Any]) -> None:
        """Set parameters by name, with the setter of each declared type."""
        for name, value in values.items():
            var = self.variables[name]
            what = f"{self.api}Set{var.type}({name})"
            if var.type not in self.setters:
                raise FmuCallError(self.name, self.time, what, "failure",
                                   f"{name} is a {var.type}: flexlink sets only "
                                   f"{', '.join(self.setters)} parameters")
            setter_name, cast = self.setters[var.type]
            setter, vr, typed = getattr(self.slave, setter_name), [var.valueReference], cast(value)
            self.call(what, lambda s=setter, r=vr, v=typed: s(r, [v]))

    def free(self) -> int:
        """Terminate and free; never raises (used on the way out of failures too).

        Returns ``fmi2Terminate``'s status (0 when it succeeded or the instance was
        already freed). After ``fmi2Fatal`` the instance is left alone: FMI 2.0
        allows no further call to it (nor FMI 3.0 after ``fmi3Fatal``).
        """
        if not self._live:
            return 0
        self._live = False
        if self._terminated:  # terminated already (a pooled instance): only free it
            status = 0
        else:
            try:
                status = self.attempt(f"{self.api}Terminate", self.slave.terminate)[0]
            except FmuCallError:  # an instance in error may refuse terminate
                status = self.status_names.index(f"{self.api}Error")
        if status == FATAL:
            return status
        try:
            self.slave.freeInstance()
        except Exception:  # noqa: BLE001
            pass
        return status

    def _buffers(self, names: Sequence[str]):
        """The value references of ``names``, a buffer of as many doubles, its array."""
        vr_type, float_type = self._value_types
        n = len(names)
        vrs = (vr_type * n)(*[self.variables[v].valueReference for v in names])
        buffer = (float_type * n)()
        return vrs, buffer, np.frombuffer(buffer, dtype=np.float64)

    # -------------------------------------------------------- hot path
    def reader(self, names: Sequence[str]) -> tuple[Callable[[], None], np.ndarray]:
        """A function that reads the Real outputs ``names``, and the array it fills."""
        vrs, buffer, view = self._buffers(names)
        get, component, check = self._get_real, self._component, self.check
        count = c_size_t(len(names))

        def read() -> None:
            status = get(component, vrs, count, buffer)
            if status:
                check("fmi2GetReal", status)

        return read, view

    def writer(self, names: Sequence[str]) -> tuple[Callable[[], None], np.ndarray]:
        """A function that sets the Real inputs ``names``, and the array it sends."""
        vrs, buffer, view = self._buffers(names)
        set_real, component, check = self._set_real, self._component, self.check
        count = c_size_t(len(names))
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


class FmuInstance3(FmuInstance):
    """An instantiated FMI 3.0 co-simulation FMU: :class:`FmuInstance` in FMI 3.0's calls.

    The same life cycle and hot path, through fmpy's ``FMU3Slave`` and the library's
    ``fmi3GetFloat64``, ``fmi3SetFloat64`` and ``fmi3DoStep``; its statuses go through
    the same :meth:`~FmuInstance.check`. FMI 3.0 has no ``fmi2SetupExperiment``: the
    start and stop times go with ``fmi3EnterInitializationMode``. The log callback
    has no variadic arguments, so each instance has its own.
    """

    status_names = STATUS_NAMES_3
    api = "fmi3"
    setters = {"Float64": ("setFloat64", float), "Int32": ("setInt32", int),
               "Boolean": ("setBoolean", bool), "String": ("setString", str)}

    def __init__(self, name: str, archive: FmuArchive) -> None:
        from fmpy.fmi3 import FMU3Slave, fmi3Float64, fmi3ValueReference

        md = archive.description
        self.name = name
        self.md = md
        self.variables = {v.name: v for v in md.modelVariables}
        self.time = 0.0
        self._stop: float | None = None
        self.messages: list[tuple[int, str]] = []
        self._live = False
        self._terminated = False
        self.slave = None
        self._value_types = (fmi3ValueReference, fmi3Float64)
        self.slave = self.call("fmi3InstantiateCoSimulation (loading the binary)",
                               lambda: FMU3Slave(
                                   guid=md.guid, unzipDirectory=str(archive.unzipdir),
                                   modelIdentifier=md.coSimulation.modelIdentifier,
                                   instanceName=name))
        sink = self.messages

        def log_message(_env, status, _category, message) -> None:
            sink.append((status, message.decode("utf-8", "replace") if message else ""))

        self.call("fmi3InstantiateCoSimulation",
                  lambda: self.slave.instantiate(logMessage=log_message))
        self._live = True
        dll = PyDLL(self.slave.dll._name, handle=self.slave.dll._handle)
        self._get_real = dll.fmi3GetFloat64
        self._set_real = dll.fmi3SetFloat64
        self._do_step = dll.fmi3DoStep
        for function in (self._get_real, self._set_real, self._do_step):
            function.restype = c_int
        self._component = c_void_p(self.slave.component)
        # currentCommunicationPoint, communicationStepSize, noSetFMUStatePriorToCurrentPoint
        # and the four results the master does not act on (no event mode, no early return)
        self._step_args = (c_double(), c_double(), c_bool(True))
        self._step_results = (c_bool(), c_bool(), c_bool(), c_double())
        self._step_refs = tuple(byref(r) for r in self._step_results)

    # ------------------------------------------------------- life cycle
    def setup(self, start: float, stop: float) -> None:
        """Note the experiment's times (FMI 3.0 passes them on entering initialization)."""
        self.time = start
        self._stop = stop

    def enter_initialization_mode(self) -> None:
        self.call("fmi3EnterInitializationMode", lambda: self.slave.enterInitializationMode(
            startTime=self.time, stopTime=self._stop))

    # -------------------------------------------------------- hot path
    def reader(self, names: Sequence[str]) -> tuple[Callable[[], None], np.ndarray]:
        """A function that reads the Float64 outputs ``names``, and the array it fills
        (FMI 3.0's getter takes the number of values too)."""
        vrs, buffer, view = self._buffers(names)
        get, component, check = self._get_real, self._component, self.check
        count = c_size_t(len(names))

        def read() -> None:
            status = get(component, vrs, count, buffer, count)
            if status:
                check("fmi3GetFloat64", status)

        return read, view

    def writer(self, names: Sequence[str]) -> tuple[Callable[[], None], np.ndarray]:
        """A function that sets the Float64 inputs ``names``, and the array it sends."""
        vrs, buffer, view = self._buffers(names)
        set_real, component, check = self._set_real, self._component, self.check
        count = c_size_t(len(names))
        what = f"fmi3SetFloat64({', '.join(names)})"

        def write() -> None:
            status = set_real(component, vrs, count, buffer, count)
            if status:
                check(what, status)

        return write, view

    def step(self, t: float, h: float) -> None:
        """``fmi3DoStep(t, h)``."""
        self.time = t
        current, size, no_set = self._step_args
        current.value = t
        size.value = h
        event, terminate, early, last = self._step_refs
        status = self._do_step(self._component, current, size, no_set, event, terminate,
                               early, last)
        if status:
            self.check("fmi3DoStep", status)
        self.time = t + h
