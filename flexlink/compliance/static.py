"""The static checks: the archive and its ``modelDescription.xml``, no FMU code loaded.

In the manner of fmpy's ``validation.py``, each check is a small function that
takes the parsed description and returns the list of problems it found (empty:
the check passes), and a second one that says what was verified when it passes.
:data:`STATIC_CHECKS` is the table of both, in the order they run. The model
description is parsed here with :mod:`xml.etree` rather than with fmpy, so that
a description fmpy rejects is still checked item by item.
"""

from __future__ import annotations

import errno
import xml.etree.ElementTree as ET
import zipfile
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import fmpy

from .report import FAIL, PASS, SKIP, CheckResult

__all__ = ["Description", "STATIC_CHECKS", "StaticCheck", "read_description",
           "run_static_checks", "shorten", "summarise_problems"]

_FMI2_TYPES = ("Real", "Integer", "Boolean", "String", "Enumeration")
#: FMI 3.0's variable elements (children of ModelVariables, named after their type).
_FMI3_TYPES = ("Float32", "Float64", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32",
               "Int64", "UInt64", "Boolean", "String", "Binary", "Enumeration", "Clock")
#: What ModelStructure calls a section in FMI 2.0 -> its elements' tag in FMI 3.0.
_SECTIONS_3 = {"Outputs": "Output", "InitialUnknowns": "InitialUnknown"}


@dataclass
class Variable:
    """One ``ScalarVariable`` as written (no FMI defaults filled in but ``initial``'s)."""

    index: int  # 1-based position in ModelVariables
    name: str
    vr: int | None
    type: str
    causality: str
    variability: str
    initial: str | None  # as written (None if absent)
    start: str | None
    unit: str | None
    display_unit: str | None
    declared_type: str | None
    derivative: int | None

    @property
    def effective_initial(self) -> str | None:
        """``initial`` with the FMI 2.0 defaults (table of section 2.2.7)."""
        if self.initial is not None:
            return self.initial
        if self.causality == "parameter" and self.variability in ("fixed", "tunable"):
            return "exact"
        if self.causality == "calculatedParameter":
            return "calculated"
        if self.causality in ("output", "local"):
            return "exact" if self.variability == "constant" else "calculated"
        return None


@dataclass
class Description:
    """A model description, parsed for the checks."""

    fmu: Path
    root: ET.Element
    variables: list[Variable]

    @cached_property
    def fmi(self) -> int:
        """The standard: 3 for an ``fmiVersion`` of 3.x, else 2."""
        return 3 if str(self.root.get("fmiVersion", "")).startswith("3") else 2

    @cached_property
    def by_index(self) -> dict[int, Variable]:
        return {v.index: v for v in self.variables}

    @cached_property
    def by_vr(self) -> dict[int, Variable]:
        return {v.vr: v for v in self.variables if v.vr is not None}

    @property
    def refs_text(self) -> str:
        """What the references are called in a message: ``index(es)`` or ``value
        reference(s)``."""
        return "valueReference(s)" if self.fmi == 3 else "index(es)"

    @property
    def ref_attribute(self) -> str:
        """How ``ModelStructure`` names a variable: its ``index`` (FMI 2.0) or its
        ``valueReference`` (FMI 3.0)."""
        return "valueReference" if self.fmi == 3 else "index"

    def variable_of(self, token: str | None) -> Variable | None:
        """The variable a ``ModelStructure`` reference names (None: no such one)."""
        if not token or not token.isdigit():
            return None
        return (self.by_vr if self.fmi == 3 else self.by_index).get(int(token))

    @cached_property
    def outputs(self) -> list[Variable]:
        return [v for v in self.variables if v.causality == "output"]

    def unknowns(self, section: str) -> list[ET.Element]:
        """The ``Unknown`` elements of ``ModelStructure/<section>`` (FMI 3.0: its
        ``Output`` or ``InitialUnknown`` elements)."""
        if self.fmi == 3:
            return self.root.findall(f"ModelStructure/{_SECTIONS_3[section]}")
        node = self.root.find(f"ModelStructure/{section}")
        return [] if node is None else node.findall("Unknown")

    def indices(self, section: str) -> list[int]:
        """The positions (1-based, in ModelVariables) of the variables a ``ModelStructure``
        section lists (an unknown reference is left out)."""
        found = (self.variable_of(u.get(self.ref_attribute)) for u in self.unknowns(section))
        return [v.index for v in found if v is not None]


