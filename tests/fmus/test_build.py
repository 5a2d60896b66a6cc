"""fmus/build.py: the vendored modules follow the imports; the model description follows
the slave class (flags, default experiment, ranges)."""

from __future__ import annotations

import json
import re
import sys
import textwrap
from xml.etree.ElementTree import fromstring

import pytest
from flexlink.fmus.build import FMU_SPECS, model_description_xml, vendored_modules
from flexlink.fmus.plant.slave import FlexlinkPlant
from fmpy import read_model_description

PACKAGE = {  # a made-up package: what imports what
    "__init__.py": "",
    "top.py": "from .sub.leaf import f\nfrom . import other\n\ndef g():\n"
              "    from .lazy import h  # inside a function: needed all the same\n",
    "other.py": "import math\nfrom .sub import leaf\n",
    "lazy.py": "",
    "unused.py": "",
    "sub/__init__.py": "",
    "sub/leaf.py": "from ..other import math\n",
    "absolute.py": "import vendtest.other\n",
    "from_init.py": "from . import VERSION\n",
}


@pytest.fixture
def package(tmp_path, monkeypatch):
    for rel, text in PACKAGE.items():
        path = tmp_path / "vendtest" / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text))
    monkeypatch.syspath_prepend(str(tmp_path))
    yield "vendtest"
    for name in [m for m in sys.modules if m.startswith("vendtest")]:
        del sys.modules[name]


def test_vendored_modules_follow_every_relative_import(package):
    assert vendored_modules("vendtest.top", root="vendtest") == (
        "vendtest.lazy", "vendtest.other", "vendtest.sub.leaf", "vendtest.top")


@pytest.mark.parametrize(("module", "fragment"), [
    ("vendtest.absolute", "absolute import of vendtest.other"),
    ("vendtest.from_init", "VERSION is imported from the package vendtest"),
])
def test_imports_a_vendored_package_cannot_serve_are_refused(package, module, fragment):
    with pytest.raises(ValueError, match=fragment):
        vendored_modules(module, root="vendtest")


def test_each_fmu_vendors_its_own_package_and_what_it_imports():
    files = {key: set(spec.source_files()) for key, spec in FMU_SPECS.items()}
    for key, folder in (("plant", "plant"), ("csmc", "controllers"), ("observer", "observer")):
        assert f"fmus/{folder}/slave.py" in files[key] and "fmus/skeleton.py" in files[key]
    assert not any(f.startswith("fmus/controllers") for f in files["plant"])
    assert "nominal.py" in files["observer"] and "nominal.py" not in files["plant"]
    assert "fmus/build.py" not in set().union(*files.values())
    # the encoder needs nothing of the model: the skeleton and its own modules
    assert {f for f in files["encoder"] if not f.endswith("__init__.py")} == {
        "fmus/skeleton.py", "fmus/machine.py", "fmus/table.py", "fmus/lifecycle.py",
        "fmus/layout.py", "fmus/typed_access.py", "fmus/encoder/slave.py", "fmus/encoder/core.py",
        "fmus/encoder/noise.py"}


def test_model_description_options_come_from_the_class(tmp_path):
    class Stiff(FlexlinkPlant):
        CO_SIMULATION_FLAGS = {**FlexlinkPlant.CO_SIMULATION_FLAGS,
                               "canGetAndSetFMUstate": False, "maxOutputDerivativeOrder": 2}
        DEFAULT_EXPERIMENT = {"startTime": 0.0, "stopTime": 2.0, "stepSize": 5e-4}

    for cls in (FlexlinkPlant, Stiff):
        xml = model_description_xml(cls, "FlexlinkPlant", "{0}", "1.0")
        cosim = fromstring(xml).find("CoSimulation").attrib
        for flag, value in cls.CO_SIMULATION_FLAGS.items():
            assert cosim[flag] == (str(value).lower() if isinstance(value, bool) else str(value))
        path = tmp_path / f"{cls.__name__}.xml"
        path.write_bytes(xml)
        md = read_model_description(str(path))  # fmpy's schema validation accepts it
        assert float(md.defaultExperiment.stopTime) == cls.DEFAULT_EXPERIMENT["stopTime"]
        assert md.coSimulation.canGetAndSetFMUstate is cls.CO_SIMULATION_FLAGS[
            "canGetAndSetFMUstate"]
        by_name = {v.name: v for v in md.modelVariables}
        assert by_name["youngs_modulus"].max == "1200000000000"
        assert by_name["theta_start"].min is None


def test_the_cache_index_spares_the_import_walk_until_a_source_changes(tmp_path, monkeypatch):
    from flexlink.fmus import build

    spec, index = FMU_SPECS["observer"], tmp_path / "index.json"
    expected = spec.source_hash()
    assert spec.source_hash(index=index) == expected  # derives and remembers

    def no_walk(*args, **kwargs):
        raise AssertionError("the import walk ran")

    with monkeypatch.context() as m:
        m.setattr(build, "vendored_modules", no_walk)
        assert spec.source_hash(index=index) == expected  # read from the index
        entry = json.loads(index.read_text())
        entry["observer"]["files"][-1][1] = str(tmp_path / "elsewhere.py")  # another install
        index.write_text(json.dumps(entry))
        with pytest.raises(AssertionError, match="the import walk ran"):
            spec.source_hash(index=index)
    assert spec.source_hash(index=index) == expected
    entry = json.loads(index.read_text())
    entry["observer"]["hash"] = "0" * 64  # as if a listed file had changed
    index.write_text(json.dumps(entry))
    with monkeypatch.context() as m:
        m.setattr(build, "vendored_modules", no_walk)
        with pytest.raises(AssertionError, match="the import walk ran"):
            spec.source_hash(index=index)


def test_a_first_use_build_says_so_on_stderr_and_a_cached_fmu_says_nothing(tmp_path, capsys):
    from flexlink.fmus.build import cached_fmu

    path = cached_fmu("csmc", tmp_path)
    err = capsys.readouterr().err
    assert err.startswith("flexlink: building the csmc FMU (FlexlinkCsmc) on first use")
    assert re.search(r" done in \d+\.\d s\n$", err)
    assert cached_fmu("csmc", tmp_path) == path
    assert capsys.readouterr().err == ""


def test_the_recorded_folders_ignore_an_fmus_copy_of_pythonfmu_on_the_path(tmp_path,
                                                                           monkeypatch):
    """A process that has loaded an FMU has its resources (with pythonfmu's Python files,
    not its binaries) first on sys.path: the record, and so the cache folder, must not
    follow it (a worker would build FMUs without a binary)."""
    import importlib

    from flexlink.fmus.native import python_folders

    before = python_folders()
    fake = tmp_path / "resources" / "pythonfmu"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("")
    monkeypatch.syspath_prepend(str(tmp_path / "resources"))
    monkeypatch.delitem(sys.modules, "pythonfmu", raising=False)
    importlib.invalidate_caches()
    assert python_folders() == before
    assert str(tmp_path) not in " ".join(before)
