"""Build flexlink's FMUs with pythonfmu, reproducibly, from the sources.

For each FMU the builder

1. vendors the modules the slave needs into ``resources/`` under a package name
   that is unique to the FMU *and* to the hash of its sources
   (``flexlink_plant_<hash>``), so that several flexlink FMUs, or two versions of
   one, can live in one interpreter. The module list is derived from the code:
   the relative imports, followed from the slave's module (:func:`vendored_modules`);
2. lets pythonfmu's :class:`~pythonfmu.builder.FmuBuilder` package the script,
   the vendored package, pythonfmu's runtime and its binaries;
3. replaces pythonfmu's model description by one written from the slave class:
   its variable table (units, descriptions, ranges, ``ModelStructure`` with the
   declared direct feedthrough and ``InitialUnknowns``) and its class data (the
   capability flags, the default experiment, the log categories), and rewrites
   the archive with sorted entries and fixed timestamps, so the same sources
   give the same bytes.

Beside that, for start-up: the matrix exponentials of the FMU's default runs are
computed here and shipped (:mod:`flexlink.fmus.matrix_exponential`), every
source gets its byte-code, and the C libraries of :data:`C_LIBRARIES` (the
plant's compiled kernel) are built with fixed flags into ``binaries/linux64/``.

For hosts that are not Python processes, ``resources/`` records the building
Python (:func:`~flexlink.fmus.native.python_record`: its libpython and
site-packages), which the FMU's binary loads there. That record holds this
machine's paths, so it is part of the cache key (:func:`cached_fmu`), not of the
sources' hash: the GUID and the vendored package name stay the same everywhere.
"""

from __future__ import annotations

import hashlib
import importlib.util
import io
import shutil
import sys
import tempfile
import time
import uuid
import zipfile
from dataclasses import dataclass
from pathlib import Path
from xml.etree.ElementTree import Element, SubElement, indent, tostring

from .layout import INDEPENDENT_3
from .native import (
    C_LIBRARIES,
    PYTHON_RECORD,
    SHIM3_SOURCE,
    cached_plant_kernel,
    compile_library,
    compile_shim,
    default_cache_dir,
    python_record,
)
from .reproducible_zip import write_zip
from .table import Variable, number_text
from .vendoring import ROOT_PACKAGE, module_file, read_index, vendored_modules, write_index

__all__ = ["FmuSpec", "FMU_SPECS", "FMI_VERSIONS", "build_fmu", "build_all", "cached_fmu",
           "cache_folder_name", "cached_plant_kernel", "model_description_xml",
           "model_description_xml3", "vendored_modules"]

_FMUS_DIR = Path(__file__).resolve().parent
#: The builder's own sources: they decide an FMU's bytes as much as the vendored ones.
_BUILDER_SOURCES = tuple(_FMUS_DIR / f for f in
                         ("build.py", "native.py", "vendoring.py", "reproducible_zip.py",
                          "status_shim.c", "shim_python.h"))