def _parse_variables3(mv: ET.Element | None) -> list[Variable]:
    out = []
    for i, var in enumerate((c for c in (mv if mv is not None else ()) if c.tag in _FMI3_TYPES),
                            start=1):
        vr = var.get("valueReference")
        deriv = var.get("derivative")
        start = var.get("start")
        if start is None and var.find("Start") is not None:
            start = var.find("Start").get("value")
        out.append(Variable(
            index=i, name=var.get("name", f"#{i}"),
            vr=int(vr) if vr is not None and vr.strip().isdigit() else None,
            type=var.tag,
            causality=var.get("causality", "local"),
            variability=var.get("variability", "continuous" if var.tag.startswith("Float")
                                else "discrete"),
            initial=var.get("initial"), start=start, unit=var.get("unit"),
            display_unit=var.get("displayUnit"), declared_type=var.get("declaredType"),
            derivative=int(deriv) if deriv and deriv.isdigit() else None,
        ))
    return out


def _parse_variables(root: ET.Element) -> list[Variable]:
    out = []
    mv = root.find("ModelVariables")
    if str(root.get("fmiVersion", "")).startswith("3"):
        return _parse_variables3(mv)
    for i, sv in enumerate(mv.findall("ScalarVariable") if mv is not None else (), start=1):
        typ = next((c for c in sv if c.tag in _FMI2_TYPES), None)
        vr = sv.get("valueReference")
        deriv = typ.get("derivative") if typ is not None else None
        out.append(Variable(
            index=i, name=sv.get("name", f"#{i}"),
            vr=int(vr) if vr is not None and vr.strip().isdigit() else None,
            type=typ.tag if typ is not None else "?",
            causality=sv.get("causality", "local"),
            variability=sv.get("variability", "continuous"),
            initial=sv.get("initial"),
            start=typ.get("start") if typ is not None else None,
            unit=typ.get("unit") if typ is not None else None,
            display_unit=typ.get("displayUnit") if typ is not None else None,
            declared_type=typ.get("declaredType") if typ is not None else None,
            derivative=int(deriv) if deriv and deriv.isdigit() else None,
        ))
    return out


#: The largest ``modelDescription.xml`` read [bytes].
MAX_DESCRIPTION_BYTES = 16_000_000


def read_description(fmu: Path) -> Description:
    """Parse the model description of an ``.fmu`` (or an extracted folder).

    Raises
    ------
    OSError, KeyError, zipfile.BadZipFile, xml.etree.ElementTree.ParseError
        When there is no readable ``modelDescription.xml``.
    """
    fmu = Path(fmu)
    if fmu.is_dir():
        with open(fmu / "modelDescription.xml", "rb") as fh:
            xml = fh.read(MAX_DESCRIPTION_BYTES + 1)
    else:
        with zipfile.ZipFile(fmu) as zf, zf.open("modelDescription.xml") as fh:
            xml = fh.read(MAX_DESCRIPTION_BYTES + 1)  # bounded: the declared size may lie
    if len(xml) > MAX_DESCRIPTION_BYTES:
        raise OSError(errno.EFBIG, f"larger than {MAX_DESCRIPTION_BYTES // 10**6} MB, far "
                      "beyond any FMU's model description (flexlink's are about 30 kB)")
    root = ET.fromstring(xml)
    return Description(fmu, root, _parse_variables(root))


