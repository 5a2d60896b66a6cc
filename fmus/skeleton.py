"""The shared skeleton of flexlink's FMUs: one variable table, one state machine, thin slaves.

Every FMU declares its interface once, as a tuple of :class:`Variable` (units,
descriptions, direct feedthrough, the parameters' ``min``/``max``). From that
table :class:`TableSlave` registers the pythonfmu variables and
:mod:`flexlink.fmus.build` writes the model description.

Life cycle
----------
An instance is in one :class:`State` of the FMI 2.0 co-simulation state machine;
:data:`ALLOWED_STATES` is the table of the states in which each FMI call is
allowed (the model: Reference-FMUs' ``allowedState`` masks, src/fmi2Functions.c).
Every FMI entry point of :class:`TableSlave`, ``fmi2Get*`` included, goes through
one guard: a call that the current state does not allow, and any exception
inside a call, is logged with ``fmi2Error`` status naming the instance, the
time, the call (and the state), and the instance enters :attr:`State.ERROR`.
Nothing crosses into pythonfmu's runtime (it would answer ``fmi2Fatal`` and drop
the instance); the FMU's binary (``status_shim.c``) turns a call that logged an
error into ``fmi2Error``.

Hooks
-----
Slaves never override an FMI method (a subclass that does is refused when the
class is created). They implement hooks:

``build_core()``
    Build the pure-numpy core from the parameters (attributes named after the
    variables). Raise :class:`FmuError` (or ``ValueError``) for values the core
    refuses. Called at ``fmi2ExitInitializationMode`` once the parameters passed
    :meth:`TableSlave.parameter_problems`, and for reads in initialization mode.
``refresh_outputs()``
    Write the output attributes for the current communication point from the
    core and the current inputs. The skeleton calls it lazily: only when the
    outputs are needed (``fmi2Get*``, the next ``fmi2DoStep``, ``fmi2Terminate``)
    and something they depend on changed since the last call (a step, an input
    declared as direct feedthrough, a parameter in initialization mode). So
    between two changes it runs once, and ``step`` may reuse what it computed.
``on_inputs_changed(names)``
    Refuse a non-finite value of the inputs just set, at once (state step complete
    only). Default: nothing. The values the FMU's binary holds are finite (it holds
    no other), so they are set without this check.
``step(current_time, step_size)``
    Advance the core over one communication step with the inputs held.
``check_parameters(values)`` (a static method)
    The validator: what ``min``/``max`` cannot say (strict bounds, sets of
    strings, relations between parameters). Returns :class:`ParameterProblem`\\ s.

Parameters are checked by :func:`~flexlink.fmus.table.parameter_problems`, a
pure function of a variable table (or an fmpy model description's variables),
the values and the validator: a master can check a whole system with it before
instantiating anything. The table (:mod:`.table`), the state machine
(:mod:`.lifecycle`) and what a table implies per class, with the plans that make
the per-step reads and writes cheap (:mod:`.layout`), have their own modules; this
one re-exports what a slave needs.
"""

from __future__ import annotations

import _thread
import math
import sys
import weakref
from typing import ClassVar
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Fmi2Slave
from pythonfmu.enums import Fmi2Causality, Fmi2Status, Fmi2Variability
from pythonfmu.variables import Boolean, Integer, Real, String

from .lifecycle import (
    ALLOWED_STATES,
    CALLS_IN,
    FMI_METHODS,
    FmuError,
    State,
    fmi_call,
    placeholders,
)
from .machine import TableMachine
from .table import (
    ParameterProblem,
    Validator,
    Variable,
    number_text,
    parameter_problems,
    strictly_above,
    strictly_below,
)
from .typed_access import getter_of, setter_of

__all__ = [
    "ALLOWED_STATES",
    "FmuError",
    "ParameterProblem",
    "State",
    "TableSlave",
    "Validator",
    "Variable",
    "number_text",
    "parameter_problems",
    "pin_module_globals",
    "strictly_above",
    "strictly_below",
]

_PINNED: list[dict] = []
#: The slave each thread made last, for the FMU's binary to take (``status_shim.c``,
#: ``attach``): thread id -> weak reference. Shared by every FMU in the process
#: (each has its own copy of this module); the binary removes the entry it takes.
_NEW_SLAVES: dict[int, weakref.ref] = sys.__dict__.setdefault("_flexlink_fmu_ports", {})


def pin_module_globals(namespace: dict) -> None:
    """Keep an FMU entry script's globals alive across instantiations.

    pythonfmu's runtime re-executes the entry script at every ``fmi2Instantiate``
    and then releases a *borrowed* reference to the module's ``__dict__``; a
    script that only imports its slave class (ours) would lose its namespace at
    the second instance. One extra reference per execution balances it.
    """
    _PINNED.append(namespace)


# ---------------------------------------------------------------- layout
_PYTHONFMU_CLASS = {"Real": Real, "Integer": Integer, "Boolean": Boolean, "String": String}


