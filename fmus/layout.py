"""What a slave's variable table implies, computed once per class: names, sets, access plans.

:class:`Layout` holds, for one slave class, the tables the FMI entry points of
:class:`~flexlink.fmus.skeleton.TableSlave` look things up in: value reference
-> name per FMI type, the parameters, the inputs, the direct feedthrough, what
may be set in each state, the start values.

Access plans: a master reads and writes the same lists of value references at
every communication point. The first call with a list checks every reference
and makes its plan (the attribute names, an ``operator.attrgetter`` over them,
whether they are all inputs, whether one is direct feedthrough); the next calls
with an equal list find the plan in a dictionary instead of repeating the checks
per value. Plans belong to the class (an FMU state does not hold them) and are
dropped when too many distinct lists were met.
"""

from __future__ import annotations

import operator
from collections.abc import Callable, Sequence
from operator import attrgetter
from typing import Any, NamedTuple

from .lifecycle import State
from .table import Variable

__all__ = ["Layout", "SetPlan", "TYPES", "CAUSALITIES", "INDEPENDENT_3", "tuple_getter"]

#: The FMI 2.0 variable types a table may use.
TYPES = ("Real", "Integer", "Boolean", "String")
#: The causalities a table may use.
CAUSALITIES = ("parameter", "input", "output", "local")
#: The name of the independent variable an FMI 3.0 model description declares after the
#: table (the slave's ``time``: hosts such as fmusim read every variable, this one too).
INDEPENDENT_3 = "time"
#: Distinct value-reference lists remembered per type before the plans are dropped.
_MAX_PLANS = 256

_I, _M, _S, _T, _E = State


def tuple_getter(names: Sequence[str]) -> Callable[[Any], tuple]:
    """A function returning the attributes ``names`` of an object as a tuple, in order."""
    names = tuple(names)
    if len(names) > 1:
        return attrgetter(*names)
    if names:
        get = attrgetter(names[0])
        return lambda obj: (get(obj),)
    return lambda obj: ()


class SetPlan(NamedTuple):
    """A list of value references to set, checked once."""

    #: the attribute names, in the list's order
    names: tuple[str, ...]
    #: every one is an input (settable in every state that allows fmi2Set*)
    inputs_only: bool
    #: one is an input that an output depends on directly
    feedthrough: bool