@dataclass(frozen=True)
class FmuSpec:
    """What goes into one FMU.

    Parameters
    ----------
    model_identifier : str
        FMI model identifier, the class name and the ``.fmu`` file name.
    key : str
        The FMU's short name (``plant``, ``csmc``, ...): its key in
        :data:`FMU_SPECS` and the stem of its vendored package name.
    slave_module : str
        Module of the slave class, relative to the ``flexlink`` package
        (``fmus.plant.slave``).
    """

    model_identifier: str
    key: str
    slave_module: str

    def _modules(self, fmi: int = 2) -> list[tuple[str, str]]:
        """``(vendored relative path, module)`` of every vendored module.

        FMI 3.0: the same modules, and those of the FMI 3.0 skeleton, which is
        vendored as ``fmus/skeleton.py`` (the slaves import it by that name).
        """
        found = set(vendored_modules(f"{ROOT_PACKAGE}.{self.slave_module}"))
        if fmi == 3:
            found |= set(vendored_modules(_SKELETON3)) - {_SKELETON3}
        return [(str(Path(*m.split(".")[1:]).with_suffix(".py")), m) for m in sorted(found)]

    def source_files(self, modules: list[tuple[str, str]] | None = None,
                     fmi: int = 2) -> dict[str, Path]:
        """Map of vendored relative paths to source files (``Path()``: an empty marker)."""
        files = {rel: module_file(m) for rel, m in modules or self._modules(fmi)}
        if fmi == 3:
            files["fmus/skeleton.py"] = module_file(_SKELETON3)
        # Package markers for the root and every folder that holds a module.
        files["__init__.py"] = Path()
        for rel in list(files):
            parts = Path(rel).parts[:-1]
            for i in range(len(parts)):
                files.setdefault(str(Path(*parts[: i + 1], "__init__.py")), Path())
        if "fmus/skeleton.py" not in files:
            raise ValueError(f"{self.slave_module} does not import the FMU skeleton")
        return dict(sorted(files.items()))

    def source_hash(self, index: Path | None = None, fmi: int = 2) -> str:
        """Hash of everything that determines the FMU's content.

        ``index`` (a JSON file, e.g. in the FMU cache) remembers the vendored
        files and their hash from the last call: deriving the module list parses
        every module (tens of ms), while the list can only change if one of its
        files changed, which the hash over them shows. So a start-up whose
        sources did not change reads the files and parses none.
        """
        _check_fmi(fmi)
        entry = self.key if fmi == 2 else f"{self.key}-fmi{fmi}"
        known = read_index(index).get(entry) if index is not None else None
        if known is not None:
            try:
                files = {rel: Path(path) for rel, path in known["files"]}
                # the same files (not another install's), with the same contents
                if (all(str(module_file(m)) == str(files[r]) for r, m in known["modules"])
                        and _digest(files, self.key, fmi) == known["hash"]):
                    return known["hash"]
            except (OSError, KeyError, TypeError, ValueError, AttributeError):
                pass  # moved or changed sources: derive again
        modules = self._modules(fmi)
        files = self.source_files(modules, fmi)
        digest = _digest(files, self.key, fmi)
        if index is not None:
            write_index(index, entry, {"files": [[r, str(p)] for r, p in files.items()],
                                       "modules": modules, "hash": digest})
        return digest

    def slave_class(self):
        module = __import__(f"{ROOT_PACKAGE}.{self.slave_module}",
                            fromlist=[self.model_identifier])
        return getattr(module, self.model_identifier)


def _digest(files: dict[str, Path], key: str, fmi: int = 2) -> str:
    digest = hashlib.sha256()
    if fmi == 2:
        import pythonfmu

        digest.update(f"pythonfmu {pythonfmu.__version__}\n".encode())
    else:
        import pythonfmu3

        digest.update(f"FMI {fmi}, pythonfmu3 {pythonfmu3.__version__}\n".encode())
        digest.update(SHIM3_SOURCE.read_bytes())
    for source in _BUILDER_SOURCES:
        digest.update(source.read_bytes())
    for source, _ in C_LIBRARIES.get(key, ()):
        digest.update(source.read_bytes())
    for rel, path in files.items():
        digest.update(rel.encode())
        digest.update(path.read_bytes() if path != Path() else b"")
    return digest.hexdigest()


#: The FMI standards an FMU can be built for (``--fmi``).
FMI_VERSIONS = (2, 3)
#: The FMI 3.0 skeleton, vendored as ``fmus/skeleton.py`` into an FMI 3.0 FMU.
_SKELETON3 = f"{ROOT_PACKAGE}.fmus.skeleton3"


def _check_fmi(fmi: int) -> None:
    if fmi not in FMI_VERSIONS:
        raise ValueError(f"fmi = {fmi!r}: allowed are {', '.join(map(str, FMI_VERSIONS))}")


