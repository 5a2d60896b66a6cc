"""``flexlink export``: the bundle for one master and step, what it refuses, its README."""

from __future__ import annotations

import hashlib
import re
import sys
import sysconfig
import zipfile
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from flexlink.fmus.build import FMU_SPECS
from flexlink.orchestrator import parameter_sets
from flexlink.orchestrator.parameter_sets import ParameterSet

from flexlink.cli import main
from flexlink.export import (
    HOST_ENVIRONMENT_TEMPLATE,
    MANIFEST,
    host_environment,
    read_reference_run,
    simulate_ssp_fmpy,
    ssp_parameter_set,
)
from flexlink.export.bundle import foreign_files

#: A Jacobi set at 1 ms inserted by these tests, so that they hold whatever the real
#: table holds (the observer poles of the issue's prototype, no predictor).
TEST_SET = ParameterSet(
    "jacobi", 1e-3,
    {"observer": {"flex_pole_re": -200.0, "flex_pole_im": 458.0, "rigid_pole_1": -400.0,
                  "rigid_pole_2": -500.0}},
    "inserted by tests/test_cli_export.py")


def _with_test_set(monkeypatch) -> None:
    table = [s for s in parameter_sets.VALIDATED_SETS if s.master != "jacobi"] + [TEST_SET]
    monkeypatch.setattr(parameter_sets, "VALIDATED_SETS", tuple(table))


def _bindings(ssp: Path) -> dict[str, object]:
    return {p.name: p.value for p in ssp_parameter_set(ssp).parameters}


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def bundle(fmu_cache, all_fmus, tmp_path_factory):
    """``flexlink export DIR --states true`` (Jacobi, 1 ms, 5 s) with the test's set."""
    out = tmp_path_factory.mktemp("bundle") / "export"
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("FLEXLINK_CACHE", str(fmu_cache))  # the FMUs the session built
        _with_test_set(patch)
        result = CliRunner().invoke(main, ["export", str(out), "--states", "true"])
    return out, result


def test_jacobi_export_binds_the_set_validated_for_that_master_and_step(bundle):
    out, result = bundle
    assert result.exit_code == 0, result.output
    assert "Warning" not in result.output
    bound = _bindings(out / "flexlink.ssp")
    # on true states the controller is told the plant's modes (for its late prediction)
    assert bound == {"plant.n_modes": 2, "observer.communication_step": 1e-3,
                     "controller.state_model_modes": 2,
                     **{f"observer.{k}": v for k, v in TEST_SET.parameters["observer"].items()}}
    readme = (out / "README.md").read_text()
    assert "is for a **Jacobi** master" in readme
    assert "Communication step: **0.001 s**" in readme
    assert TEST_SET.evidence in readme and "`flex_pole_re` = -200.0" in readme


def test_bundle_holds_the_fmus_references_and_a_manifest_of_them(bundle, all_fmus):
    out, _ = bundle
    for key in FMU_SPECS:
        model = FMU_SPECS[key].model_identifier
        assert (out / f"{model}.fmu").read_bytes() == all_fmus[key].read_bytes()
        assert len(read_reference_run(out, model).reference) == 5001  # DefaultExperiment
    listed = dict(line.split("  ")[::-1] for line in (out / MANIFEST).read_text().splitlines())
    files = sorted(p.name for p in out.iterdir() if p.name != MANIFEST)
    assert sorted(listed) == files and len(files) == len(FMU_SPECS) * 4 + 1 + 1
    assert all(listed[name] == _sha256(out / name) for name in files)
    assert foreign_files(out) == []  # a second export may replace every file


def test_readme_shows_placeholders_never_this_machines_paths(bundle):
    out, _ = bundle
    readme = (out / "README.md").read_text()
    assert "\n".join(HOST_ENVIRONMENT_TEMPLATE) in readme
    assert "The two lines below are optional overrides" in readme
    assert "cosim run flexlink.ssp --end-time 5.0 --output-dir <results-folder>" in readme
    machine = [line.partition("=")[2] for line in host_environment()]
    machine += [str(out), sys.prefix, sysconfig.get_config_var("LIBDIR")]
    machine += [p for p in machine[1].split(":")]
    assert not [m for m in machine if m and m in readme]


