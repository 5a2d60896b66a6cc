"""The six FMUs through the C cross-check hosts fmusim and fmuCheck, with no environment lines.

FMI 2.0 FMUs through both hosts, FMI 3.0 FMUs through fmusim (the checker reads FMI 1.0
and 2.0 only), with the same golden references.

The hosts are not pip packages: ``benchmarks/hosts/build_hosts.sh`` builds them from
pinned sources (Reference-FMUs' fmusim, the FMU Compliance Checker). The tests run when
they can be had:

- ``FLEXLINK_HOSTS_DIR``: a folder that script built (``bin/fmusim``,
  ``bin/fmuCheck.linux64``), used as it is;
- else ``FLEXLINK_HOSTS_SRC``: a folder with the script's git sources (see its header);
  the hosts are built once into the FMU cache (about 2 minutes on 2 cores) and reused;
- else they skip, saying so.

Each FMU runs through ``benchmarks/hosts/run_hosts.py`` as a user would run it: its
golden ``_in.csv``, the step and stop of its ``_ref.opt``, a login shell's PATH (whose
``python3`` is not the FMU's Python), no LD_PRELOAD, PYTHONPATH or PYTHONHOME. It must
exit 0, log no error and reproduce ``_ref.csv`` within ``RelTol`` times each output's peak.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from flexlink.fmus.native import PYTHON_RECORD, default_cache_dir

ROOT = Path(__file__).resolve().parents[1]
HOSTS_SCRIPTS = ROOT / "benchmarks" / "hosts"


def _load_runner():
    spec = importlib.util.spec_from_file_location("run_hosts", HOSTS_SCRIPTS / "run_hosts.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


run_hosts = _load_runner()


def _complete(folder: Path) -> bool:
    return all(os.access(folder / exe, os.X_OK) for exe in run_hosts.HOSTS.values())


@pytest.fixture(scope="session")
def hosts_dir() -> Path:
    """A folder with ``bin/fmusim`` and ``bin/fmuCheck.linux64`` (see the module's doc)."""
    built = os.environ.get("FLEXLINK_HOSTS_DIR")
    if built:
        if not _complete(Path(built)):
            pytest.fail(f"FLEXLINK_HOSTS_DIR={built}: expected executables "
                        f"{', '.join(run_hosts.HOSTS.values())} (built by build_hosts.sh)")
        return Path(built).resolve()  # the hosts run in their own working folder
    sources = os.environ.get("FLEXLINK_HOSTS_SRC")
    if not sources:
        pytest.skip("fmusim and fmuCheck are not built: set FLEXLINK_HOSTS_DIR to a folder "
                    "built by benchmarks/hosts/build_hosts.sh, or FLEXLINK_HOSTS_SRC to a "
                    "folder with its git sources")
    if shutil.which("cmake") is None or shutil.which("gcc") is None:
        pytest.skip("building fmusim and fmuCheck needs cmake and gcc")
    script = HOSTS_SCRIPTS / "build_hosts.sh"
    digest = hashlib.sha256(script.read_bytes()).hexdigest()[:16]
    target = default_cache_dir() / "hosts" / digest
    if not _complete(target):
        proc = subprocess.run(["bash", str(script), "--src", sources, str(target)],
                              capture_output=True, text=True, timeout=1200)
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return target


#: (FMI standard, host): every host that runs each standard.
CASES = [pytest.param(fmi, host, id=f"fmi{fmi}-{host}")
         for fmi, hosts in run_hosts.STANDARDS.items() for host in hosts]


@pytest.fixture(scope="session")
def fmi3_fmus(fmu_cache) -> dict[str, Path]:
    """Every flexlink FMU as FMI 3.0, built from the current sources, by key."""
    from flexlink.fmus.build import FMU_SPECS, cached_fmu

    return {key: cached_fmu(key, fmu_cache, fmi=3) for key in FMU_SPECS}


def _fmus(request, fmi: int) -> dict[str, Path]:
    """The FMUs of one standard (the FMI 3.0 ones built only when a case needs them)."""
    return request.getfixturevalue("all_fmus" if fmi == 2 else "fmi3_fmus")


def test_the_cases_are_each_standard_through_each_host_that_reads_it():
    assert [tuple(case.values) for case in CASES] == [
        (2, "fmusim"), (2, "fmuCheck"), (3, "fmusim")]


@pytest.mark.parametrize(("fmi", "host"), CASES)
@pytest.mark.parametrize("key", sorted(run_hosts.MODELS))
def test_each_fmu_runs_in_the_c_host_with_no_environment_lines(hosts_dir, request, fmi, host,
                                                               key, tmp_path):
    fmu = _fmus(request, fmi)[key]
    assert run_hosts.fmi_standard(fmu) == fmi
    run = run_hosts.run_one(host, hosts_dir / run_hosts.HOSTS[host], key, fmu,
                            run_hosts.GOLDEN, tmp_path, fmi)
    assert run.exit_status == 0, run.first_error or Path(run.log).read_text()[-2000:]
    assert (run.errors, run.warnings) == (0, 0), Path(run.log).read_text()[-2000:]
    assert run.problems == []
    ref_names, _ = run_hosts.read_table(run_hosts.GOLDEN / f"{run_hosts.MODELS[key]}_ref.csv")
    assert [o.name for o in run.outputs] == ref_names[1:]
    worst = run.worst()
    assert worst.of_tolerance <= 1.0, run_hosts.output_table([run])
    assert run.passed


def _with_record_line(fmu: Path, out: Path, key: str, value: str) -> Path:
    """A copy of ``fmu`` whose Python record says ``key=value``."""
    with zipfile.ZipFile(fmu) as source, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dest:
        for item in source.infolist():
            data = source.read(item)
            if item.filename == f"resources/{PYTHON_RECORD}":
                data = "".join(f"{key}={value}\n" if line.startswith(f"{key}=") else line
                               for line in data.decode().splitlines(keepends=True)).encode()
            dest.writestr(item, data)
    return out


@pytest.mark.parametrize(("fmi", "host"), CASES)
def test_an_fmu_that_cannot_find_its_python_fails_in_the_host_with_the_message(
        hosts_dir, request, fmi, host, tmp_path):
    """The runner's verdict can fail: with its recorded libpython gone, the encoder does
    not instantiate, the host exits non-zero and its log carries the FMU's fatal
    message naming the variable to set."""
    broken = _with_record_line(_fmus(request, fmi)["encoder"],
                               tmp_path / "FlexlinkEncoder.fmu",
                               "libpython", "/nonexistent/libpython3.so")
    run = run_hosts.run_one(host, hosts_dir / run_hosts.HOSTS[host], "encoder", broken,
                            run_hosts.GOLDEN, tmp_path / "work", fmi)
    assert run.exit_status not in (0, None)
    assert run.errors >= 1
    assert "FLEXLINK_LIBPYTHON" in Path(run.log).read_text()
    assert "/nonexistent/libpython3.so" in Path(run.log).read_text()
    assert not run.passed


def test_a_host_is_refused_for_a_standard_it_does_not_read(tmp_path):
    # refused before anything runs: no host, no FMU needed
    with pytest.raises(ValueError, match="'fmuCheck' does not run FMI 3.0 FMUs: for FMI 3.0 "
                                         "use fmusim"):
        run_hosts.run_one("fmuCheck", tmp_path / "fmuCheck", "encoder",
                          tmp_path / "FlexlinkEncoder.fmu", run_hosts.GOLDEN, tmp_path, 3)
    with pytest.raises(ValueError, match="fmi = 1: must be one of 2, 3"):
        run_hosts.run_one("fmusim", tmp_path / "fmusim", "encoder",
                          tmp_path / "FlexlinkEncoder.fmu", run_hosts.GOLDEN, tmp_path, 1)