FMU_SPECS: dict[str, FmuSpec] = {
    spec.key: spec for spec in (
        FmuSpec("FlexlinkPlant", "plant", "fmus.plant.slave"),
        FmuSpec("FlexlinkCsmc", "csmc", "fmus.controllers.slave"),
        FmuSpec("FlexlinkFsmc", "fsmc", "fmus.controllers.slave"),
        FmuSpec("FlexlinkObserver", "observer", "fmus.observer.slave"),
        FmuSpec("FlexlinkKalmanObserver", "kalman_observer", "fmus.observer.slave"),
        FmuSpec("FlexlinkEncoder", "encoder", "fmus.encoder.slave"),
    )
}

# ------------------------------------------------------------------- units
_BASE_UNITS: dict[str, dict[str, int]] = {
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
    "rad/s2": {"rad": 1, "s": -2},
    "m": {"m": 1},
    "m/s": {"m": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2},
    "kg": {"kg": 1},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "Pa": {"kg": 1, "m": -1, "s": -2},
    "J": {"kg": 1, "m": 2, "s": -2},
    "s": {"s": 1},
    "1/s": {"s": -1},
    "rad2/s3": {"rad": 2, "s": -3},
    "m2/s3": {"m": 2, "s": -3},
}


def _format(value, type_: str) -> str:
    """A value as the model description writes it (shortest exact text for numbers)."""
    if type_ == "Boolean" or isinstance(value, bool):
        return "true" if value else "false"
    if type_ == "Real":
        return number_text(float(value))
    return str(value)



def _variable_attributes(vr: int, var) -> dict[str, str]:
    """The attributes of a variable's element common to FMI 2.0 and 3.0."""
    attrs = {
        "name": var.name,
        "valueReference": str(vr),
        "description": var.description,
        "causality": var.causality,
        "variability": var.resolved_variability,
    }
    if var.initial is not None:
        attrs["initial"] = var.initial
    return attrs

def model_description_xml(slave_class, model_identifier: str, guid: str, version: str) -> bytes:
    """Write an FMI 2.0 co-simulation model description from a slave class.

    What it says comes from the class: ``VARIABLES`` (value references are the
    positions in the table, as :class:`~flexlink.fmus.skeleton.TableSlave`
    registers them), ``description``, ``author``, ``license``,
    ``CO_SIMULATION_FLAGS``, ``DEFAULT_EXPERIMENT`` and ``log_categories``.
    """
    import pythonfmu

    variables: tuple[Variable, ...] = slave_class.VARIABLES

    root = Element(
        "fmiModelDescription",
        {
            "fmiVersion": "2.0",
            "modelName": model_identifier,
            "guid": guid,
            "description": slave_class.description,
            "author": slave_class.author,
            "version": version,
            "license": slave_class.license,
            "generationTool": f"flexlink {version} (pythonfmu {pythonfmu.__version__})",
            "variableNamingConvention": "flat",
            "numberOfEventIndicators": "0",
        },
    )
    flags = {k: _format(v, "Integer") for k, v in slave_class.CO_SIMULATION_FLAGS.items()}
    SubElement(root, "CoSimulation", {"modelIdentifier": model_identifier, **flags})
    units = sorted({v.unit for v in variables if v.unit})
    if units:
        defs = SubElement(root, "UnitDefinitions")
        for unit in units:
            node = SubElement(defs, "Unit", {"name": unit})
            SubElement(node, "BaseUnit", {k: str(e) for k, e in _BASE_UNITS[unit].items()})
    cats = SubElement(root, "LogCategories")
    for name, text in slave_class.log_categories.items():
        SubElement(cats, "Category", {"name": name, "description": text})
    SubElement(root, "DefaultExperiment",
               {k: _format(v, "Real") for k, v in slave_class.DEFAULT_EXPERIMENT.items()})
    mv = SubElement(root, "ModelVariables")
    index = {}
    for vr, var in enumerate(variables):
        index[var.name] = vr + 1
        attrs = _variable_attributes(vr, var)
        sv = SubElement(mv, "ScalarVariable", attrs)
        type_attrs = {}
        if var.unit:
            type_attrs["unit"] = var.unit
        for bound in ("min", "max"):
            if getattr(var, bound) is not None:
                type_attrs[bound] = _format(getattr(var, bound), var.type)
        if var.causality in ("parameter", "input"):
            type_attrs["start"] = _format(var.start, var.type)
        SubElement(sv, var.type, type_attrs)
    ms = SubElement(root, "ModelStructure")
    outputs = [v for v in variables if v.causality == "output"]
    if outputs:
        node = SubElement(ms, "Outputs")
        for var in outputs:
            deps = " ".join(str(index[d]) for d in var.depends_on)
            attrs = {"index": str(index[var.name]), "dependencies": deps}
            if var.depends_on:
                attrs["dependenciesKind"] = " ".join("dependent" for _ in var.depends_on)
            SubElement(node, "Unknown", attrs)
        init = SubElement(ms, "InitialUnknowns")
        for var in outputs:
            # Initial values follow from the parameters (and, with feedthrough,
            # from the inputs): no dependencies attribute means "all knowns".
            SubElement(init, "Unknown", {"index": str(index[var.name])})
    indent(root, space="  ")
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + tostring(root, encoding="utf-8") + b"\n"


