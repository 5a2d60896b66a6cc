"""The FMI 2.0 and 3.0 co-simulation state machine of flexlink's slaves, and the one guard.

:class:`State` is where an instance is; :data:`ALLOWED_STATES` is the table of
the states in which each FMI call is allowed (the model: Reference-FMUs'
``allowedState`` masks, src/fmi2Functions.c); :func:`fmi_call` is the guard every
entry point of :class:`flexlink.fmus.skeleton.TableSlave` goes through.
"""

from __future__ import annotations

import enum
import inspect
from collections.abc import Callable
from typing import Any

__all__ = ["State", "ALLOWED_STATES", "CALLS_IN", "FMI_METHODS", "ALLOWED_STATES_3",
           "CALLS_IN_3", "FMI3_METHODS", "STATE_LABELS_3", "FmuError", "fmi_call", "placeholders"]


class FmuError(ValueError):
    """A bad input, parameter, step or call that the FMU reports as ``fmi2Error``."""


class State(enum.Enum):
    """States of the FMI 2.0 co-simulation state machine that an instance can be in.

    Not modelled, because no call here can lead to them: *stepInProgress* and
    *stepCanceled* (asynchronous ``fmi2DoStep`` only; ``canRunAsynchronuously`` is
    false), *stepFailed* (entered when ``fmi2DoStep`` answers ``fmi2Discard``; a
    failed step here is ``fmi2Error``) and *fatal* (never answered).
    """

    INSTANTIATED = "instantiated"
    INITIALIZATION_MODE = "initialization mode"
    #: slaveInitialized: after fmi2ExitInitializationMode, between steps
    STEP_COMPLETE = "step complete"
    TERMINATED = "terminated"
    ERROR = "error"


_I, _M, _S, _T, _E = State
_EVERY_STATE = frozenset(State)
_READABLE = frozenset({_M, _S, _T, _E})
#: ERROR allows setting inputs, unlike the FMI 2.0 table: a master prepares its
#: restart from an FMU state (fmi2SetFMUstate) while the instance still refuses to
#: step; parameters stay fixed, nothing is computed from the values.
_WRITABLE = frozenset({_I, _M, _S, _E})

#: The states in which each FMI call is allowed (FMI 2.0, section 4.2.4, for the
#: calls that reach the slave; fmi2FreeInstance and fmi2SetDebugLogging stay in
#: pythonfmu's runtime, and fmi2Reset there makes a fresh slave object).
ALLOWED_STATES: dict[str, frozenset[State]] = {
    "fmi2SetupExperiment": frozenset({_I}),
    "fmi2EnterInitializationMode": frozenset({_I}),
    "fmi2ExitInitializationMode": frozenset({_M}),
    "fmi2DoStep": frozenset({_S}),
    "fmi2Terminate": frozenset({_S}),
    "fmi2Reset": _EVERY_STATE,
    "fmi2GetReal": _READABLE,
    "fmi2GetInteger": _READABLE,
    "fmi2GetBoolean": _READABLE,
    "fmi2GetString": _READABLE,
    "fmi2SetReal": _WRITABLE,
    "fmi2SetInteger": _WRITABLE,
    "fmi2SetBoolean": _WRITABLE,
    "fmi2SetString": _WRITABLE,
    "fmi2GetFMUstate": _EVERY_STATE,
    "fmi2SetFMUstate": _EVERY_STATE,
}
#: Per state, the calls it allows (what the guard looks up).
CALLS_IN = {s: frozenset(c for c, states in ALLOWED_STATES.items() if s in states)
             for s in State}

#: Python method of pythonfmu's slave interface -> the FMI call it serves.
FMI_METHODS = {
    "setup_experiment": "fmi2SetupExperiment",
    "enter_initialization_mode": "fmi2EnterInitializationMode",
    "exit_initialization_mode": "fmi2ExitInitializationMode",
    "do_step": "fmi2DoStep",
    "terminate": "fmi2Terminate",
    "reset": "fmi2Reset",
    "get_real": "fmi2GetReal",
    "get_integer": "fmi2GetInteger",
    "get_boolean": "fmi2GetBoolean",
    "get_string": "fmi2GetString",
    "set_real": "fmi2SetReal",
    "set_integer": "fmi2SetInteger",
    "set_boolean": "fmi2SetBoolean",
    "set_string": "fmi2SetString",
    "_get_fmu_state": "fmi2GetFMUstate",
    "_set_fmu_state": "fmi2SetFMUstate",
}


