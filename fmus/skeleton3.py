"""The FMI 3.0 skeleton: the same table, state machine and hooks on pythonfmu3's ``Fmi3Slave``.

An FMI 3.0 FMU of flexlink carries the same slave modules as its FMI 2.0 twin
(the same ``VARIABLES``, the same hooks, the same cores); only its
``fmus/skeleton.py`` is this module (:mod:`flexlink.fmus.build` vendors it under
that name), so ``from ..skeleton import TableSlave`` gives the slaves this
:class:`TableSlave`. It exports what :mod:`flexlink.fmus.skeleton` exports.

The behaviour is :class:`~flexlink.fmus.machine.TableMachine`'s; here are FMI
3.0's names for it: the calls of the table :data:`ALLOWED_STATES` (step complete
is FMI 3.0's *step mode*), the types (``Float64`` for ``Real``, ``Int32`` for
``Integer``), ``fmi3Error`` for a refused or failed call. pythonfmu3's runtime
reads a failed ``fmi3DoStep`` from the status of what ``do_step`` returns; it
answers other calls that logged an error with ``fmi3OK``, which the FMU's binary
turns into ``fmi3Error`` (``status_shim3.c``, which also takes the fast path of
:class:`~flexlink.fmus.machine.TableMachine`, as the FMI 2.0 binary does).

pythonfmu3's runtime imports the entry script as a module once per process (not
once per instance, as pythonfmu does), so nothing needs pinning;
:func:`pin_module_globals` is here for the same entry scripts.
"""

from __future__ import annotations

import _thread
import math
import sys
import weakref
from typing import ClassVar
from xml.etree.ElementTree import Element, SubElement

from pythonfmu3 import Fmi3Slave
from pythonfmu3.enums import Fmi3Causality, Fmi3Status, Fmi3Variability
from pythonfmu3.fmi3slave import Fmi3StepResult
from pythonfmu3.variables import Boolean, Float64, Int32, String