class Layout:
    """What a variable table implies, computed once per slave class."""

    def __init__(self, cls: type, variables: tuple[Variable, ...], prefix: str = "fmi2",
                 type_names: dict[str, str] | None = None, independent: str | None = None
                 ) -> None:
        names = [v.name for v in variables]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise TypeError(f"{cls.__name__}.VARIABLES: duplicate names {duplicates}")
        if independent in names:
            raise TypeError(f"{cls.__name__}.VARIABLES: {independent!r} is the name of the "
                            "independent variable (the simulation time)")
        odd = [v.name for v in variables
               if v.type not in TYPES or v.causality not in CAUSALITIES]
        if odd:
            raise TypeError(f"{cls.__name__}.VARIABLES: unknown type or causality of {odd}")
        # fmi2Set* writes inputs and parameters into the instance's __dict__ (typed_access)
        computed = sorted(v.name for v in variables if v.causality in ("input", "parameter")
                          and hasattr(getattr(cls, v.name, None), "__set__"))
        if computed:
            raise TypeError(f"{cls.__name__}: inputs and parameters must be plain attributes, "
                            f"not descriptors: {computed}")
        self.model = cls.__name__
        #: how the standard spells its calls and its types (in messages): FMI 2.0's
        #: fmi2GetReal is FMI 3.0's fmi3GetFloat64
        self.prefix = prefix
        self.type_names = dict(type_names or {t: t for t in TYPES})
        #: the name of the independent variable (FMI 3.0 declares one, after the table,
        #: and a host may read it with fmi3GetFloat64: the slave's ``time``), or None
        self.independent = independent
        self.index = {n: i for i, n in enumerate(names)}
        #: per FMI type: value reference -> name
        self.of_type = {t: {i: v.name for i, v in enumerate(variables) if v.type == t}
                        for t in TYPES}
        if independent is not None:
            self.of_type["Real"][len(names)] = independent
            names.append(independent)
        #: every readable variable by value reference
        self.names = tuple(names)
        #: the FMI type of each value reference (its position in the table)
        self.types = tuple(v.type for v in variables) + (("Real",) if independent else ())
        self.parameters = frozenset(v.name for v in variables if v.causality == "parameter")
        self.inputs = tuple(v.name for v in variables if v.causality == "input")
        self.real_inputs = tuple(v.name for v in variables
                                 if v.causality == "input" and v.type == "Real")
        #: their value references (the FMU's binary may hold values set into them)
        self.real_input_vrs = [self.index[n] for n in self.real_inputs]
        #: the Real inputs' values as a tuple (what fmi2DoStep checks)
        self.read_real_inputs = tuple_getter(self.real_inputs)
        self.feedthrough = frozenset(d for v in variables for d in v.depends_on)
        unknown = sorted(self.feedthrough - set(self.inputs))
        if unknown:
            raise TypeError(f"{cls.__name__}.VARIABLES: outputs depend on non-inputs {unknown}")
        self.settable = {s: frozenset(self.inputs) | (self.parameters if s in (_I, _M)
                                                       else frozenset())
                         for s in State}
        #: start values, except outputs computed on demand (properties)
        self.starts = tuple((v.name, v.start) for v in variables
                            if not isinstance(getattr(cls, v.name, None), property))
        #: per FMI type: value references (a tuple) -> getter / SetPlan
        self.get_plans: dict[str, dict[tuple, Callable[[Any], tuple]]] = {t: {} for t in TYPES}
        self.set_plans: dict[str, dict[tuple, SetPlan]] = {t: {} for t in TYPES}

    def get_plan(self, type_name: str, vrs: tuple) -> Callable[[Any], tuple]:
        """The getter of the variables ``vrs`` of ``type_name`` (KeyError: not one of them)."""
        names = self.of_type[type_name]
        getter = tuple_getter([names[vr] for vr in vrs])
        plans = self.get_plans[type_name]
        if len(plans) >= _MAX_PLANS:
            plans.clear()
        plans[vrs] = getter
        return getter

    def wrong_type(self, type_name: str, vr: int, tried: str | None = None) -> str:
        """Why ``vr`` cannot be read (``tried`` None) or set to ``tried`` as a ``type_name``.

        Names its variable, that variable's type and the call to use (a master that
        sets every parameter with ``fmi2SetReal`` learns what to call instead), or
        says that no variable has that value reference.
        """
        try:
            index = operator.index(vr)
        except TypeError:
            index = -1
        verb, call = ("read", "Get") if tried is None else ("set", "Set")
        call = self.prefix + call
        spelt = self.type_names
        refused = (f"{call}{spelt.get(type_name, type_name)} of value reference "
                   f"{index if index >= 0 else repr(vr)}")
        refused += "" if tried is None else f" to {tried}"
        if not 0 <= index < len(self.names):
            return (f"{refused} refused: no variable of {self.model} has that value reference "
                    f"(they are 0 to {len(self.names) - 1})")
        actual = spelt[self.types[index]]
        article = "an" if actual[0] in "AEIOU" else "a"
        return (f"{self.names[index]} is {article} {actual}: {verb} it with {call}{actual} "
                f"({refused} refused)")

    def remember_set(self, type_name: str, vrs: tuple, names: Sequence[str]) -> None:
        """Remember the plan of ``vrs``, which were just set as ``names`` (all valid)."""
        plans = self.set_plans[type_name]
        if len(plans) >= _MAX_PLANS:
            plans.clear()
        inputs = self.settable[_S]
        plans[vrs] = SetPlan(tuple(names), all(n in inputs for n in names),
                             not self.feedthrough.isdisjoint(names))
