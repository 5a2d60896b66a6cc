"""The shared skeleton of flexlink's FMUs (one table of variables, thin slaves).

Every FMU declares its interface once, as a tuple of :class:`Variable`. From that
table :class:`TableSlave` registers the pythonfmu variables, and
:mod:`flexlink.fmus.build` writes the model description (units, descriptions,
``ModelStructure`` with the declared dependencies). A slave subclass only builds
its pure-numpy core from the parameters and, in ``do_step``, reads inputs, calls
the core and writes outputs.

Errors: the slave methods raise :class:`FmuError` for bad input; :func:`guarded`
turns any exception into a message logged with ``fmi2Error`` status that names
the instance, the time and the variable. An exception must never reach
pythonfmu's runtime (it answers ``fmi2Fatal`` and drops the instance); the FMU's
binary (``status_shim.c``) turns a call that logged an error into ``fmi2Error``.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any, ClassVar

from pythonfmu import Fmi2Slave
from pythonfmu.enums import Fmi2Causality, Fmi2Status, Fmi2Variability
from pythonfmu.variables import Boolean, Integer, Real, String

__all__ = ["Variable", "TableSlave", "FmuError", "guarded", "pin_module_globals"]

_PINNED: list[dict] = []


def pin_module_globals(namespace: dict) -> None:
    """Keep an FMU entry script's globals alive across instantiations.

    pythonfmu's runtime re-executes the entry script at every ``fmi2Instantiate``
    and then releases a *borrowed* reference to the module's ``__dict__``; a
    script that only imports its slave class (ours) would lose its namespace at
    the second instance. One extra reference per execution balances it.
    """
    _PINNED.append(namespace)

_TYPES = {"Real": Real, "Integer": Integer, "Boolean": Boolean, "String": String}

#: Instance attributes that are not FMU state: pythonfmu's bookkeeping (the
#: registered variables hold setters bound to this instance; the runtime keeps a
#: reference to ``log_queue``) and the identity of the instance.
_NOT_STATE = frozenset({"vars", "log_queue", "instance_name", "resources", "visible", "guid"})
#: Key of the class that made a state (a state restores only into its own FMU).
_STATE_CLASS = "__fmu_class__"


class FmuError(ValueError):
    """A bad input, parameter or step that the FMU reports as ``fmi2Error``."""


@dataclass(frozen=True)
class Variable:
    """One row of an FMU's variable table.

    Parameters
    ----------
    name : str
        Variable name in the model description (also the slave's attribute).
    causality : str
        ``"parameter"``, ``"input"``, ``"output"`` or ``"local"``.
    start : float, int, bool or str
        Start value (parameters, inputs) or the value before initialisation.
    description : str
        One line for the model description.
    unit : str, optional
        SI unit symbol, declared in ``UnitDefinitions``.
    type : str
        ``"Real"``, ``"Integer"``, ``"Boolean"`` or ``"String"``.
    variability : str, optional
        Defaults: ``fixed`` for parameters, ``continuous`` for Real inputs and
        outputs, ``discrete`` otherwise.
    depends_on : tuple of str, optional
        For outputs: the inputs the output depends on *directly* at the same
        communication point (direct feedthrough). ``()`` means none.
    """

    name: str
    causality: str
    start: Any
    description: str
    unit: str | None = None
    type: str = "Real"
    variability: str | None = None
    depends_on: tuple[str, ...] = field(default=())

    @property
    def resolved_variability(self) -> str:
        if self.variability is not None:
            return self.variability
        if self.causality == "parameter":
            return "fixed"
        return "continuous" if self.type == "Real" else "discrete"

    @property
    def initial(self) -> str | None:
        """FMI 2.0 ``initial`` attribute written to the model description."""
        if self.causality == "parameter":
            return "exact"
        if self.causality in ("output", "local"):
            return "calculated"
        return None


def guarded(method: Callable) -> Callable:
    """Turn any exception in a slave method into a logged error and ``False``.

    Every FMI entry point of a :class:`TableSlave` goes through this wrapper.
    After an error the instance refuses to step (FMI 2.0: the simulation cannot
    go on with an instance that returned ``fmi2Error``).
    """

    def wrapper(self: TableSlave, *args):
        try:
            return method(self, *args)
        except BaseException as exc:  # noqa: BLE001 - nothing may cross the FMI boundary
            # (pythonfmu answers fmi2Fatal and drops the instance; even a
            # KeyboardInterrupt raised in here must become an error status)
            self.failed = True
            where = f"t = {self.time:.9g} s"
            self.log(f"{self.instance_name} at {where}: {exc}", Fmi2Status.error)
            return False

    wrapper.__name__ = method.__name__
    wrapper.__doc__ = method.__doc__
    return wrapper


class TableSlave(Fmi2Slave):
    """Base class of the flexlink slaves: registers the variables of ``VARIABLES``.

    Subclasses set ``VARIABLES``, ``description`` and implement
    :meth:`build_core` (called when initialisation ends, with every parameter
    set) and :meth:`step` (one communication step). Inputs, outputs and
    parameters are plain attributes named after the variables.
    """

    VARIABLES: ClassVar[tuple[Variable, ...]] = ()
    author = "flexlink"
    license = "MIT"

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.time = 0.0
        self.failed = False
        self.initialised = False
        self._names: list[str] = []
        for var in self.VARIABLES:
            # An output may be a property computed on demand (read only when asked).
            if not isinstance(getattr(type(self), var.name, None), property):
                setattr(self, var.name, var.start)
            self._names.append(var.name)
            kind = _TYPES[var.type]
            variability = Fmi2Variability[var.resolved_variability]
            causality = Fmi2Causality[var.causality]
            initial = None
            self.register_variable(
                kind(
                    var.name,
                    causality=causality,
                    variability=variability,
                    initial=initial,
                    description=var.description,
                    start=var.start if var.causality in ("parameter", "input") else None,
                )
            )
        self._parameters = {v.name for v in self.VARIABLES if v.causality == "parameter"}
        self._inputs = tuple(v.name for v in self.VARIABLES if v.causality == "input")
        self._settable = self._parameters | set(self._inputs)
        self._index = {name: i for i, name in enumerate(self._names)}

    # ----------------------------------------------------------- to override
    def build_core(self) -> None:
        """Build the numeric core from the parameters (raise :class:`FmuError`)."""

    def refresh_outputs(self) -> None:
        """Write the outputs from the core (called once the core exists)."""

    def step(self, current_time: float, step_size: float) -> None:
        """Advance one communication step: read inputs, call the core, write outputs."""
        raise NotImplementedError

    # ------------------------------------------------------------- FMI calls
    @guarded
    def exit_initialization_mode(self):
        self.build_core()
        self.refresh_outputs()
        self.initialised = True
        return True

    @guarded
    def setup_experiment(self, start_time: float, stop_time, tolerance):
        self.time = float(start_time)
        return True

    @guarded
    def do_step(self, current_time: float, step_size: float) -> bool:
        if self.failed:
            raise FmuError("the instance failed earlier; reset or free it")
        if not (math.isfinite(step_size) and step_size > 0.0):
            raise FmuError(f"communication step size = {step_size!r}: must be finite and > 0")
        for name in self._inputs:
            value = getattr(self, name)
            if not math.isfinite(value):
                raise FmuError(f"input {name} = {value!r}: must be finite")
        self.step(current_time, step_size)
        self.time = current_time + step_size
        return True

    def _initial_outputs(self) -> None:
        # In initialisation mode the parameters may still change: rebuild the core
        # for each read; while they are invalid the outputs keep their last values
        # (fmi2ExitInitializationMode then reports the problem).
        try:
            self.build_core()
        except FmuError:
            return
        self.refresh_outputs()

    def get_real(self, vrs: Iterable[int]) -> list[float]:
        if not self.initialised:
            self._initial_outputs()
        names = self._names
        return [float(getattr(self, names[vr])) for vr in vrs]

    @guarded
    def set_real(self, vrs: Iterable[int], values: Iterable[float]) -> None:
        self._set(vrs, values, float)

    def get_integer(self, vrs: Iterable[int]) -> list[int]:
        names = self._names
        return [int(getattr(self, names[vr])) for vr in vrs]

    @guarded
    def set_integer(self, vrs: Iterable[int], values: Iterable[int]) -> None:
        self._set(vrs, values, int)

    def get_boolean(self, vrs: Iterable[int]) -> list[bool]:
        names = self._names
        return [bool(getattr(self, names[vr])) for vr in vrs]

    @guarded
    def set_boolean(self, vrs: Iterable[int], values: Iterable[bool]) -> None:
        self._set(vrs, values, bool)

    def get_string(self, vrs: Iterable[int]) -> list[str]:
        names = self._names
        return [str(getattr(self, names[vr])) for vr in vrs]

    @guarded
    def set_string(self, vrs: Iterable[int], values: Iterable[str]) -> None:
        self._set(vrs, values, str)

    # ------------------------------------------------------------ FMU state
    def _get_fmu_state(self) -> dict:
        """``fmi2GetFMUstate``: a deep copy of everything the instance holds.

        That is every variable, the time and flags, and the numeric core with its
        numpy arrays, integrator state and caches (the plant's state vector and
        stepper, the controllers' Phi and w, the observer's estimate and
        prediction). pythonfmu keeps the returned object as the ``fmi2FMUstate``
        until ``fmi2FreeFMUstate``. Costs only here: ``doStep`` is untouched.
        """
        try:
            state = copy.deepcopy(
                {k: v for k, v in self.__dict__.items() if k not in _NOT_STATE})
        except BaseException as exc:  # noqa: BLE001 - nothing may cross the FMI boundary
            self.log(f"{self.instance_name}: cannot copy the FMU state: {exc}", Fmi2Status.error)
            return {}
        state[_STATE_CLASS] = type(self)
        return state

    @guarded
    def _set_fmu_state(self, state: dict) -> None:
        """``fmi2SetFMUstate``: restore a state from :meth:`_get_fmu_state`.

        The state is copied again, so it can be restored any number of times, and
        attributes made after it was taken are dropped (the instance is exactly
        as it was, including ``failed``: FMI lets a master restart from a state
        after an ``fmi2Error``).
        """
        if not isinstance(state, dict) or state.get(_STATE_CLASS) is not type(self):
            raise FmuError("fmi2SetFMUstate: not a state of this FMU")
        restored = copy.deepcopy({k: v for k, v in state.items() if k != _STATE_CLASS})
        for name in [k for k in self.__dict__ if k not in _NOT_STATE and k not in restored]:
            delattr(self, name)
        self.__dict__.update(restored)

    def _set(self, vrs, values, kind) -> None:
        names = self._names
        for vr, value in zip(vrs, values, strict=True):
            name = names[vr]
            if self.initialised and name in self._parameters:
                raise FmuError(
                    f"parameter {name} is fixed after initialisation (tried to set {value!r})"
                )
            if name not in self._settable:
                raise FmuError(f"{name} is an output: it cannot be set (tried {value!r})")
            setattr(self, name, kind(value))