#: FMI 2.0's capability flags -> FMI 3.0's name of each (None: FMI 3.0 has no such flag:
#: inputs are held unless intermediate update is provided; there are no asynchronous
#: steps and no memory-management callbacks).
_FLAGS_3 = {
    "needsExecutionTool": "needsExecutionTool",
    "canHandleVariableCommunicationStepSize": "canHandleVariableCommunicationStepSize",
    "canInterpolateInputs": None,
    "maxOutputDerivativeOrder": "maxOutputDerivativeOrder",
    "canRunAsynchronuously": None,
    "canBeInstantiatedOnlyOncePerProcess": "canBeInstantiatedOnlyOncePerProcess",
    "canNotUseMemoryManagementFunctions": None,
    "canGetAndSetFMUstate": "canGetAndSetFMUState",
    "canSerializeFMUstate": "canSerializeFMUState",
    "providesDirectionalDerivative": "providesDirectionalDerivative",
}
#: FMI 3.0 flags with no FMI 2.0 counterpart: none of these features is offered.
_ONLY_IN_3 = {"providesAdjointDerivatives": False, "hasEventMode": False,
              "providesIntermediateUpdate": False,
              "canReturnEarlyAfterIntermediateUpdate": False}
#: The FMI 3.0 element of each table type.
_TYPE_3 = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String"}