def shorten(items: Iterable[str], limit: int = 6) -> str:
    """``a, b, c (+4 more)``."""
    items = list(items)
    text = ", ".join(items[:limit])
    return text + (f" (+{len(items) - limit} more)" if len(items) > limit else "")


def summarise_problems(problems: list[str], limit: int = 3) -> str:
    """One problem as it is; several counted, the first ``limit`` of them quoted."""
    if len(problems) == 1:
        return problems[0]
    shown = "; ".join(problems[:limit])
    return f"{len(problems)} problems: {shown}" + ("; ..." if len(problems) > limit else "")


# ------------------------------------------------------------- the checks
def _binary_name(d: Description) -> str:
    cs = d.root.find("CoSimulation")
    ident = cs.get("modelIdentifier") if cs is not None else None
    platform = fmpy.platform_tuple if d.fmi == 3 else fmpy.platform
    return f"binaries/{platform}/{ident}{fmpy.sharedLibraryExtension}"


def model_description_problems(d: Description) -> list[str]:
    """FMI 2.0 or 3.0, co-simulation, a binary for this platform in the archive."""
    problems = []
    if d.root.get("fmiVersion") not in ("2.0", "3.0"):
        problems.append(f"fmiVersion={d.root.get('fmiVersion')!r} (need 2.0 or 3.0)")
    if d.root.find("CoSimulation") is None:
        problems.append("no CoSimulation element (not a co-simulation FMU)")
    elif not d.fmu.is_dir():
        with zipfile.ZipFile(d.fmu) as zf:
            if _binary_name(d) not in zf.namelist():
                problems.append(f"no {_binary_name(d)} in the archive")
    return problems


def _model_description_summary(d: Description) -> str:
    ident = d.root.find("CoSimulation").get("modelIdentifier")
    platform = fmpy.platform_tuple if d.fmi == 3 else fmpy.platform
    return (f"FMI {d.fmi}.0 co-simulation, modelIdentifier {ident}, {platform} binary "
            "present")


def fmpy_validation_problems(d: Description) -> list[str]:
    """fmpy's own validation (schema, names, model structure, start values, units)."""
    from fmpy.validation import validate_fmu

    return list(validate_fmu(str(d.fmu)))


def output_problems(d: Description) -> list[str]:
    """Every output exactly once in ``ModelStructure/Outputs``, and nothing else."""
    listed = [u.get(d.ref_attribute) for u in d.unknowns("Outputs")]
    idx = d.indices("Outputs")
    by_index = d.by_index
    problems = []
    bad = [str(i) for i in listed if d.variable_of(i) is None]
    if bad:
        problems.append(f"Outputs lists unknown {d.refs_text} {shorten(bad)}")
    missing = [v.name for v in d.outputs if v.index not in idx]
    if missing:
        problems.append(f"output(s) missing from Outputs: {shorten(missing)}")
    extra = [by_index[i].name for i in idx if i in by_index and by_index[i].causality != "output"]
    if extra:
        problems.append(f"Outputs lists non-output(s) {shorten(extra)}")
    dups = sorted({by_index[i].name for i in idx if idx.count(i) > 1 and i in by_index})
    if dups:
        problems.append(f"Outputs lists {shorten(dups)} more than once")
    return problems


def _calculated_outputs(d: Description) -> list[Variable]:
    return [v for v in d.outputs if v.effective_initial != "exact"]


def initial_unknown_problems(d: Description) -> list[str]:
    """Every output that is not ``initial="exact"`` in ``InitialUnknowns``."""
    listed = d.indices("InitialUnknowns")
    problems = []
    missing = [v.name for v in _calculated_outputs(d) if v.index not in listed]
    if missing:
        problems.append(f"output(s) neither in InitialUnknowns nor initial=\"exact\": "
                        f"{shorten(missing)}")
    bad = [str(t) for t in (u.get(d.ref_attribute) for u in d.unknowns("InitialUnknowns"))
           if d.variable_of(t) is None]
    if bad:
        problems.append(f"InitialUnknowns lists unknown {d.refs_text} {shorten(bad)}")
    return problems