from .layout import INDEPENDENT_3
from .lifecycle import (
    ALLOWED_STATES_3,
    CALLS_IN_3,
    FMI3_METHODS,
    STATE_LABELS_3,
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

#: The FMI 3.0 table of the states in which each call is allowed.
ALLOWED_STATES = ALLOWED_STATES_3
#: The FMI 3.0 type of each table type.
TYPE_NAMES = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String"}
_PYTHONFMU3_CLASS = {"Real": Float64, "Integer": Int32, "Boolean": Boolean, "String": String}
_PINNED: list[dict] = []
#: As in :mod:`flexlink.fmus.skeleton`: the slave each thread made last, for the binary.
_NEW_SLAVES: dict[int, weakref.ref] = sys.__dict__.setdefault("_flexlink_fmu_ports", {})
#: What a refused or failed fmi3DoStep returns: pythonfmu3 answers its status.
_STEP_ERROR = Fmi3StepResult(status=Fmi3Status.error)


def pin_module_globals(namespace: dict) -> None:
    """Keep an entry script's globals alive (harmless under pythonfmu3, see above)."""
    _PINNED.append(namespace)


def _no_variables_of(type_name: str):
    """The body of a getter or setter of a type no table has (Int64, UInt64)."""

    def refuse(self, vrs, values=None):
        vrs = list(vrs)
        raise FmuError(self._layout.wrong_type(type_name, vrs[0] if vrs else -1,
                                               None if values is None else repr(list(values))))

    return refuse


class TableSlave(TableMachine, Fmi3Slave):
    """Base class of the flexlink slaves in an FMI 3.0 FMU (see the module docstring)."""

    log_categories: ClassVar[dict[str, str]] = {
        "logStatusWarning": "Log messages with fmi3Warning status.",
        "logStatusError": "Log messages with fmi3Error status.",
        "logStatusFatal": "Log messages with fmi3Fatal status.",
        "logAll": "Log all messages.",
    }
    _ALLOWED = ALLOWED_STATES_3
    _CALLS_IN = CALLS_IN_3
    _FMI_METHODS = FMI3_METHODS
    _ERROR_STATUS = Fmi3Status.error
    _STATE_LABELS = STATE_LABELS_3
    _SET_STATE_CALL = "fmi3SetFMUState"
    _TYPE_NAMES = TYPE_NAMES
    _CALL_PREFIX = "fmi3"
    _INDEPENDENT = INDEPENDENT_3

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        cls._table_subclass()

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        # pythonfmu3 sets these per instance; the class's are the FMU's
        for name in ("description", "author", "license"):
            self.__dict__.pop(name, None)
        self._identity = frozenset(self.__dict__) | {"_identity"}
        for var in self.VARIABLES:
            self.register_variable(_PYTHONFMU3_CLASS[var.type](
                var.name,
                causality=Fmi3Causality[var.causality],
                variability=Fmi3Variability[var.resolved_variability],
                description=var.description,
                start=var.start if var.causality in ("parameter", "input") else None,
            ))
        self._restart()
        _NEW_SLAVES[_thread.get_ident()] = weakref.ref(self)

    # ------------------------------------------------------ life cycle
    enter_initialization_mode = fmi_call("fmi3EnterInitializationMode")(
        TableMachine._enter_initialization_body)
    exit_initialization_mode = fmi_call("fmi3ExitInitializationMode")(
        TableMachine._exit_initialization_body)
    do_step = fmi_call("fmi3DoStep", lambda args: _STEP_ERROR)(TableMachine._do_step_body)
    terminate = fmi_call("fmi3Terminate")(TableMachine._terminate_body)
    reset = fmi_call("fmi3Reset")(TableMachine._reset_body)

    get_float64 = fmi_call("fmi3GetFloat64", placeholders(math.nan))(getter_of("Real", float))
    get_int32 = fmi_call("fmi3GetInt32", placeholders(0))(getter_of("Integer", int))
    get_boolean = fmi_call("fmi3GetBoolean", placeholders(False))(getter_of("Boolean", bool))
    get_string = fmi_call("fmi3GetString", placeholders(""))(getter_of("String", str))
    set_float64 = fmi_call("fmi3SetFloat64")(setter_of("Real", float))
    set_int32 = fmi_call("fmi3SetInt32")(setter_of("Integer", int))
    set_boolean = fmi_call("fmi3SetBoolean")(setter_of("Boolean", bool))
    set_string = fmi_call("fmi3SetString")(setter_of("String", str))
    get_int64 = fmi_call("fmi3GetInt64", placeholders(0))(_no_variables_of("Int64"))
    get_uint64 = fmi_call("fmi3GetUInt64", placeholders(0))(_no_variables_of("UInt64"))
    set_int64 = fmi_call("fmi3SetInt64")(_no_variables_of("Int64"))
    set_uint64 = fmi_call("fmi3SetUInt64")(_no_variables_of("UInt64"))
    _get_reals, _set_reals, _step_entry = get_float64, set_float64, do_step

    # ------------------------------------------------------------ FMU state
    _get_fmu_state = fmi_call("fmi3GetFMUState", lambda args: {})(TableMachine._get_state_body)
    _set_fmu_state = fmi_call("fmi3SetFMUState")(TableMachine._set_state_body)

    # ------------------------------------------------------------- build time
    def to_xml(self, model_options: dict | None = None) -> Element:
        """A placeholder for pythonfmu3's builder (the model description is
        :func:`flexlink.fmus.build.model_description_xml`'s, written from the table)."""
        root = Element("fmiModelDescription", {"fmiVersion": "3.0", "modelName": self.modelName})
        SubElement(root, "CoSimulation", {"modelIdentifier": self.modelName})
        return root


for _name in FMI3_METHODS:
    _entry = TableSlave.__dict__.get(_name)
    if _entry is not None and getattr(_entry, "fmi_call", None):
        _entry.__name__ = _name
        _entry.__qualname__ = f"TableSlave.{_name}"