class TableSlave(TableMachine, Fmi2Slave):
    """Base class of the flexlink slaves: the table, the state machine, the guard.

    Subclasses set ``VARIABLES`` and ``description``, and implement the hooks
    (see the module docstring): :meth:`build_core`, :meth:`refresh_outputs`,
    :meth:`step`, optionally :meth:`on_inputs_changed` and
    :meth:`check_parameters`. Inputs, outputs and parameters are plain attributes
    named after the variables; an output may also be a property (computed only
    when read). Per-run attributes are made by the hooks, never in ``__init__``
    (``fmi2Reset`` drops them all). What does not depend on the standard is
    :class:`~flexlink.fmus.machine.TableMachine`'s.
    """

    #: Log categories (pythonfmu's ``log`` files each message under one of them).
    log_categories: ClassVar[dict[str, str]] = {
        "logStatusWarning": "Log messages with fmi2Warning status.",
        "logStatusError": "Log messages with fmi2Error status.",
        "logStatusFatal": "Log messages with fmi2Fatal status.",
        "logAll": "Log all messages.",
    }
    _ALLOWED = ALLOWED_STATES
    _CALLS_IN = CALLS_IN
    _FMI_METHODS = FMI_METHODS
    _ERROR_STATUS = Fmi2Status.error
    _STATE_LABELS = {s: s.value for s in State}
    _SET_STATE_CALL = "fmi2SetFMUstate"

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        cls._table_subclass()

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        # What pythonfmu made is the instance's identity, not FMU state: the
        # registered variables (getters bound to this instance), the log_queue
        # the runtime holds, the name. Everything else is made by _restart and
        # the hooks, and dropped by the next _restart.
        self._identity = frozenset(self.__dict__) | {"_identity"}
        for var in self.VARIABLES:
            self.register_variable(_PYTHONFMU_CLASS[var.type](
                var.name,
                causality=Fmi2Causality[var.causality],
                variability=Fmi2Variability[var.resolved_variability],
                initial=None,
                description=var.description,
                start=var.start if var.causality in ("parameter", "input") else None,
            ))
        self._restart()
        _NEW_SLAVES[_thread.get_ident()] = weakref.ref(self)

    # ------------------------------------------------------ life cycle
    setup_experiment = fmi_call("fmi2SetupExperiment")(TableMachine._setup_body)
    enter_initialization_mode = fmi_call("fmi2EnterInitializationMode")(
        TableMachine._enter_initialization_body)
    exit_initialization_mode = fmi_call("fmi2ExitInitializationMode")(
        TableMachine._exit_initialization_body)
    do_step = fmi_call("fmi2DoStep")(TableMachine._do_step_body)
    terminate = fmi_call("fmi2Terminate")(TableMachine._terminate_body)
    reset = fmi_call("fmi2Reset")(TableMachine._reset_body)

    # The entry points of the four types, made by getter_of and setter_of.
    get_real = fmi_call("fmi2GetReal", placeholders(math.nan))(getter_of("Real", float))
    get_integer = fmi_call("fmi2GetInteger", placeholders(0))(getter_of("Integer", int))
    get_boolean = fmi_call("fmi2GetBoolean", placeholders(False))(getter_of("Boolean", bool))
    get_string = fmi_call("fmi2GetString", placeholders(""))(getter_of("String", str))
    set_real = fmi_call("fmi2SetReal")(setter_of("Real", float))
    set_integer = fmi_call("fmi2SetInteger")(setter_of("Integer", int))
    set_boolean = fmi_call("fmi2SetBoolean")(setter_of("Boolean", bool))
    set_string = fmi_call("fmi2SetString")(setter_of("String", str))
    # what the binary's fast path calls (TableMachine._fast_get, _fast_step)
    _get_reals, _set_reals, _step_entry = get_real, set_real, do_step

    # ------------------------------------------------------------ FMU state
    _get_fmu_state = fmi_call("fmi2GetFMUstate", lambda args: {})(TableMachine._get_state_body)
    _set_fmu_state = fmi_call("fmi2SetFMUstate")(TableMachine._set_state_body)

    # ------------------------------------------------------------- build time
    def to_xml(self, model_options: dict | None = None) -> Element:
        """A placeholder for pythonfmu's builder, which calls this once at build time.

        :mod:`flexlink.fmus.build` replaces it by the model description written
        from ``VARIABLES`` (pythonfmu's own writer reads start values through
        ``fmi2Get*``, which the state machine refuses before initialization).
        """
        root = Element("fmiModelDescription", {"fmiVersion": "2.0", "modelName": self.modelName})
        SubElement(root, "CoSimulation", {"modelIdentifier": self.modelName})
        return root


def _name_entry_points(cls: type, methods: dict[str, str]) -> None:
    """Give the entry points made from :class:`TableMachine`'s bodies their own names."""
    for name in methods:
        entry = cls.__dict__.get(name)
        if entry is not None and getattr(entry, "fmi_call", None):
            entry.__name__ = name
            entry.__qualname__ = f"{cls.__name__}.{name}"


_name_entry_points(TableSlave, FMI_METHODS)