def _declared_dependencies(d: Description) -> Iterator[tuple[str, Variable, ET.Element]]:
    """``(section, owner, unknown)`` for every unknown with a ``dependencies`` list."""
    for section in ("Outputs", "InitialUnknowns"):
        for unknown in d.unknowns(section):
            owner = d.variable_of(unknown.get(d.ref_attribute, ""))
            # an unknown index is the other checks' finding; no attribute: "all knowns"
            if owner is not None and unknown.get("dependencies") is not None:
                yield section, owner, unknown


def dependency_problems(d: Description) -> list[str]:
    """Outputs depend on inputs or states only; initial unknowns on what is known then."""
    # a derivative names its state by index (FMI 2.0) or by value reference (FMI 3.0)
    states = {s.index for s in (d.variable_of(str(v.derivative)) for v in d.variables
                                if v.derivative is not None) if s is not None}
    problems = []
    for section, owner, unknown in _declared_dependencies(d):
        tokens = unknown.get("dependencies").split()
        kinds = unknown.get("dependenciesKind")
        if kinds is not None and len(kinds.split()) != len(tokens):
            problems.append(f"{section}/{owner.name}: {len(tokens)} dependencies but "
                            f"{len(kinds.split())} dependenciesKind")
        for token in tokens:
            dep = d.variable_of(token)
            if dep is None:
                problems.append(f"{section}/{owner.name} depends on unknown "
                                f"{d.ref_attribute} {token}")
            elif dep.index == owner.index:
                problems.append(f"{section}/{owner.name} depends on itself")
            elif section == "Outputs":
                if dep.causality != "input" and dep.index not in states:
                    problems.append(f"output {owner.name} depends on {dep.name} "
                                    f"(causality {dep.causality}): only inputs or states")
            elif not (dep.causality == "input" or dep.index in states
                      or dep.effective_initial in ("exact", "approx")):
                problems.append(f"initial unknown {owner.name} depends on {dep.name}, "
                                "which is not known at initialization")
    return problems


def _dependency_summary(d: Description) -> str:
    count = sum(len(u.get("dependencies").split()) for _, _, u in _declared_dependencies(d))
    return f"{count} declared dependencies, all on inputs (outputs) or knowns (initial)"


def _units(d: Description) -> tuple[dict[str, set[str]], dict[str, tuple[str | None, str | None]]]:
    """Defined units with their display units; unit and display unit per declared type."""
    units = {u.get("name", ""): {du.get("name", "") for du in u.findall("DisplayUnit")}
             for u in d.root.findall("UnitDefinitions/Unit")}
    types = {}
    if d.fmi == 3:  # <Float64Type name= unit= .../>: the type is the element
        for typ in d.root.findall("TypeDefinitions/*"):
            types[typ.get("name", "")] = (typ.get("unit"), typ.get("displayUnit"))
    for simple_type in d.root.findall("TypeDefinitions/SimpleType"):
        typ = next(iter(simple_type), None)
        if typ is not None:
            types[simple_type.get("name", "")] = (typ.get("unit"), typ.get("displayUnit"))
    return units, types


def _unit_of(v: Variable, types) -> tuple[str | None, str | None]:
    base_unit, base_display = types.get(v.declared_type or "", (None, None))
    return v.unit or base_unit, v.display_unit or base_display


def unit_problems(d: Description) -> list[str]:
    """Declared types exist; every unit and display unit used is defined."""
    units, types = _units(d)
    problems = []
    for v in d.variables:
        if v.declared_type is not None and v.declared_type not in types:
            problems.append(f"{v.name}: declaredType {v.declared_type!r} is not defined")
        unit, display = _unit_of(v, types)
        if unit is None:
            continue
        if unit not in units:
            problems.append(f"unit {unit!r} of {v.name} is not in UnitDefinitions")
        elif display is not None and display != unit and display not in units[unit]:
            problems.append(f"display unit {display!r} of {v.name} is not defined for {unit!r}")
    return problems