def model_description_xml3(slave_class, model_identifier: str, token: str,
                           version: str) -> bytes:
    """Write an FMI 3.0 co-simulation model description from a slave class.

    The same content as :func:`model_description_xml`'s, in FMI 3.0's terms:
    ``Float64``/``Int32``/``Boolean``/``String`` variables (units on ``Float64``
    only, as FMI 3.0 has them; a ``String``'s start value is a ``Start`` element),
    the capability flags renamed (:data:`_FLAGS_3`), the instantiation token for
    the GUID, and a ``ModelStructure`` naming value references: each output with
    its declared feedthrough as ``dependencies`` (empty: none), and every output as
    an initial unknown.
    """
    import pythonfmu3

    variables: tuple[Variable, ...] = slave_class.VARIABLES
    root = Element(
        "fmiModelDescription",
        {
            "fmiVersion": "3.0",
            "modelName": model_identifier,
            "instantiationToken": token,
            "description": slave_class.description,
            "author": slave_class.author,
            "version": version,
            "license": slave_class.license,
            "generationTool": f"flexlink {version} (pythonfmu3 {pythonfmu3.__version__})",
            "variableNamingConvention": "flat",
        },
    )
    flags = {_FLAGS_3[k]: _format(v, "Integer")
             for k, v in slave_class.CO_SIMULATION_FLAGS.items() if _FLAGS_3[k]}
    flags.update({k: _format(v, "Boolean") for k, v in _ONLY_IN_3.items()})
    SubElement(root, "CoSimulation", {"modelIdentifier": model_identifier, **flags})
    units = sorted({v.unit for v in variables if v.unit and v.type == "Real"} | {"s"})
    if units:
        defs = SubElement(root, "UnitDefinitions")
        for unit in units:
            node = SubElement(defs, "Unit", {"name": unit})
            SubElement(node, "BaseUnit", {k: str(e) for k, e in _BASE_UNITS[unit].items()})
    cats = SubElement(root, "LogCategories")
    for name, text in slave_class.log_categories.items():  # FMI 3.0's status names
        SubElement(cats, "Category", {"name": name, "description": text.replace("fmi2", "fmi3")})
    SubElement(root, "DefaultExperiment",
               {k: _format(v, "Real") for k, v in slave_class.DEFAULT_EXPERIMENT.items()})
    mv = SubElement(root, "ModelVariables")
    for vr, var in enumerate(variables):
        attrs = _variable_attributes(vr, var)
        if var.unit and var.type == "Real":
            attrs["unit"] = var.unit
        for bound in ("min", "max"):
            if getattr(var, bound) is not None:
                attrs[bound] = _format(getattr(var, bound), var.type)
        has_start = var.causality in ("parameter", "input")
        if has_start and var.type != "String":
            attrs["start"] = _format(var.start, var.type)
        node = SubElement(mv, _TYPE_3[var.type], attrs)
        if has_start and var.type == "String":
            SubElement(node, "Start", {"value": str(var.start)})
    # FMI 3.0 wants its independent variable declared; after the table's, so that
    # value references stay the table positions (as in the FMI 2.0 twin)
    SubElement(mv, "Float64", {"name": INDEPENDENT_3, "valueReference": str(len(variables)),
                               "description": "Simulation time", "causality": "independent",
                               "variability": "continuous", "unit": "s"})
    ms = SubElement(root, "ModelStructure")
    vr_of = {var.name: vr for vr, var in enumerate(variables)}
    outputs = [v for v in variables if v.causality == "output"]
    for var in outputs:
        attrs = {"valueReference": str(vr_of[var.name]),
                 "dependencies": " ".join(str(vr_of[d]) for d in var.depends_on)}
        if var.depends_on:
            attrs["dependenciesKind"] = " ".join("dependent" for _ in var.depends_on)
        SubElement(ms, "Output", attrs)
    for var in outputs:
        # as in FMI 2.0: no dependencies attribute, the initial values depend on all knowns
        SubElement(ms, "InitialUnknown", {"valueReference": str(vr_of[var.name])})
    indent(root, space="  ")
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + tostring(root, encoding="utf-8") + b"\n"


def _vendor(spec: FmuSpec, stage: Path, package: str, fmi: int = 2) -> Path:
    pkg = stage / package
    for rel, src in spec.source_files(fmi=fmi).items():
        dst = pkg / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        if src == Path():
            dst.write_text('"""Vendored by flexlink.fmus.build."""\n')
        else:
            shutil.copyfile(src, dst)
    return pkg


def build_fmu(spec: FmuSpec, dest_dir: Path, fmi: int = 2) -> Path:
    """Build one FMU for FMI ``fmi`` (2 or 3) into ``dest_dir``; return the ``.fmu`` path.

    The result depends only on the sources (and the pythonfmu or pythonfmu3
    version) and on the building Python's record
    (:func:`~flexlink.fmus.native.python_record`).
    """
    _check_fmi(fmi)
    if fmi == 3:
        return _build_fmu3(spec, Path(dest_dir))
    from pythonfmu.builder import FmuBuilder

    import flexlink

    digest = spec.source_hash()
    package = f"flexlink_{spec.key}_{digest[:12]}"
    dest_dir = Path(dest_dir)
    dest_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="flexlink_build_") as tmp:
        tmp_path = Path(tmp)
        stage = tmp_path / "stage"
        stage.mkdir()
        vendored = _vendor(spec, stage, package)
        _add_matrix_exponentials(spec, vendored)
        module = spec.slave_module
        script = stage / f"{spec.model_identifier}.py"
        script.write_text(
            f'"""FMU entry point generated by flexlink.fmus.build."""\n'
            f"from {package}.fmus.skeleton import pin_module_globals\n"
            f"from {package}.{module} import {spec.model_identifier}\n\n"
            f"pin_module_globals(globals())\n"
            f'__all__ = ["{spec.model_identifier}"]\n'
        )
        built = FmuBuilder.build_FMU(script, dest=tmp_path / "out", project_files=[vendored])
        sys.modules.pop(spec.model_identifier, None)
        xml = model_description_xml(
            spec.slave_class(),
            spec.model_identifier,
            guid="{" + str(uuid.uuid5(uuid.NAMESPACE_URL, f"flexlink:{digest}")) + "}",
            version=flexlink.__version__,
        )
        target = dest_dir / f"{spec.model_identifier}.fmu"
        shim = compile_shim(tmp_path)
        extra = {f"binaries/linux64/{name}": compile_library(source, tmp_path / name)
                 for source, name in C_LIBRARIES.get(spec.key, ())}
        extra[f"resources/{PYTHON_RECORD}"] = python_record()
        _rewrite_archive(Path(built), target, xml, spec.model_identifier, shim, extra)
    return target


