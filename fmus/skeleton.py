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
    Check inputs just set (state step complete only), e.g. refuse a non-finite
    value at once. Default: nothing.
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
import copy
import math
import sys
import weakref
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Fmi2Slave
from pythonfmu.enums import Fmi2Causality, Fmi2Status, Fmi2Variability
from pythonfmu.variables import Boolean, Integer, Real, String

from .layout import Layout
from .lifecycle import (
    ALLOWED_STATES,
    CALLS_IN,
    FMI_METHODS,
    FmuError,
    State,
    fmi_call,
    placeholders,
)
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

_I, _M, _S, _T, _E = State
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


#: Key of the class that made a state (a state restores only into its own FMU).
_STATE_CLASS = "__fmu_class__"


class TableSlave(Fmi2Slave):
    """Base class of the flexlink slaves: the table, the state machine, the guard.

    Subclasses set ``VARIABLES`` and ``description``, and implement the hooks
    (see the module docstring): :meth:`build_core`, :meth:`refresh_outputs`,
    :meth:`step`, optionally :meth:`on_inputs_changed` and
    :meth:`check_parameters`. Inputs, outputs and parameters are plain attributes
    named after the variables; an output may also be a property (computed only
    when read). Per-run attributes are made by the hooks, never in ``__init__``
    (``fmi2Reset`` drops them all).
    """

    VARIABLES: ClassVar[tuple[Variable, ...]] = ()
    author = "flexlink"
    license = "MIT"
    #: <CoSimulation> capability flags written to the model description. Each is a
    #: claim that ``flexlink fmus check`` tests (tests/test_compliance.py).
    CO_SIMULATION_FLAGS: ClassVar[dict[str, bool | int]] = {
        # the FMU runs Python code: the host needs a CPython with numpy and scipy.
        "needsExecutionTool": True,
        # every core takes the step size of each doStep (the plant's ETDRK4
        # caches its matrices per step, the observer its gain per step, the
        # controllers' boundary layer is advanced exactly over any step).
        "canHandleVariableCommunicationStepSize": True,
        "canInterpolateInputs": False,  # inputs are held over the step
        "maxOutputDerivativeOrder": 0,
        "canRunAsynchronuously": False,
        # vendored packages unique per FMU and source hash; no globals.
        "canBeInstantiatedOnlyOncePerProcess": False,
        "canNotUseMemoryManagementFunctions": True,
        # _get_fmu_state deep-copies all internal state (cores, numpy arrays,
        # integrator state); rollback is tested.
        "canGetAndSetFMUstate": True,
        # the state holds Python objects: no byte serialisation.
        "canSerializeFMUstate": False,
        "providesDirectionalDerivative": False,
    }
    #: <DefaultExperiment> of the model description (the paper's runs).
    DEFAULT_EXPERIMENT: ClassVar[dict[str, float]] = {
        "startTime": 0.0, "stopTime": 5.0, "stepSize": 1e-3}
    #: Log categories (pythonfmu's ``log`` files each message under one of them).
    log_categories: ClassVar[dict[str, str]] = {
        "logStatusWarning": "Log messages with fmi2Warning status.",
        "logStatusError": "Log messages with fmi2Error status.",
        "logStatusFatal": "Log messages with fmi2Fatal status.",
        "logAll": "Log all messages.",
    }
    #: The numeric core (made by build_core).
    core: Any = None
    _layout: ClassVar[Layout]

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        overridden = sorted(m for m in (*FMI_METHODS, "__init__") if m in cls.__dict__)
        if overridden:
            raise TypeError(f"{cls.__name__} overrides {overridden}: a slave implements the "
                            "hooks (build_core, refresh_outputs, on_inputs_changed, step) and "
                            "makes its per-run attributes there (fmi2Reset drops them)")
        if cls.VARIABLES:
            cls._layout = Layout(cls, cls.VARIABLES)
            problems = cls.parameter_problems()
            if problems:
                raise TypeError(f"{cls.__name__}: the start values are not valid parameters: "
                                + "; ".join(map(str, problems)))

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

    # ----------------------------------------------------------- the hooks
    def build_core(self) -> None:
        """Build the numeric core from the parameters (raise :class:`FmuError`)."""
        raise NotImplementedError

    def refresh_outputs(self) -> None:
        """Write the outputs at the current communication point from the core."""
        raise NotImplementedError

    def on_inputs_changed(self, names: Sequence[str]) -> None:
        """Check the inputs ``names`` just set, after initialization (raise FmuError)."""

    def step(self, current_time: float, step_size: float) -> None:
        """Advance the core over one communication step with the inputs held."""
        raise NotImplementedError

    @staticmethod
    def check_parameters(values: Mapping[str, Any]) -> list[ParameterProblem]:
        """The validator: problems of ``values`` that min/max cannot say."""
        return []

    @classmethod
    def parameter_problems(cls, values: Mapping[str, Any] | None = None
                           ) -> list[ParameterProblem]:
        """:func:`parameter_problems` of this FMU's table and validator (no instance)."""
        return parameter_problems(cls.VARIABLES, values, cls.check_parameters)

    # ------------------------------------------------------------- status
    @property
    def state(self) -> State:
        """Where the instance is in the FMI 2.0 state machine."""
        return self._state

    @property
    def failed(self) -> bool:
        """Whether a call answered ``fmi2Error`` (until reset or a state is restored)."""
        return self._state is State.ERROR

    def _enter(self, state: State) -> None:
        self._state = state
        self._calls = CALLS_IN[state]
        self._settable = self._layout.settable[state]

    def _fail(self, call: str, exc: BaseException) -> None:
        # A bad value says what it is; anything else (a bug) also says what it was.
        text = str(exc) if isinstance(exc, (ValueError, ArithmeticError)) else (
            f"{type(exc).__name__} in {call}: {exc}")
        self.log(f"{self.instance_name} at t = {self.time:.9g} s: {text}", Fmi2Status.error)
        self._enter(State.ERROR)

    def _refuse(self, call: str) -> None:
        allowed = ", ".join(s.value for s in State if s in ALLOWED_STATES[call])
        hint = (": the instance failed earlier (restore an FMU state, reset or free it)"
                if self._state is State.ERROR else f" (only in: {allowed})")
        self.log(f"{self.instance_name} at t = {self.time:.9g} s: {call} is not allowed in "
                 f"state '{self._state.value}'{hint}", Fmi2Status.error)
        self._enter(State.ERROR)

    def _restart(self) -> None:
        """The instance as ``fmi2Instantiate`` made it: start values, no core, no run state."""
        for name in [k for k in self.__dict__ if k not in self._identity]:
            delattr(self, name)
        for name, start in self._layout.starts:
            setattr(self, name, start)
        self.time = 0.0
        self._stale = True  # outputs not computed for the current values
        self._enter(State.INSTANTIATED)

    # ------------------------------------------------------------ outputs
    def _outputs_needed(self) -> None:
        if self._state is _S:
            self.refresh_outputs()
        elif self._state is _M:
            # The parameters may still change: outputs from a core built for the
            # current values; while they are invalid the outputs keep their last
            # values (fmi2ExitInitializationMode then reports every problem).
            if self.parameter_problems(self._parameter_values()):
                return
            try:
                self.build_core()
                self.refresh_outputs()
            except (ValueError, ArithmeticError):
                return
        else:
            return  # terminated or failed: the last values, computed nothing
        self._stale = False

    def _parameter_values(self) -> dict[str, Any]:
        return {name: getattr(self, name) for name in self._layout.parameters}

    # ------------------------------------------------------ life cycle
    @fmi_call("fmi2SetupExperiment")
    def setup_experiment(self, start_time: float, stop_time, tolerance) -> bool:
        self.time = float(start_time)
        return True

    @fmi_call("fmi2EnterInitializationMode")
    def enter_initialization_mode(self) -> bool:
        self._enter(State.INITIALIZATION_MODE)
        return True

    @fmi_call("fmi2ExitInitializationMode")
    def exit_initialization_mode(self) -> bool:
        problems = self.parameter_problems(self._parameter_values())
        if problems:
            raise FmuError(f"{len(problems)} invalid parameter(s): "
                           + "; ".join(map(str, problems)))
        self.build_core()
        self.refresh_outputs()
        self._stale = False
        self._enter(State.STEP_COMPLETE)
        return True

    @fmi_call("fmi2DoStep")
    def do_step(self, current_time: float, step_size: float) -> bool:
        if not (math.isfinite(step_size) and step_size > 0.0):
            raise FmuError(f"communication step size = {step_size!r}: must be finite and > 0")
        if not all(map(math.isfinite, self._layout.read_real_inputs(self))):
            for name in self._layout.real_inputs:
                value = getattr(self, name)
                if not math.isfinite(value):
                    raise FmuError(f"input {name} = {value!r}: must be finite")
        if self._stale:  # the outputs at t_k first: step may use them
            self.refresh_outputs()
        self.step(current_time, step_size)
        self.time = current_time + step_size
        self._stale = True
        return True

    @fmi_call("fmi2Terminate")
    def terminate(self) -> bool:
        if self._stale:  # the final values stay readable
            self.refresh_outputs()
            self._stale = False
        self._enter(State.TERMINATED)
        return True

    @fmi_call("fmi2Reset")
    def reset(self) -> bool:
        """Back to the state after instantiation, start values restored.

        (Through FMI, pythonfmu's runtime answers ``fmi2Reset`` with a new slave
        object; this is the same for a caller that drives the slave directly.)
        """
        self._restart()
        return True

    # ----------------------------------------------- the binary's fast path
    # The FMU's binary calls these instead of pythonfmu's runtime once it has the
    # instance (``status_shim.c``): the same guarded methods, fewer crossings.
    @property
    def _fast_inputs(self) -> list[int]:
        """Value references whose ``fmi2SetReal`` the binary may hold until the next call."""
        return self._layout.real_input_vrs

    def _fast_get(self, vrs: list[int] | None, values: list[float] | None,
                  out_vrs: list[int] | None) -> list[float] | None:
        """``fmi2SetReal(vrs, values)`` held by the binary, then ``fmi2GetReal(out_vrs)``."""
        if vrs is not None:
            self.set_real(vrs, values)
        return None if out_vrs is None else self.get_real(out_vrs)

    def _fast_step(self, vrs: list[int] | None, values: list[float] | None,
                   current_time: float, step_size: float) -> bool:
        """``fmi2SetReal(vrs, values)`` held by the binary, then ``fmi2DoStep``."""
        if vrs is not None:
            self.set_real(vrs, values)
        return self.do_step(current_time, step_size)

    # -------------------------------------------------------- variables
    def _not_settable(self, type_name: str, vr: int, name: str | None, value: Any) -> None:
        if name is None:
            raise FmuError(self._layout.wrong_type(type_name, vr, repr(value)))
        if name in self._layout.parameters:
            raise FmuError(f"parameter {name} is fixed after initialization "
                           f"(tried to set {value!r})")
        raise FmuError(f"{name} is an output: it cannot be set (tried {value!r})")

    # The entry points of the four types, made by getter_of and setter_of.
    get_real = fmi_call("fmi2GetReal", placeholders(math.nan))(getter_of("Real", float))
    get_integer = fmi_call("fmi2GetInteger", placeholders(0))(getter_of("Integer", int))
    get_boolean = fmi_call("fmi2GetBoolean", placeholders(False))(getter_of("Boolean", bool))
    get_string = fmi_call("fmi2GetString", placeholders(""))(getter_of("String", str))
    set_real = fmi_call("fmi2SetReal")(setter_of("Real", float))
    set_integer = fmi_call("fmi2SetInteger")(setter_of("Integer", int))
    set_boolean = fmi_call("fmi2SetBoolean")(setter_of("Boolean", bool))
    set_string = fmi_call("fmi2SetString")(setter_of("String", str))

    # ------------------------------------------------------------ FMU state
    def _run_state(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k not in self._identity}

    @fmi_call("fmi2GetFMUstate", lambda args: {})
    def _get_fmu_state(self) -> dict:
        """``fmi2GetFMUstate``: a deep copy of everything the instance holds.

        That is every variable, the time, the life-cycle state, and the numeric
        core with its numpy arrays, integrator state and caches (the plant's
        state vector and stepper, the controllers' Phi, w and last evaluation,
        the observer's estimate and prediction). pythonfmu keeps the returned
        object as the ``fmi2FMUstate`` until ``fmi2FreeFMUstate``. Costs only
        here: ``doStep`` is untouched.
        """
        state = copy.deepcopy(self._run_state())
        state[_STATE_CLASS] = type(self)
        return state

    @fmi_call("fmi2SetFMUstate")
    def _set_fmu_state(self, state: dict) -> None:
        """``fmi2SetFMUstate``: restore a state from :meth:`_get_fmu_state`.

        The state is copied again, so it can be restored any number of times, and
        attributes made after it was taken are dropped (the instance is exactly
        as it was, including its life-cycle state: FMI lets a master restart from
        a state after an ``fmi2Error``).
        """
        if not isinstance(state, dict) or state.get(_STATE_CLASS) is not type(self):
            raise FmuError("fmi2SetFMUstate: not a state of this FMU")
        restored = copy.deepcopy({k: v for k, v in state.items() if k != _STATE_CLASS})
        for name in [k for k in self._run_state() if k not in restored]:
            delattr(self, name)
        self.__dict__.update(restored)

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
