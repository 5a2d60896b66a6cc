"""The bodies of ``fmi2Get<type>`` and ``fmi2Set<type>`` of :class:`~flexlink.fmus.skeleton.
TableSlave`, one function per FMI type (no per-call dispatch on the type).

They work from the slave's :class:`~flexlink.fmus.layout.Layout`: a list of value
references met before has a plan (the attributes to read, or the inputs to set
without checks); a list not met yet is checked once and remembered. Setting
inputs marks the outputs stale only when one of them is declared as direct
feedthrough.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

from .lifecycle import FmuError, State

__all__ = ["getter_of", "setter_of"]

_I, _M, _S, _T, _E = State


def getter_of(type_name: str, convert: Callable) -> Callable:
    """The body of ``fmi2Get<type_name>`` (one function per type: no per-call dispatch)."""

    def get(self, vrs: Iterable[int]) -> list:
        if self._stale:
            if self._state is _S:  # _outputs_needed's common case, without the call
                self.refresh_outputs()
                self._stale = False
            else:
                self._outputs_needed()
        vrs = tuple(vrs)
        getter = self._layout.get_plans[type_name].get(vrs)
        if getter is None:
            try:
                getter = self._layout.get_plan(type_name, vrs)
            except KeyError as exc:
                raise FmuError(self._layout.wrong_type(type_name, exc.args[0])
                               ) from None
        return list(map(convert, getter(self)))

    get.__name__ = f"get_{type_name.lower()}"
    get.__qualname__ = f"TableSlave.{get.__name__}"
    return get


def setter_of(type_name: str, convert: Callable) -> Callable:
    """The body of ``fmi2Set<type_name>``: a known list of inputs is set without checks."""

    def set_(self, vrs: Iterable[int], values: Iterable) -> None:
        vrs = tuple(vrs)
        if type(values) is not list:
            values = list(values)
        state = self._state
        plan = self._layout.set_plans[type_name].get(vrs)
        if (plan is not None and (plan.inputs_only or state is _I or state is _M)
                and len(values) == len(plan.names)):
            changed = plan.names
            if len(changed) == 1:  # most lists are one input (a zip costs more than the set)
                setattr(self, changed[0], convert(values[0]))
            else:  # plain attributes (no slave defines __setattr__): one update, no loop
                self.__dict__.update(zip(changed, map(convert, values)))  # noqa: B905 - equal
            feedthrough = plan.feedthrough
        else:  # a list not met yet (or parameters after initialization): check each
            names, settable = self._layout.of_type[type_name], self._settable
            changed = []
            for vr, value in zip(vrs, values, strict=True):
                name = names.get(vr)
                if name not in settable:
                    self._not_settable(type_name, vr, name, value)
                setattr(self, name, convert(value))
                changed.append(name)
            self._layout.remember_set(type_name, vrs, changed)
            feedthrough = not self._layout.feedthrough.isdisjoint(changed)
        if state is _S:
            if feedthrough:
                self._stale = True
            self.on_inputs_changed(changed)
        elif state is not _E:
            self._stale = True

    set_.__name__ = f"set_{type_name.lower()}"
    set_.__qualname__ = f"TableSlave.{set_.__name__}"
    return set_