#: Where an FMI 3.0 FMU's Linux binaries are (FMI 3.0 names platforms as tuples).
PLATFORM_3 = "x86_64-linux"


def _build_fmu3(spec: FmuSpec, dest_dir: Path) -> Path:
    """:func:`build_fmu` for FMI 3.0: the same vendored slave, pythonfmu3's runtime.

    The entry script and the vendored package are named after the FMU, the
    standard and the hash of the sources (``FlexlinkPlant_fmi3_<hash>``,
    ``flexlink3_plant_<hash>``): pythonfmu3's runtime imports the script by its
    module name once per process, so names shared with another FMU (the FMI 2.0
    twin, another version) would hand one FMU the other's classes.
    """
    from pythonfmu3.builder import FmuBuilder

    import flexlink

    digest = spec.source_hash(fmi=3)
    package = f"flexlink3_{spec.key}_{digest[:12]}"
    script_module = f"{spec.model_identifier}_fmi3_{digest[:12]}"
    dest_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="flexlink_build3_") as tmp:
        tmp_path = Path(tmp)
        stage = tmp_path / "stage"
        stage.mkdir()
        vendored = _vendor(spec, stage, package, fmi=3)
        _add_matrix_exponentials(spec, vendored)
        script = stage / f"{script_module}.py"
        # pythonfmu3 finds the slave class by a line "class <name>(... Fmi3Slave ...):"
        script.write_text(
            f'"""FMU entry point generated by flexlink.fmus.build (FMI 3.0)."""\n'
            f"from pythonfmu3 import Fmi3Slave\n\n"
            f"from {package}.{spec.slave_module} import {spec.model_identifier} as _Slave\n\n\n"
            f"class {spec.model_identifier}(_Slave, Fmi3Slave):\n"
            f'    """The class pythonfmu3\'s runtime instantiates: the vendored slave."""\n\n\n'
            f'__all__ = ["{spec.model_identifier}"]\n'
        )
        try:
            built = FmuBuilder.build_FMU(script, dest=tmp_path / "out", project_files=[vendored])
        finally:  # the build imported them from the stage, which is about to go
            for name in [m for m in sys.modules
                         if m.split(".")[0] in (package, script_module)]:
                del sys.modules[name]
        xml = model_description_xml3(
            spec.slave_class(),
            spec.model_identifier,
            token="{" + str(uuid.uuid5(uuid.NAMESPACE_URL, f"flexlink:{digest}")) + "}",
            version=flexlink.__version__,
        )
        target = dest_dir / f"{spec.model_identifier}.fmu"
        extra = {f"binaries/{PLATFORM_3}/{name}": compile_library(source, tmp_path / name)
                 for source, name in C_LIBRARIES.get(spec.key, ())}
        extra[f"resources/{PYTHON_RECORD}"] = python_record()
        buffer = io.BytesIO()
        with zipfile.ZipFile(built) as zin:
            entries = {info.filename: zin.read(info) for info in zin.infolist()
                       if info.filename != "modelDescription.xml" and not info.is_dir()}
        entries["modelDescription.xml"] = xml
        # pythonfmu3's runtime moves aside; the shim takes its name and loads it.
        runtime = f"binaries/{PLATFORM_3}/{spec.model_identifier}"
        entries[f"{runtime}_pythonfmu3.so"] = entries.pop(f"{runtime}.so")
        entries[f"{runtime}.so"] = compile_shim(tmp_path, SHIM3_SOURCE)
        entries.update(extra)
        entries.update(_bytecode(entries))
        write_zip(buffer, entries, executable=lambda name: name.startswith("binaries/"))
        target.write_bytes(buffer.getvalue())
    return target


