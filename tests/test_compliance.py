"""``flexlink fmus check``: passes on our five FMUs, fails (naming the check) on broken ones."""

from __future__ import annotations

import json
import re
import shutil
import zipfile
from pathlib import Path

import pytest
from click.testing import CliRunner

from flexlink.cli import main
from flexlink.compliance import RUNTIME_CHECKS, STATIC_CHECKS, check_fmu

_ALL = set(STATIC_CHECKS) | set(RUNTIME_CHECKS)

_BROKEN_SLAVE = '''
import ctypes
import math

from pythonfmu import Fmi2Causality, Fmi2Slave, Real

MODE = "{mode}"


class {name}(Fmi2Slave):
    author = "flexlink tests"
    description = "A deliberately broken FMU ({mode})"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u = 0.5
        self.y = 0.0
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        if MODE == "nan" and current_time > 0.002:
            self.y = math.nan
        elif MODE == "segv":
            ctypes.string_at(0)  # a NULL dereference: SIGSEGV inside fmi2DoStep
        else:
            self.y = 2.0 * self.u
        return True
'''


@pytest.fixture(scope="module")
def broken_fmus(tmp_path_factory) -> dict[str, Path]:
    """Small pythonfmu FMUs that return NaN or crash in doStep."""
    from pythonfmu.builder import FmuBuilder

    root = tmp_path_factory.mktemp("broken")
    out = {}
    for mode, name in (("nan", "ReturnsNaN"), ("segv", "CrashesInDoStep")):
        script = root / f"{name}.py"
        script.write_text(_BROKEN_SLAVE.format(mode=mode, name=name))
        out[mode] = Path(FmuBuilder.build_FMU(script, dest=root / "out"))
    return out


@pytest.fixture(scope="module")
def reference_dir(all_fmus, tmp_path_factory) -> Path:
    from flexlink.export import write_reference_run

    out = tmp_path_factory.mktemp("refs")
    for key, path in all_fmus.items():
        write_reference_run(key, path, out, stop=0.2, loop_fmus=all_fmus)
    return out


def _statuses(report) -> dict[str, str]:
    return {r.name: r.status for r in report["checks"]}


def test_check_passes_on_our_six_fmus(all_fmus, fmu_cache, reference_dir, monkeypatch):
    monkeypatch.setenv("FLEXLINK_CACHE", str(fmu_cache))  # the default FMUs: built already
    result = CliRunner().invoke(main, ["fmus", "check", "--json", "--ref-dir",
                                       str(reference_dir)])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    assert data["passed"] is True
    assert [f["fmu"] for f in data["fmus"]] == ["plant", "csmc", "fsmc", "observer",
                                                 "kalman_observer", "encoder"]
    for fmu in data["fmus"]:
        checks = {c["name"]: c for c in fmu["checks"]}
        assert set(checks) == _ALL
        assert {c["status"] for c in checks.values()} == {"pass"}, fmu
        assert all(c["detail"] for c in checks.values())
        # the claims are tested, not just declared
        assert "identical (max rel. diff 0)" in checks["state.rollback"]["detail"]
        assert "max rel. diff 0" in checks["instances"]["detail"]
        assert "fmi2Error" in checks["forbidden.set-output"]["detail"]
        assert "fmi2Error" in checks["forbidden.non-finite-input"]["detail"]
        growth = float(re.search(r"grew (-?[\d.]+) MB", checks["repeated"]["detail"])[1])
        assert growth < 5.0
        assert re.search(r"max error 0 x the tolerance", checks["reference-run"]["detail"])


def test_reference_run_is_skipped_not_passed_without_reference(all_fmus, tmp_path):
    report = check_fmu(all_fmus["plant"], checks=["reference-run"])
    assert [(r.name, r.status) for r in report.results] == [("reference-run", "skip")]
    report = check_fmu(all_fmus["plant"], ref_dir=tmp_path, checks=["reference-run"])
    assert report.result("reference-run").status == "skip"
    assert "no FlexlinkPlant_ref.csv" in report.result("reference-run").detail


def test_reference_run_fails_on_a_tampered_reference(all_fmus, reference_dir, tmp_path):
    for f in reference_dir.glob("FlexlinkPlant_*"):
        shutil.copy(f, tmp_path / f.name)
    ref = tmp_path / "FlexlinkPlant_ref.csv"
    lines = ref.read_text().splitlines()
    row = lines[100].split(",")
    row[1] = repr(float(row[1]) + 1e-3)  # theta off by 1 mrad at one point
    lines[100] = ",".join(row)
    ref.write_text("\n".join(lines) + "\n")
    report = check_fmu(all_fmus["plant"], ref_dir=tmp_path, checks=["reference-run"])
    result = report.result("reference-run")
    assert result.status == "fail"
    assert result.detail.endswith("at theta")


