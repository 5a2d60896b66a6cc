"""What a flexlink slave does whatever FMI standard it serves: table, state machine, hooks.

:class:`TableMachine` holds the behaviour that :class:`flexlink.fmus.skeleton.TableSlave`
(FMI 2.0, on pythonfmu's ``Fmi2Slave``) and the FMI 3.0 skeleton
(``flexlink.fmus.skeleton3``, on pythonfmu3's ``Fmi3Slave``) share: the life
cycle (the bodies of the calls, without their guard), the lazy outputs, the fast
path of the FMU's binary, the FMU state. A binding names its standard's calls
(its table of allowed states, its error status, the label of each state) and
wraps the bodies in the guard (:func:`~flexlink.fmus.lifecycle.fmi_call`) under
its standard's call names: one behaviour, two sets of entry points.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

from .layout import Layout
from .lifecycle import FmuError, State
from .table import ParameterProblem, Variable, parameter_problems

__all__ = ["TableMachine", "STATE_CLASS"]

_I, _M, _S, _T, _E = State

#: Key of the class that made a state (a state restores only into its own FMU).
STATE_CLASS = "__fmu_class__"


class TableMachine:
    """The standard-neutral part of a flexlink slave (see the module docstring).

    A binding sets :attr:`_ALLOWED` and :attr:`_CALLS_IN` (its standard's table of
    allowed states, by call name), :attr:`_ERROR_STATUS` (what :meth:`log` files an
    error under), :attr:`_STATE_LABELS` (the standard's name of each state) and
    :attr:`_SET_STATE_CALL`, and calls :meth:`_table_subclass` from its
    ``__init_subclass__`` and :meth:`_restart` at the end of its ``__init__``.
    """

    VARIABLES: ClassVar[tuple[Variable, ...]] = ()
    author = "flexlink"
    license = "MIT"
    #: <CoSimulation> capability flags written to the model description (FMI 2.0
    #: names; the FMI 3.0 writer maps them). Each is a claim that ``flexlink fmus
    #: check`` tests (tests/test_compliance.py).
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
    #: The numeric core (made by build_core).
    core: Any = None
    #: ``(value references, getter)`` of the Real list the binary reads at every step.
    _fast_read: tuple | None = None
    #: ``(value references, names, feedthrough)`` of the Real inputs it sets at every step.
    _fast_write: tuple | None = None
    _layout: ClassVar[Layout]
    # set by the binding
    _ALLOWED: ClassVar[dict[str, frozenset[State]]]
    _CALLS_IN: ClassVar[dict[State, frozenset[str]]]
    _FMI_METHODS: ClassVar[dict[str, str]]
    _ERROR_STATUS: ClassVar[Any]
    _STATE_LABELS: ClassVar[dict[State, str]]
    _SET_STATE_CALL: ClassVar[str]
    #: per FMI type of the table: the standard's name of the type (in messages)
    _TYPE_NAMES: ClassVar[dict[str, str] | None] = None
    #: the standard's prefix of the call names (in messages)
    _CALL_PREFIX: ClassVar[str] = "fmi2"
    #: the independent variable the model description declares (read as ``time``), if any
    _INDEPENDENT: ClassVar[str | None] = None

    @classmethod
    def _table_subclass(cls) -> None:
        overridden = sorted(m for m in (*cls._FMI_METHODS, "__init__") if m in cls.__dict__)
        if overridden:
            raise TypeError(f"{cls.__name__} overrides {overridden}: a slave implements the "
                            "hooks (build_core, refresh_outputs, on_inputs_changed, step) and "
                            "makes its per-run attributes there (a reset drops them)")
        if cls.VARIABLES:
            cls._layout = Layout(cls, cls.VARIABLES, cls._CALL_PREFIX, cls._TYPE_NAMES,
                                 cls._INDEPENDENT)
            problems = cls.parameter_problems()
            if problems:
                raise TypeError(f"{cls.__name__}: the start values are not valid parameters: "
                                + "; ".join(map(str, problems)))

    # ----------------------------------------------------------- the hooks
    def build_core(self) -> None:
        """Build the numeric core from the parameters (raise :class:`FmuError`)."""
        raise NotImplementedError

    def refresh_outputs(self) -> None:
        """Write the outputs at the current communication point from the core."""
        raise NotImplementedError

    def on_inputs_changed(self, names: Sequence[str]) -> None:
        """Refuse a non-finite value of the inputs ``names`` just set, after initialization
        (raise FmuError). Not called for the finite values the binary held."""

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
        """Where the instance is in the state machine."""
        return self._state

    @property
    def failed(self) -> bool:
        """Whether a call answered an error (until reset or a state is restored)."""
        return self._state is State.ERROR

    def _enter(self, state: State) -> None:
        self._state = state
        self._calls = self._CALLS_IN[state]
        self._settable = self._layout.settable[state]

    def _fail(self, call: str, exc: BaseException) -> None:
        # A bad value says what it is; anything else (a bug) also says what it was.
        text = str(exc) if isinstance(exc, (ValueError, ArithmeticError)) else (
            f"{type(exc).__name__} in {call}: {exc}")
        self.log(f"{self.instance_name} at t = {self.time:.9g} s: {text}", self._ERROR_STATUS)
        self._enter(State.ERROR)

    def _refuse(self, call: str) -> None:
        labels = self._STATE_LABELS
        allowed = ", ".join(labels[s] for s in State if s in self._ALLOWED[call])
        hint = (": the instance failed earlier (restore an FMU state, reset or free it)"
                if self._state is State.ERROR else f" (only in: {allowed})")
        self.log(f"{self.instance_name} at t = {self.time:.9g} s: {call} is not allowed in "
                 f"state '{labels[self._state]}'{hint}", self._ERROR_STATUS)
        self._enter(State.ERROR)

    def _restart(self) -> None:
        """The instance as instantiation made it: start values, no core, no run state."""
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
            # values (leaving initialization mode then reports every problem).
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

    # ------------------------------------------------------ life cycle bodies
    # The binding wraps each in the guard under its standard's call name.
    def _setup_body(self, start_time: float, stop_time=None, tolerance=None) -> bool:
        self.time = float(start_time)
        return True

    def _enter_initialization_body(self) -> bool:
        self._enter(State.INITIALIZATION_MODE)
        return True

    def _exit_initialization_body(self) -> bool:
        problems = self.parameter_problems(self._parameter_values())
        if problems:
            raise FmuError(f"{len(problems)} invalid parameter(s): "
                           + "; ".join(map(str, problems)))
        self.build_core()
        self.refresh_outputs()
        self._stale = False
        self._enter(State.STEP_COMPLETE)
        return True

    def _do_step_body(self, current_time: float, step_size: float) -> bool:
        if not (math.isfinite(step_size) and step_size > 0.0):
            raise FmuError(f"communication step size = {step_size!r}: must be finite and > 0")
        # One sum for the common case: it is finite only if every input is (a sum that
        # overflows is checked input by input, and passes).
        if not math.isfinite(sum(self._layout.read_real_inputs(self))):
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

    def _terminate_body(self) -> bool:
        if self._stale:  # the final values stay readable
            self.refresh_outputs()
            self._stale = False
        self._enter(State.TERMINATED)
        return True

    def _reset_body(self) -> bool:
        """Back to the state after instantiation, start values restored.

        (Through FMI, pythonfmu's runtime answers a reset with a new slave object;
        this is the same for a caller that drives the slave directly.)
        """
        self._restart()
        return True

    # ----------------------------------------------- the binary's fast path
    # The FMU's binary calls these instead of pythonfmu's runtime once it has the
    # instance (``status_shim.c``): the same guarded methods, fewer crossings.
    @property
    def _fast_inputs(self) -> list[int]:
        """Value references whose Real/Float64 set the binary may hold until the next call."""
        return self._layout.real_input_vrs

    def _fast_get(self, vrs: list[int] | None, values: list[float] | None,
                  out_vrs: list[int] | None) -> list[float] | tuple | None:
        """The Real set held by the binary, then the Real get of ``out_vrs`` (a list, or
        for the list read at every step the outputs' tuple itself: the binary reads each
        with ``PyFloat_AsDouble``, and the outputs are floats)."""
        if vrs is not None:
            self._set_held(vrs, values)
        if out_vrs is None:
            return None
        known = self._fast_read
        if known is not None and self._state is _S and known[0] == out_vrs:
            # the list read at every step: its plan, without the per-call checks
            try:
                if self._stale:
                    self.refresh_outputs()
                    self._stale = False
                return known[1](self)
            except BaseException as exc:  # noqa: BLE001 - the guard's, as in fmi_call
                self._fail(self._get_reals.fmi_call, exc)
                return [math.nan] * len(out_vrs)
        result = self._get_reals(out_vrs)
        getter = self._layout.get_plans["Real"].get(tuple(out_vrs))
        if getter is not None:  # a valid list: the next get of it takes the short way
            self._fast_read = (list(out_vrs), getter)
        return result

    def _fast_step(self, vrs: list[int] | None, values: list[float] | None,
                   current_time: float, step_size: float) -> bool:
        """The Real set held by the binary, then the step."""
        if vrs is not None:
            self._set_held(vrs, values)
        return self._step_entry(current_time, step_size)

    def _set_held(self, vrs: list[int], values: list[float]) -> None:
        """The Real (FMI 3.0: Float64) set of the values the binary held (Python floats it
        made).

        The list of inputs a master sets at every step is checked once, by the guarded
        call; after that, in step complete, it is set as that call sets it (the
        outputs stale if one of them is direct feedthrough) without the guard's
        lookups and conversions, and without ``on_inputs_changed``: the binary holds
        only finite values (``can_hold``), which that check passes."""
        known = self._fast_write
        if known is not None and self._state is _S and known[0] == vrs:
            try:  # (a signal may arrive here too: nothing crosses the FMI boundary)
                self.__dict__.update(zip(known[1], values))  # noqa: B905 - lengths checked
                if known[2]:
                    self._stale = True
            except BaseException as exc:  # noqa: BLE001 - the guard's, as in fmi_call
                self._fail(self._set_reals.fmi_call, exc)
            return
        self._set_reals(vrs, values)
        plan = self._layout.set_plans["Real"].get(tuple(vrs))
        if plan is not None and plan.inputs_only and len(plan.names) == len(values):
            self._fast_write = (list(vrs), list(plan.names), plan.feedthrough)

    # -------------------------------------------------------- variables
    def _not_settable(self, type_name: str, vr: int, name: str | None, value: Any) -> None:
        if name is None:
            raise FmuError(self._layout.wrong_type(type_name, vr, repr(value)))
        if name in self._layout.parameters:
            raise FmuError(f"parameter {name} is fixed after initialization "
                           f"(tried to set {value!r})")
        if name == self._layout.independent:
            raise FmuError(f"{name} is the independent variable: the importer gives it as the "
                           f"start time and the communication points, it cannot be set "
                           f"(tried {value!r})")
        raise FmuError(f"{name} is an output: it cannot be set (tried {value!r})")

    # ------------------------------------------------------------ FMU state
    def _run_state(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k not in self._identity}

    def _get_state_body(self) -> dict:
        """Get the FMU state: a deep copy of everything the instance holds.

        That is every variable, the time, the life-cycle state, and the numeric
        core with its numpy arrays, integrator state and caches (the plant's
        state vector and stepper, the controllers' Phi, w and last evaluation,
        the observer's estimate and prediction). pythonfmu keeps the returned
        object as the FMU state until it is freed. Costs only here: the step is
        untouched.
        """
        state = copy.deepcopy(self._run_state())
        state[STATE_CLASS] = type(self)
        return state

    def _set_state_body(self, state: dict) -> None:
        """Restore a state from :meth:`_get_state_body`.

        The state is copied again, so it can be restored any number of times, and
        attributes made after it was taken are dropped (the instance is exactly
        as it was, including its life-cycle state: FMI lets a master restart from
        a state after an error).
        """
        if not isinstance(state, dict) or state.get(STATE_CLASS) is not type(self):
            raise FmuError(f"{self._SET_STATE_CALL}: not a state of this FMU")
        restored = copy.deepcopy({k: v for k, v in state.items() if k != STATE_CLASS})
        for name in [k for k in self._run_state() if k not in restored]:
            delattr(self, name)
        self.__dict__.update(restored)