#: Parameter sets, besides the defaults, whose matrix exponentials an FMU ships
#: (the plant: the paper's one-mode scenarios; the recording steps in Python. The
#: controllers: their one-step prediction, which the Jacobi parameter set turns on.
#: The observer: its default kind and the Kalman kind's ZOH and process-noise
#: exponentials, which do not depend on the noise densities).
_EXPONENTIAL_RUNS: dict[str, tuple[dict, ...]] = {
    "plant": ({"use_compiled_kernel": False},
              {"use_compiled_kernel": False, "n_modes": 1}),
    "csmc": ({"predict_steps": 1},),
    "fsmc": ({"predict_steps": 1},),
    "observer": ({}, {"kind": "kalman"}, {"kind": "kalman", "model_modes": 1}),
    "kalman_observer": ({}, {"model_modes": 1}),
}


def _add_matrix_exponentials(spec: FmuSpec, vendored: Path) -> None:
    """Ship the matrix exponentials of the FMU's default runs (no scipy at start-up).

    Runs the slave (from the sources) for one step of its default experiment at
    its default parameters (and :data:`_EXPONENTIAL_RUNS`), and its
    ``exponentials_later(step)`` if it has one, records what it exponentiates with
    scipy, and writes the table of :mod:`flexlink.fmus.matrix_exponential` into the
    vendored package.
    """
    from . import matrix_exponential

    slave_class = spec.slave_class()
    step = float(slave_class.DEFAULT_EXPERIMENT["stepSize"])
    with matrix_exponential.recording() as record:
        for parameters in _EXPONENTIAL_RUNS.get(spec.key, ({},)):
            slave = slave_class(instance_name="build")
            setters = {"Real": slave.set_real, "Integer": slave.set_integer,
                       "Boolean": slave.set_boolean, "String": slave.set_string}
            slave.setup_experiment(0.0, None, None)
            slave.enter_initialization_mode()
            for vr, var in enumerate(slave.VARIABLES):  # value reference = table position
                if var.name in parameters:
                    setters[var.type]([vr], [parameters[var.name]])
            ok = slave.exit_initialization_mode() and slave.do_step(0.0, step)
            if not ok:
                messages = "; ".join(m.msg for m in slave.log_queue)
                raise RuntimeError(f"{spec.model_identifier} {parameters}: {messages}")
            # what a run exponentiates later than its first step (the controllers' lag
            # correction, designed when a master first hands the inputs a step late)
            getattr(slave, "exponentials_later", lambda step: None)(step)
    if record:
        (vendored / "fmus" / matrix_exponential.TABLE_NAME).write_bytes(
            matrix_exponential.table_bytes(record))


def _bytecode(entries: dict[str, bytes]) -> dict[str, bytes]:
    """Byte-code of every Python source under ``resources/``, compiled once at build time.

    Unchecked hash-based ``.pyc`` files (PEP 552) in ``__pycache__``: the import
    system loads them without looking at the sources (whose timestamps in an
    extracted FMU mean nothing), so no module is compiled at run time. They hold
    no timestamp and no build path (the archive name is the recorded file name;
    the import system sets the real one on loading), so the same sources give the
    same bytes. They serve the building interpreter's version (``cache_tag``);
    another one compiles the sources as before.
    """
    import py_compile

    out = {}
    with tempfile.TemporaryDirectory(prefix="flexlink_pyc_") as tmp:
        for name, source in entries.items():
            if not (name.startswith("resources/") and name.endswith(".py")):
                continue
            src, pyc = Path(tmp) / "source.py", Path(tmp) / "source.pyc"
            src.write_bytes(source)
            py_compile.compile(
                str(src), cfile=str(pyc), dfile=name, doraise=True, optimize=0,
                invalidation_mode=py_compile.PycInvalidationMode.UNCHECKED_HASH)
            out[importlib.util.cache_from_source(name, optimization="")] = pyc.read_bytes()
    return out