def _without_initial_unknown(fmu: Path, dest: Path, index: int) -> Path:
    with zipfile.ZipFile(fmu) as zin, zipfile.ZipFile(dest, "w") as zout:
        for info in zin.infolist():
            data = zin.read(info)
            if info.filename == "modelDescription.xml":
                text = data.decode()
                head, sep, tail = text.partition("<InitialUnknowns>")
                entry = f'<Unknown index="{index}" />'
                assert entry in tail
                data = (head + sep + tail.replace(entry, "", 1)).encode()
            zout.writestr(info, data)
    return dest


def _theta(fmu: Path):
    """The plant's ``theta`` in its model description (FMI 2.0 index from 1, and the
    value reference)."""
    from fmpy import read_model_description

    variables = read_model_description(str(fmu)).modelVariables
    index = next(i for i, v in enumerate(variables, start=1) if v.name == "theta")
    return index, variables[index - 1].valueReference


def test_check_fails_on_an_output_missing_from_initial_unknowns(all_fmus, tmp_path):
    # drop theta, an output, from InitialUnknowns
    broken = _without_initial_unknown(all_fmus["plant"], tmp_path / "FlexlinkPlant.fmu",
                                      _theta(all_fmus["plant"])[0])
    report = check_fmu(broken, checks=list(STATIC_CHECKS))
    result = report.result("structure.initial-unknowns")
    assert result.status == "fail"
    assert result.detail == 'output(s) neither in InitialUnknowns nor initial="exact": theta'
    assert report.result("fmpy-validation").status == "fail"
    assert report.result("structure.outputs").status == "pass"
    assert report.result("structure.units").status == "pass"
    # and through the CLI: the table names the check, the exit status is 1
    result = CliRunner().invoke(main, ["fmus", "check", str(broken)])
    assert result.exit_code == 1
    row = next(line for line in result.output.splitlines()
               if "structure.initial-unknowns" in line)
    assert "FAIL" in row and "theta" in row
    assert re.search(r"\d+ passed, [1-9]\d* failed", result.output)


def test_check_fails_on_a_model_that_returns_nan(broken_fmus):
    report = check_fmu(broken_fmus["nan"], checks=["lifecycle", "instances", "reset"])
    for name in ("lifecycle", "instances", "reset"):
        result = report.result(name)
        assert result.status == "fail", result
        assert "output y = nan after fmi2DoStep to t = 0.00" in result.detail


def test_check_fails_on_a_model_that_crashes_in_do_step(broken_fmus):
    """A SIGSEGV inside fmi2DoStep fails the check it was in; the checker lives on and
    a fresh worker runs the next checks (which report their own findings)."""
    report = check_fmu(broken_fmus["segv"],
                       checks=["lifecycle", "forbidden.set-output", "structure.units"])
    assert report.result("lifecycle").status == "fail"
    assert report.result("lifecycle").detail.startswith(
        "the FMU crashed the process (SIGSEGV)")
    # setting an output is accepted by a bare pythonfmu slave: found after the crash
    assert report.result("forbidden.set-output").status == "fail"
    assert report.result("forbidden.set-output").detail == (
        "fmi2SetReal(output y) was accepted (fmi2OK)")
    assert report.result("structure.units").status == "pass"
    result = CliRunner().invoke(main, ["fmus", "check", "--json", str(broken_fmus["segv"])])
    assert result.exit_code == 1
    data = json.loads(result.output)
    assert data["passed"] is False
    assert _statuses_named(data)["lifecycle"] == "fail"


def _statuses_named(data: dict) -> dict[str, str]:
    (fmu,) = data["fmus"]
    return {c["name"]: c["status"] for c in fmu["checks"]}


def test_unknown_fmu_argument_is_a_usage_error():
    result = CliRunner().invoke(main, ["fmus", "check", "no-such-fmu"])
    assert result.exit_code == 2
    assert ("neither an .fmu file nor one of csmc, encoder, fsmc, kalman_observer, observer, "
            "plant") in result.output


def test_a_check_leaves_nothing_in_the_temp_dir(fmu_cache, tmp_path):
    """The workers extract the FMU into a temporary folder they remove (issue 10, row 12)."""
    import os
    import subprocess
    import sys

    tmp = tmp_path / "tmp"
    tmp.mkdir()
    proc = subprocess.run([sys.executable, "-m", "flexlink", "fmus", "check", "csmc"],
                          capture_output=True, text=True, timeout=600,
                          env={**os.environ, "FLEXLINK_CACHE": str(fmu_cache),
                               "TMPDIR": str(tmp)})
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "0 failed" in proc.stdout
    assert list(tmp.iterdir()) == []