def _unit_summary(d: Description) -> str:
    _, types = _units(d)
    used = {_unit_of(v, types)[0] for v in d.variables} - {None}
    return f"{len(used)} unit(s) used, all defined in UnitDefinitions"


def _value_reference_groups(d: Description) -> dict[tuple[str, int], list[Variable]]:
    groups: dict[tuple[str, int], list[Variable]] = {}
    for v in d.variables:
        if v.vr is not None:
            # FMI 2.0: unique per base type; FMI 3.0: unique in the FMU
            base = "" if d.fmi == 3 else "Integer" if v.type == "Enumeration" else v.type
            groups.setdefault((base, v.vr), []).append(v)
    return groups


def _is_alias_set(members: list[Variable]) -> bool:
    # FMI 2.0 aliases share a value reference; a legal alias set has one
    # variability and at most one start value. Anything else is a clash.
    return (len({m.variability for m in members}) == 1
            and sum(m.start is not None for m in members) <= 1)


def value_reference_problems(d: Description) -> list[str]:
    """Every variable has a value reference, unique per base type (but legal aliases)."""
    problems = [f"{v.name} has no valid valueReference" for v in d.variables if v.vr is None]
    for (base, vr), members in _value_reference_groups(d).items():
        if len(members) > 1 and not _is_alias_set(members):
            problems.append(f"{base} valueReference {vr} is shared by "
                            f"{shorten(m.name for m in members)}")
    return problems


def _value_reference_summary(d: Description) -> str:
    groups = _value_reference_groups(d)
    aliases = sum(len(members) > 1 for members in groups.values())
    return (f"{len(groups)} value reference(s), unique per type"
            + (f" ({aliases} legal alias set(s))" if aliases else ""))


# --------------------------------------------------------------- the table
@dataclass(frozen=True)
class StaticCheck:
    """A static check: the problems it finds, and what it verified when there are none."""

    problems: Callable[[Description], list[str]]
    summary: Callable[[Description], str]


#: The static checks in the order they run. ``model-description`` comes first:
#: without its findings the runtime checks cannot run.
STATIC_CHECKS: dict[str, StaticCheck] = {
    "model-description": StaticCheck(model_description_problems, _model_description_summary),
    "fmpy-validation": StaticCheck(
        fmpy_validation_problems,
        lambda d: "schema, names, model structure, start values, units: no problem"),
    "structure.outputs": StaticCheck(
        output_problems, lambda d: f"{len(d.outputs)} output(s), each listed once"),
    "structure.initial-unknowns": StaticCheck(
        initial_unknown_problems,
        lambda d: f"{len(_calculated_outputs(d))} calculated output(s) in InitialUnknowns, "
                  f"{len(d.outputs) - len(_calculated_outputs(d))} exact"),
    "structure.dependencies": StaticCheck(dependency_problems, _dependency_summary),
    "structure.units": StaticCheck(unit_problems, _unit_summary),
    "structure.value-references": StaticCheck(value_reference_problems,
                                              _value_reference_summary),
}


def run_static_checks(fmu: Path) -> tuple[list[CheckResult], bool]:
    """Every static check on ``fmu``; the flag says whether the runtime checks can run."""
    try:
        description = read_description(fmu)
    except (OSError, KeyError, zipfile.BadZipFile, ET.ParseError) as exc:
        first, *rest = STATIC_CHECKS
        return ([CheckResult(first, FAIL, f"cannot read modelDescription.xml: {exc}")]
                + [CheckResult(n, SKIP, "no readable model description") for n in rest],
                False)
    results = []
    for name, check in STATIC_CHECKS.items():
        problems = check.problems(description)
        results.append(CheckResult(name, FAIL, summarise_problems(problems)) if problems
                       else CheckResult(name, PASS, check.summary(description)))
    return results, results[0].status == PASS