def test_readme_fmpy_recipe_runs_the_package_with_its_bindings(bundle, monkeypatch):
    """The README's fmpy code, run as written (stop shortened), equals flexlink's own
    runner of fmpy's simulate_ssp, and the bindings it passes change the run."""
    from fmpy.ssp.simulation import simulate_ssp

    out, _ = bundle
    readme = (out / "README.md").read_text()
    (code,) = [c for c in re.findall(r"```python\n(.*?)```", readme, re.S)
               if "simulate_ssp" in c]
    assert "stop_time=5.0, step_size=0.001" in code
    monkeypatch.chdir(out)
    scope: dict = {}
    exec(code.replace("stop_time=5.0", "stop_time=0.05"), scope)
    result = scope["result"]
    want = simulate_ssp_fmpy(out / "flexlink.ssp", 1e-3, 0.05)
    assert len(result) == len(want.time) == 50
    for name in ("controller.tau", "observer.theta_hat", "plant.theta"):
        assert np.array_equal(result[name], want.column(name)), name
    unbound = simulate_ssp("flexlink.ssp", stop_time=0.05, step_size=1e-3)
    assert not np.allclose(unbound["observer.theta_dot_hat"], result["observer.theta_dot_hat"])


def test_an_unvalidated_master_and_step_is_refused_naming_the_validated_steps(
        tmp_path, monkeypatch):
    _with_test_set(monkeypatch)
    out = tmp_path / "export"
    result = CliRunner().invoke(main, ["export", str(out), "--master", "jacobi",
                                       "--step", "0.002"])
    assert result.exit_code == 2
    assert ("no parameter set is validated for the jacobi master at step 0.002 s "
            "(validated steps for jacobi: 0.001 s)") in result.stderr
    assert not out.exists()


@pytest.mark.parametrize("master", ["jacobi", "gauss-seidel"])
def test_the_refusal_lists_the_steps_of_the_real_table(tmp_path, master):
    """The message lists the table's steps: each set's step, or its range."""
    sets = sorted((s for s in parameter_sets.VALIDATED_SETS if s.master == master),
                  key=lambda s: s.step)
    listed = ", ".join(f"{s.step:g} s" if s.up_to is None else f"{s.step:g}-{s.up_to:g} s"
                       for s in sets) or "none yet"
    result = CliRunner().invoke(main, ["export", str(tmp_path / "x"), "--master", master,
                                       "--step", "0.0123"])
    assert result.exit_code == 2
    assert f"(validated steps for {master}: {listed})" in result.stderr
    assert not (tmp_path / "x").exists()


def test_a_forced_export_warns_keeps_the_users_files_and_replaces_only_its_own(
        fmu_cache, tmp_path, monkeypatch):
    monkeypatch.setenv("FLEXLINK_CACHE", str(fmu_cache))
    _with_test_set(monkeypatch)
    out = tmp_path / "export"
    out.mkdir()
    (out / "README.md").write_text("my notes on the arm\n")
    (out / "notes.txt").write_text("keep me\n")
    (out / "FlexlinkOld_ref.csv").write_text("stale\n")  # written by an earlier export
    (out / MANIFEST).write_text(f"{_sha256(out / 'FlexlinkOld_ref.csv')}  FlexlinkOld_ref.csv\n")
    args = ["export", str(out), "--master", "jacobi", "--step", "0.002"]

    refused = CliRunner().invoke(main, args)
    assert refused.exit_code == 2
    assert "no parameter set is validated" in refused.stderr
    assert "holds files flexlink export did not write (or that changed since): README.md, " \
           "notes.txt;" in refused.stderr
    assert sorted(p.name for p in out.iterdir()) == [
        "FlexlinkOld_ref.csv", "README.md", MANIFEST, "notes.txt"]
    assert (out / "README.md").read_text() == "my notes on the arm\n"

    forced = CliRunner().invoke(main, [*args, "--force"])
    assert forced.exit_code == 0, forced.output
    assert re.search(r"Warning: no parameter set is validated for the jacobi master at step "
                     r"0\.002 s \(validated steps for jacobi: 0\.001 s\): written anyway",
                     forced.stderr)
    assert f"Warning: replaced {out / 'README.md'}, which flexlink export did not write" \
           in forced.stderr
    assert (out / "notes.txt").read_text() == "keep me\n"
    assert not (out / "FlexlinkOld_ref.csv").exists()
    assert "**Not validated.**" in (out / "README.md").read_text()
    assert _bindings(out / "flexlink.ssp") == {"plant.n_modes": 2,
                                               "observer.communication_step": 0.002}
    assert foreign_files(out) == ["notes.txt"]


def test_bad_step_is_refused_naming_the_option(tmp_path):
    result = CliRunner().invoke(main, ["export", str(tmp_path / "x"), "--step", "0"])
    assert result.exit_code == 2
    assert "--step 0.0: must be a finite number > 0" in result.stderr
    assert not (tmp_path / "x").exists()


