"""An FMU's variable table: its rows, the parameters' ranges and the parameter check.

Every flexlink FMU declares its interface once, as a tuple of :class:`Variable`.
The model description (:mod:`flexlink.fmus.build`) and the slave
(:class:`flexlink.fmus.skeleton.TableSlave`) are written from it.

:func:`parameter_problems` checks parameter values against a table (or the
variables of a model description read by fmpy) and an FMU's validator, the
function that says what ``min``/``max`` cannot: a pure function, so that a master
can check a whole system before instantiating anything.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

__all__ = ["Variable", "ParameterProblem", "Validator", "parameter_problems", "strictly_above",
           "strictly_below", "number_text", "table_type"]

#: FMI 3.0's variable types -> the table's (FMI 2.0's) type that holds their values.
_FMI3_TYPES = {"Float64": "Real", "Float32": "Real",
               **{f"{s}Int{n}": "Integer" for s in ("", "U") for n in (8, 16, 32, 64)},
               "Enumeration": "Integer"}


def table_type(fmi_type: str) -> str:
    """The table type (``Real``, ``Integer``, ``Boolean``, ``String``) of an FMI 2.0 or
    3.0 variable type: ``Float64`` is a ``Real``, ``Int32`` an ``Integer``."""
    return _FMI3_TYPES.get(fmi_type, fmi_type)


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
        Start value (parameters, inputs) or the value before initialization.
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
    min, max : float or int, optional
        Inclusive bounds (FMI ``min``/``max``, Real and Integer only). A strict
        bound is declared here as the inclusive one and made strict by the FMU's
        validator (``TableSlave.check_parameters``).
    """

    name: str
    causality: str
    start: Any
    description: str
    unit: str | None = None
    type: str = "Real"
    variability: str | None = None
    depends_on: tuple[str, ...] = field(default=())
    min: float | int | None = None
    max: float | int | None = None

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


@dataclass(frozen=True)
class ParameterProblem:
    """One invalid parameter value: its name, the value and what is allowed."""

    name: str
    value: Any
    allowed: str

    def __str__(self) -> str:
        return f"{self.name} = {self.value!r}: {self.allowed}"


#: A validator: all parameter values by name -> the problems min/max cannot see.
Validator = Callable[[Mapping[str, Any]], Iterable[ParameterProblem]]


def _number(value: Any) -> float | None:
    """``value`` as a finite float, or None (a validator leaves the rest to the range check)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    return float(value) if math.isfinite(value) else None


def strictly_above(values: Mapping[str, Any], names: Iterable[str], bound: float,
                   why: str = "") -> list[ParameterProblem]:
    """Problems for the finite ``values[name] <= bound`` (a strict lower bound)."""
    tail = f" ({why})" if why else ""
    return [ParameterProblem(n, values[n], f"must be > {number_text(bound)}{tail}")
            for n in names if (x := _number(values.get(n))) is not None and not x > bound]


def strictly_below(values: Mapping[str, Any], names: Iterable[str], bound: float,
                   why: str = "") -> list[ParameterProblem]:
    """Problems for the finite ``values[name] >= bound`` (a strict upper bound)."""
    tail = f" ({why})" if why else ""
    return [ParameterProblem(n, values[n], f"must be < {number_text(bound)}{tail}")
            for n in names if (x := _number(values.get(n))) is not None and not x < bound]


def number_text(x: float | int) -> str:
    """Shortest text that reads back as ``x`` (``11`` for 11.0, ``2.3``, ``1e-05``)."""
    if isinstance(x, int):
        return str(int(x))
    text = repr(float(x))
    return text[:-2] if text.endswith(".0") else text


def _typed(type_name: str, value: Any) -> Any:
    """``value`` (a Python value, or the text of a model description) as an FMI type."""
    if type_name == "Real":
        if isinstance(value, bool):
            raise TypeError("a Boolean is not a Real")
        return float(value)
    if type_name == "Integer":
        if isinstance(value, bool):
            raise TypeError("a Boolean is not an Integer")
        if isinstance(value, str):
            return int(value)
        if isinstance(value, float) and not value.is_integer():
            raise ValueError("not an integer")
        return int(value)
    if type_name == "Boolean":
        if isinstance(value, str) and value in ("true", "false", "1", "0"):
            return value in ("true", "1")
        if isinstance(value, (bool, int)) and value in (0, 1):
            return bool(value)
        raise ValueError("not a Boolean")
    if not isinstance(value, str):
        raise TypeError("not a String")
    return value


_A_TYPE = {"Real": "a Real number", "Integer": "an Integer", "Boolean": "a Boolean",
           "String": "a String"}


def _range_text(lo, hi) -> str:
    if lo is not None and hi is not None:
        return f"must be in [{number_text(lo)}, {number_text(hi)}]"
    if lo is not None:
        return f"must be >= {number_text(lo)}"
    return f"must be <= {number_text(hi)}"


def parameter_problems(
    variables: Iterable[Any],
    values: Mapping[str, Any] | None = None,
    validator: Validator | None = None,
) -> list[ParameterProblem]:
    """Every invalid parameter value of one FMU, all at once (empty when valid).

    Pure: it needs no FMU instance, so a master can check a whole system before
    anything runs.

    Parameters
    ----------
    variables : iterable
        The FMU's variables: a slave's ``VARIABLES`` table, or the
        ``modelVariables`` of its model description read by fmpy (anything with
        ``name``, ``causality``, ``type``, ``start``, ``min`` and ``max``; text
        values are read as the FMI type says).
    values : mapping, optional
        Parameter values by name; a parameter not given has its start value.
    validator : callable, optional
        The FMU's validator, e.g. ``FlexlinkPlant.check_parameters``: called with
        every parameter value (typed) and returns the problems min/max cannot say.

    Returns
    -------
    list of ParameterProblem
        In table order, at most one per parameter: a value of the wrong type or
        not finite first, then the validator's (the more specific rule), then the
        range's; then names that are not parameters of the FMU.
    """
    given = dict(values or {})
    params = [v for v in variables if v.causality == "parameter"]
    typed: dict[str, Any] = {}
    hard: dict[str, ParameterProblem] = {}
    soft: dict[str, ParameterProblem] = {}
    for var in params:
        raw = given.get(var.name, var.start)
        kind = table_type(var.type)
        try:
            value = _typed(kind, raw)
        except (TypeError, ValueError, OverflowError):
            typed[var.name] = raw
            hard[var.name] = ParameterProblem(var.name, raw, f"must be {_A_TYPE[kind]}")
            continue
        typed[var.name] = value
        if kind not in ("Real", "Integer"):
            continue
        lo = None if var.min is None else _typed(kind, var.min)
        hi = None if var.max is None else _typed(kind, var.max)
        bounds = "" if lo is None and hi is None else "; " + _range_text(lo, hi)
        if kind == "Real" and not math.isfinite(value):
            hard[var.name] = ParameterProblem(var.name, value, "not finite" + bounds)
        elif (lo is not None and value < lo) or (hi is not None and value > hi):
            soft[var.name] = ParameterProblem(var.name, value, _range_text(lo, hi))
    specific: dict[str, ParameterProblem] = {}
    if validator is not None:
        for problem in validator(typed):
            specific.setdefault(problem.name, problem)
    found = []
    for var in params:
        for table in (hard, specific, soft):
            if var.name in table:
                found.append(table[var.name])
                break
    known = {v.name for v in params}
    found += [p for name, p in specific.items() if name not in known]
    found += [ParameterProblem(name, value, "not a parameter of this FMU")
              for name, value in given.items() if name not in known]
    return found