def _rewrite_archive(
    src: Path, dst: Path, model_description: bytes, model_identifier: str, shim: bytes,
    extra: dict[str, bytes],
) -> None:
    buffer = io.BytesIO()
    runtime = f"binaries/linux64/{model_identifier}.so"
    with zipfile.ZipFile(src) as zin:
        entries = {
            info.filename: zin.read(info)
            for info in zin.infolist()
            if info.filename != "modelDescription.xml" and not info.is_dir()
        }
    entries["modelDescription.xml"] = model_description
    # pythonfmu's runtime moves aside; the shim takes its name and loads it.
    entries[f"binaries/linux64/{model_identifier}_pythonfmu.so"] = entries.pop(runtime)
    entries[runtime] = shim
    entries.update(extra)
    entries.update(_bytecode(entries))
    write_zip(buffer, entries, executable=lambda name: name.startswith("binaries/"))
    dst.write_bytes(buffer.getvalue())


def build_all(dest_dir: Path, names: list[str] | None = None, fmi: int = 2
              ) -> dict[str, Path]:
    """Build the named FMUs (all by default) for FMI ``fmi`` into ``dest_dir``."""
    _check_fmi(fmi)
    chosen = list(FMU_SPECS) if not names else names
    unknown = [n for n in chosen if n not in FMU_SPECS]
    if unknown:
        raise ValueError(f"unknown FMU(s) {unknown}: allowed are {sorted(FMU_SPECS)}")
    return {name: build_fmu(FMU_SPECS[name], dest_dir, fmi) for name in chosen}


def cache_folder_name(source_hash: str) -> str:
    """The cache folder of the FMUs built from sources of ``source_hash`` by this
    Python: two Pythons sharing a cache each get FMUs that record themselves
    (:func:`~flexlink.fmus.native.python_record`)."""
    return hashlib.sha256(source_hash.encode() + python_record()).hexdigest()[:16]


def cached_fmu(name: str, cache_dir: Path | None = None, fmi: int = 2) -> Path:
    """Path of the FMU ``name`` for FMI ``fmi`` built from the current sources, building
    if needed."""
    if name not in FMU_SPECS:
        raise ValueError(f"unknown FMU {name!r}: allowed are {sorted(FMU_SPECS)}")
    _check_fmi(fmi)
    spec = FMU_SPECS[name]
    root = (cache_dir or default_cache_dir()) / "fmus"
    source_hash = spec.source_hash(index=root / "vendored-modules.json", fmi=fmi)
    folder = root / cache_folder_name(source_hash)
    target = folder / f"{spec.model_identifier}.fmu"
    if not target.exists():
        # 3 to 6 s an FMU, once per version of the sources: said, not silent
        standard = "" if fmi == 2 else f" FMI {fmi}.0"
        print(f"flexlink: building the {name}{standard} FMU ({spec.model_identifier}) on first "
              "use of these sources ...", end="", file=sys.stderr, flush=True)
        started = time.monotonic()
        folder.mkdir(parents=True, exist_ok=True)
        try:
            with tempfile.TemporaryDirectory(dir=folder) as tmp:
                built = build_fmu(spec, Path(tmp), fmi)
                built.replace(target)  # atomic: concurrent builders never see half a file
        finally:
            print(f" {'done' if target.exists() else 'failed'} in "
                  f"{time.monotonic() - started:.1f} s", file=sys.stderr, flush=True)
    return target
