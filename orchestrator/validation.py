"""Check a system against its FMUs' model descriptions, all problems at once.

Like ``fmpy.validation``, the checks collect every problem before raising, so a
user fixes a configuration in one pass: unknown FMU, unknown variable or
parameter, causality mismatch, type mismatch, an input driven twice or left
unconnected. :func:`evaluation_order` then derives the Gauss-Seidel order from
the declared direct feedthrough and reports an algebraic loop by name.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Iterable, Mapping
from typing import Any

from fmpy.model_description import ModelDescription

from ..fmus.table import parameter_problems, table_type
from .errors import AlgebraicLoopError, ConfigError, shown
from .system import TIME_STAMP_INPUTS, SystemSpec

__all__ = ["check_system", "evaluation_order", "feedthrough", "ParameterValidator"]

_PYTHON_TYPES = {"Real": (int, float), "Integer": (int,), "Boolean": (bool,), "String": (str,)}


_INT32 = (-(2**31), 2**31 - 1)

#: A check of one FMU's parameter values beyond their declared types and ranges
#: (e.g. ``theta_d != 0``): every parameter value by name -> the problems, each
#: printing as ``name = value: what is allowed`` (flexlink's FMUs:
#: ``TableSlave.check_parameters``).
ParameterValidator = Callable[[Mapping[str, Any]], Iterable[Any]]


def _value_fits(fmi_type: str, value: Any) -> bool:
    kind = table_type(fmi_type)
    if kind != "Boolean" and isinstance(value, bool):
        return False
    if kind == "Integer" and isinstance(value, int) and not _INT32[0] <= value <= _INT32[1]:
        return False
    return isinstance(value, _PYTHON_TYPES.get(kind, ()))


def check_system(spec: SystemSpec, descriptions: Mapping[str, ModelDescription],
                 validators: Mapping[str, ParameterValidator] | None = None) -> None:
    """Raise :class:`ConfigError` listing every inconsistency of ``spec``.

    Parameters
    ----------
    spec : SystemSpec
        The system.
    descriptions : mapping
        Model description per FMU key (``spec.instances[...].fmu``); a key
        missing here is an unknown FMU.
    validators : mapping, optional
        Per FMU key, a check of an instance's parameter values beyond the types
        and the ``min``/``max`` its model description declares.
    """
    problems: list[str] = []
    variables: dict[str, dict[str, Any]] = {}
    bound_by = {(b.instance, b.parameter): b.option for b in spec.bindings}
    for name, inst in spec.instances.items():
        md = descriptions.get(inst.fmu)
        if md is None:
            problems.append(f"instances.{name}.fmu = {inst.fmu!r}: unknown FMU; "
                            f"allowed: {', '.join(sorted(descriptions))}")
            continue
        by_name = {v.name: v for v in md.modelVariables}
        variables[name] = by_name
        well_typed: dict[str, Any] = {}
        for pname, value in inst.parameters.items():
            var = by_name.get(pname)
            if var is None or var.causality != "parameter":
                allowed = sorted(v.name for v in md.modelVariables if v.causality == "parameter")
                problems.append(f"{name}.{pname}: not a parameter of {inst.fmu}; "
                                f"parameters: {', '.join(allowed)}")
            elif not _value_fits(var.type, value):
                what = ("32-bit " if table_type(var.type) == "Integer" and isinstance(value, int)
                        else "")
                problems.append(f"{name}.{pname} = {shown(value)}: {inst.fmu} declares it "
                                f"{what}{var.type}, got {type(value).__name__}")
            else:
                well_typed[pname] = value
        # The declared ranges (FMI min/max) and the FMU's own rules, all at once.
        validator = (validators or {}).get(inst.fmu)
        problems += [_parameter_problem(name, p, bound_by) for p in
                     parameter_problems(md.modelVariables, well_typed, validator)]

    driven: dict[str, str] = {}
    for conn in spec.connections:
        src_vars = variables.get(conn.source_instance)
        dst_vars = variables.get(conn.target_instance)
        src = src_vars.get(conn.source_variable) if src_vars else None
        dst = dst_vars.get(conn.target_variable) if dst_vars else None
        if src_vars is not None and src is None:
            problems.append(f"connection {conn.source} -> {conn.target}: "
                            f"{conn.source_instance} has no variable {conn.source_variable!r}")
        if dst_vars is not None and dst is None:
            problems.append(f"connection {conn.source} -> {conn.target}: "
                            f"{conn.target_instance} has no variable {conn.target_variable!r}")
        if src is not None and src.causality != "output":
            problems.append(f"connection {conn.source} -> {conn.target}: the source is "
                            f"{src.causality!r}, must be an output")
        if dst is not None and dst.causality != "input":
            problems.append(f"connection {conn.source} -> {conn.target}: the target is "
                            f"{dst.causality!r}, must be an input")
        # an FMI 2.0 Real and an FMI 3.0 Float64 hold the same values (a mixed system)
        if src is not None and dst is not None and table_type(src.type) != table_type(dst.type):
            problems.append(f"connection {conn.source} -> {conn.target}: type mismatch "
                            f"({src.type} -> {dst.type})")
        elif dst is not None and table_type(dst.type) != "Real":
            problems.append(f"connection {conn.source} -> {conn.target}: a {dst.type} "
                            "connection; the master exchanges Real variables only")
        if conn.target in driven:
            problems.append(f"{conn.target} is driven twice: by {driven[conn.target]} "
                            f"and by {conn.source}")
        driven.setdefault(conn.target, conn.source)
    for name, by_name in variables.items():
        for var in by_name.values():
            # a time stamp may stay open: the FMU then takes its input as of its own time
            if (var.causality == "input" and f"{name}.{var.name}" not in driven
                    and var.name not in TIME_STAMP_INPUTS):
                problems.append(f"input {name}.{var.name} is not connected")
    if problems:
        raise ConfigError(problems)


def _parameter_problem(instance: str, problem, bound_by: Mapping[tuple[str, str], str]) -> str:
    """``instance.name = value: allowed``; for a value an option bound implicitly, the
    option's problem: ``--step 0.01: it sets observer.communication_step = 0.01, which
    must be in [0, 0.0078]``."""
    option = bound_by.get((instance, problem.name))
    if option is None:
        return f"{instance}.{problem}"
    allowed = problem.allowed
    tail = f", which {allowed}" if allowed.startswith("must") else f" ({allowed})"
    return f"{option}: it sets {instance}.{problem.name} = {problem.value!r}{tail}"


def feedthrough(md: ModelDescription) -> dict[str, tuple[str, ...]]:
    """Output name -> the inputs it depends on directly (from ``ModelStructure``).

    An output without a ``dependencies`` attribute depends on every input.
    """
    inputs = tuple(v.name for v in md.modelVariables if v.causality == "input")
    result = {}
    for unknown in md.outputs:
        deps = unknown.dependencies
        if deps is None:
            result[unknown.variable.name] = inputs
        else:
            result[unknown.variable.name] = tuple(
                v.name for v in deps if v.causality == "input")
    return result


def evaluation_order(spec: SystemSpec, descriptions: Mapping[str, ModelDescription],
                     ignore: Collection[str] = ()) -> list[str]:
    """Instances in the order their outputs must be read at a communication point.

    Instance B comes after A when a connection A.y -> B.u exists and some output
    of B depends directly on u. Ties keep the order of ``spec.instances``.
    Connections from ``ignore`` (signal sources that are not instances, read
    before any instance) impose no order.

    Raises
    ------
    AlgebraicLoopError
        If the feedthrough dependencies form a cycle, naming the variables on it.
    """
    through = {name: feedthrough(descriptions[inst.fmu]) for name, inst in spec.instances.items()}
    fed_inputs = {name: {u for deps in outs.values() for u in deps}
                  for name, outs in through.items()}
    edges: dict[str, list[tuple[str, str]]] = {name: [] for name in spec.instances}
    for conn in spec.connections:
        if conn.source_instance in ignore:
            continue
        if conn.target_variable in fed_inputs[conn.target_instance]:
            edges[conn.source_instance].append((conn.target_instance, conn.target))

    order: list[str] = []
    state = {name: 0 for name in spec.instances}  # 0 new, 1 on the stack, 2 done
    stack: list[str] = []

    def visit(name: str) -> None:
        state[name] = 1
        stack.append(name)
        for succ, via in edges[name]:
            if state[succ] == 1:
                loop = stack[stack.index(succ):] + [succ]
                raise AlgebraicLoopError(
                    "algebraic loop through direct feedthrough: " + " -> ".join(loop)
                    + f" (closed by {via})")
            if state[succ] == 0:
                visit(succ)
        stack.pop()
        state[name] = 2
        order.append(name)

    for name in spec.instances:
        if state[name] == 0:
            visit(name)
    order.reverse()
    # Stable: among instances with no ordering constraint keep the spec's order.
    rank = {name: i for i, name in enumerate(spec.instances)}
    return _stable_topological(order, edges, rank)


def _stable_topological(order, edges, rank) -> list[str]:
    indegree = {name: 0 for name in order}
    for name in order:
        for succ, _ in edges[name]:
            indegree[succ] += 1
    ready = sorted((n for n in order if indegree[n] == 0), key=rank.get)
    result = []
    while ready:
        name = ready.pop(0)
        result.append(name)
        for succ, _ in edges[name]:
            indegree[succ] -= 1
            if indegree[succ] == 0:
                ready.append(succ)
                ready.sort(key=rank.get)
    return result