def test_host_env_prints_this_machines_lines():
    result = CliRunner().invoke(main, ["export", "--host-env"])
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert len(lines) == 2
    lib = lines[0].removeprefix("export FLEXLINK_LIBPYTHON=")
    assert Path(lib).is_file() and Path(lib).name == sysconfig.get_config_var("INSTSONAME")
    folders = lines[1].removeprefix("export PYTHONPATH=").split(":")
    assert all((Path(f) / "numpy").is_dir() or (Path(f) / "scipy").is_dir() for f in folders)


def test_an_interrupted_export_leaves_a_folder_the_next_export_takes_as_its_own(
        all_fmus, tmp_path, monkeypatch):
    import shutil

    from flexlink.orchestrator.system import preset

    import flexlink.export.bundle as bundle_module
    from flexlink.export.bundle import PENDING, write_export

    copies, copy = [], shutil.copyfile

    def interrupted_third_copy(src, dst):
        copies.append(dst)
        if len(copies) < 3:
            return copy(src, dst)
        Path(dst).write_bytes(Path(src).read_bytes()[:1000])
        raise KeyboardInterrupt  # Ctrl-C halfway through the third FMU

    monkeypatch.setattr(bundle_module.shutil, "copyfile", interrupted_third_copy)
    out = tmp_path / "export"
    with pytest.raises(KeyboardInterrupt):
        write_export(out, preset("csmc", "true", 2, 1e-3, 0.05), all_fmus,
                     master="gauss-seidel")
    monkeypatch.undo()
    assert len(list(out.glob("*.fmu"))) == 3 and Path(copies[2]).stat().st_size == 1000
    assert foreign_files(out) == []  # the next export is not refused
    assert (out / PENDING).read_text() == f"{Path(copies[2]).name}\n"


def test_a_killed_export_leaves_a_folder_the_next_export_takes_as_its_own(
        all_fmus, tmp_path):
    """Killed while copying an FMU: half a file, no manifest."""
    import subprocess

    out = tmp_path / "export"
    fmus = {key: str(path) for key, path in all_fmus.items()}
    script = f"""
import os, signal, shutil
import flexlink.export.bundle as bundle
from flexlink.orchestrator.system import preset

def half_copy(src, dst):
    with open(src, "rb") as fin, open(dst, "wb") as fout:
        fout.write(fin.read()[:1000])
    os.kill(os.getpid(), signal.SIGKILL)

bundle.shutil.copyfile = half_copy
bundle.write_export({str(out)!r}, preset("csmc", "true", 2, 1e-3, 0.05),
                    {fmus!r}, master="gauss-seidel")
"""
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == -9, proc.stderr
    assert [p.stat().st_size for p in out.glob("*.fmu")] == [1000]
    assert not (out / MANIFEST).exists()
    assert foreign_files(out) == []
    (out / "notes.txt").write_text("mine")
    assert foreign_files(out) == ["notes.txt"]  # what the export did not write still counts


def test_export_into_a_read_only_file_system_is_exit_2(all_fmus, tmp_path, monkeypatch):
    import errno

    import flexlink.fmus.build as build

    import flexlink.export.bundle as bundle_module

    def read_only(src, dst):
        raise OSError(errno.EROFS, "Read-only file system", str(dst))

    monkeypatch.setattr(build, "cached_fmu", lambda key, cache_dir=None: all_fmus[key])
    monkeypatch.setattr(bundle_module.shutil, "copyfile", read_only)
    result = CliRunner().invoke(main, ["export", str(tmp_path / "out"), "--states", "true",
                                       "--master", "gauss-seidel", "--step", "5e-4"])
    assert result.exit_code == 2, result.output
    assert "cannot be written (Read-only file system)" in result.stderr


def test_a_step_then_pass_export_binds_no_master_specific_set(fmu_cache, tmp_path, monkeypatch):
    """``--master step-then-pass`` (CoFmuPy's Gauss-Seidel): the FMUs' defaults, the stamps
    wired, and a README that says what the master does in its order and in another."""
    monkeypatch.setenv("FLEXLINK_CACHE", str(fmu_cache))
    out = tmp_path / "export"
    result = CliRunner().invoke(main, ["export", str(out), "--master", "step-then-pass",
                                       "--states", "true"])
    assert result.exit_code == 0, result.output
    assert _bindings(out / "flexlink.ssp") == {"plant.n_modes": 2,
                                               "observer.communication_step": 1e-3,
                                               "controller.state_model_modes": 2}
    readme = (out / "README.md").read_text()
    assert "is for a **step-then-pass** master" in readme
    assert "for a torque applied a step early" in readme
    with zipfile.ZipFile(out / "flexlink.ssp") as zf:
        ssd = zf.read("SystemStructure.ssd").decode()
    assert ('startElement="plant" startConnector="sample_time" endElement="controller" '
            'endConnector="state_time"') in ssd