# ------------------------------------------------------------------ FMI 3.0
_BROKEN_SLAVE_3 = '''
import ctypes
import math

from pythonfmu3 import Fmi3Causality, Fmi3Slave, Fmi3Variability, Float64

MODE = "{mode}"


class {name}(Fmi3Slave):
    author = "flexlink tests"
    description = "A deliberately broken FMI 3.0 FMU ({mode})"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u = 0.5
        self.y = 0.0
        self.time = 0.0
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous))
        self.register_variable(Float64("u", causality=Fmi3Causality.input, start=0.5))
        self.register_variable(Float64("y", causality=Fmi3Causality.output))

    def do_step(self, current_time, step_size):
        if MODE == "segv":
            ctypes.string_at(0)  # a NULL dereference: SIGSEGV inside fmi3DoStep
        self.y = math.nan if current_time > 0.002 else 2.0 * self.u
        return True
'''


@pytest.fixture(scope="module")
def fmi3_fmus(fmu_cache) -> dict[str, Path]:
    from flexlink.fmus.build import FMU_SPECS, cached_fmu

    return {key: cached_fmu(key, fmu_cache, fmi=3) for key in FMU_SPECS}


def test_check_passes_on_our_five_fmi3_fmus(all_fmus, fmi3_fmus, fmu_cache, monkeypatch,
                                             tmp_path):
    from flexlink.export import write_reference_run

    for key, path in fmi3_fmus.items():
        write_reference_run(key, path, tmp_path, stop=0.2, loop_fmus=fmi3_fmus)
    monkeypatch.setenv("FLEXLINK_CACHE", str(fmu_cache))
    result = CliRunner().invoke(main, ["fmus", "check", "--fmi", "3", "--json", "--ref-dir",
                                       str(tmp_path), "--cycles", "10"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    for fmu in data["fmus"]:
        checks = {c["name"]: c for c in fmu["checks"]}
        assert set(checks) == _ALL
        assert {c["status"] for c in checks.values()} == {"pass"}, fmu
        assert checks["model-description"]["detail"].startswith("FMI 3.0 co-simulation")
        assert "after fmi3Reset" in checks["reset"]["detail"]
        assert "fmi3Error" in checks["forbidden.set-output"]["detail"]
        assert "fmi3Error" in checks["forbidden.non-finite-input"]["detail"]
        assert re.search(r"max error 0 x the tolerance", checks["reference-run"]["detail"])


def test_check_fails_on_an_fmi3_output_missing_from_initial_unknowns(fmi3_fmus, tmp_path):
    broken = tmp_path / "FlexlinkPlant.fmu"
    with zipfile.ZipFile(fmi3_fmus["plant"]) as zin, zipfile.ZipFile(broken, "w") as zout:
        for info in zin.infolist():
            data = zin.read(info)
            if info.filename == "modelDescription.xml":
                theta = _theta(fmi3_fmus["plant"])[1]
                entry = f'<InitialUnknown valueReference="{theta}" />'.encode()
                assert entry in data
                data = data.replace(entry, b"", 1)
            zout.writestr(info, data)
    report = check_fmu(broken, checks=list(STATIC_CHECKS))
    result = report.result("structure.initial-unknowns")
    assert result.status == "fail"
    assert result.detail == 'output(s) neither in InitialUnknowns nor initial="exact": theta'
    assert report.result("structure.outputs").status == "pass"


@pytest.mark.parametrize(("mode", "name", "said"), [
    ("nan", "ReturnsNaN3", "output y = nan"),
    ("segv", "CrashesInDoStep3", "SIGSEGV"),
])
def test_check_fails_on_a_broken_fmi3_model_naming_the_check(tmp_path, mode, name, said):
    from pythonfmu3.builder import FmuBuilder

    script = tmp_path / f"{name}.py"
    script.write_text(_BROKEN_SLAVE_3.format(mode=mode, name=name))
    fmu = Path(FmuBuilder.build_FMU(script, dest=tmp_path / "out"))
    report = check_fmu(fmu, checks=["model-description", "lifecycle", "reset"])
    assert report.result("model-description").status == "pass"
    for check in ("lifecycle", "reset"):  # every check runs, whatever failed before
        result = report.result(check)
        assert result.status == "fail" and said in result.detail, result.detail