#: The states in which each FMI 3.0 co-simulation call is allowed (FMI 3.0, section
#: 4.2.1, for the calls that reach the slave; as Reference-FMUs' src/fmi3Functions.c
#: masks for an FMU without event mode, configuration mode or clocks). The same
#: machine as FMI 2.0's: setting inputs in the error state is allowed for the same
#: reason, and there is no fmi3SetupExperiment (its arguments come with
#: fmi3EnterInitializationMode). fmi3GetInt64/UInt64 and fmi3SetInt64/UInt64 reach
#: the slave too (a table has no such variable: they are refused by type).
ALLOWED_STATES_3: dict[str, frozenset[State]] = {
    "fmi3EnterInitializationMode": frozenset({_I}),
    "fmi3ExitInitializationMode": frozenset({_M}),
    "fmi3DoStep": frozenset({_S}),
    "fmi3Terminate": frozenset({_S}),
    "fmi3Reset": _EVERY_STATE,
    **{f"fmi3Get{t}": _READABLE for t in ("Float64", "Int32", "Int64", "UInt64", "Boolean",
                                           "String")},
    **{f"fmi3Set{t}": _WRITABLE for t in ("Float64", "Int32", "Int64", "UInt64", "Boolean",
                                           "String")},
    "fmi3GetFMUState": _EVERY_STATE,
    "fmi3SetFMUState": _EVERY_STATE,
}
CALLS_IN_3 = {s: frozenset(c for c, states in ALLOWED_STATES_3.items() if s in states)
              for s in State}
#: FMI 3.0's names of the states (step complete is its step mode).
STATE_LABELS_3 = {_I: "instantiated", _M: "initialization mode", _S: "step mode",
                  _T: "terminated", _E: "error"}

#: Python method of pythonfmu3's slave interface -> the FMI 3.0 call it serves.
FMI3_METHODS = {
    "enter_initialization_mode": "fmi3EnterInitializationMode",
    "exit_initialization_mode": "fmi3ExitInitializationMode",
    "do_step": "fmi3DoStep",
    "terminate": "fmi3Terminate",
    "reset": "fmi3Reset",
    **{f"{verb}_{t.lower()}": f"fmi3{verb.title()}{t}" for verb in ("get", "set")
       for t in ("Float64", "Int32", "Int64", "UInt64", "Boolean", "String")},
    "_get_fmu_state": "fmi3GetFMUState",
    "_set_fmu_state": "fmi3SetFMUState",
}


def _failed_false(args: tuple) -> bool:
    return False


def fmi_call(call: str, failed: Callable[[tuple], Any] = _failed_false) -> Callable:
    """Decorate the FMI entry point serving ``call`` with the one guard.

    ``failed(args)`` is what the method returns when the call is refused or fails
    (pythonfmu's runtime needs a list of the right length from a getter).
    """

    def decorate(method: Callable) -> Callable:
        # The guard, spelled out for the arities of the per-step calls (fmi2Get*: 1,
        # fmi2Set* and fmi2DoStep: 2): a *args wrapper costs about 100 ns more per call.
        code = method.__code__
        fixed = not code.co_flags & inspect.CO_VARARGS and method.__defaults__ is None
        arity = code.co_argcount - 1 if fixed else None
        if arity == 1:
            def entry(self, a):
                if call in self._calls:
                    try:
                        return method(self, a)
                    except BaseException as exc:  # noqa: BLE001 - as below
                        self._fail(call, exc)
                else:
                    self._refuse(call)
                return failed((a,))
        elif arity == 2:
            def entry(self, a, b):
                if call in self._calls:
                    try:
                        return method(self, a, b)
                    except BaseException as exc:  # noqa: BLE001 - as below
                        self._fail(call, exc)
                else:
                    self._refuse(call)
                return failed((a, b))
        else:
            def entry(self, *args):
                if call in self._calls:
                    try:
                        return method(self, *args)
                    except BaseException as exc:  # noqa: BLE001 - nothing may cross the FMI
                        # boundary (pythonfmu answers fmi2Fatal and drops the instance; even
                        # a KeyboardInterrupt raised in here must become an error status)
                        self._fail(call, exc)
                else:
                    self._refuse(call)
                return failed(args)

        entry.__name__ = method.__name__
        entry.__qualname__ = method.__qualname__
        entry.__doc__ = method.__doc__
        entry.fmi_call = call
        return entry

    return decorate


def placeholders(value: Any) -> Callable[[tuple], list]:
    """What a refused or failed getter returns: one placeholder per value reference."""

    def failed(args: tuple) -> list:
        try:
            return [value] * len(args[0])
        except Exception:  # noqa: BLE001 - not a sized argument: nothing to fill
            return []

    return failed
