"""flexlink as a user installs it: a wheel in a fresh virtual environment, not editable.

The wheel is built from a copy of the sources, installed with its dependencies
(pip's cache makes that a matter of seconds after the first time) into a new
venv, and run from outside the checkout: it builds the FMUs into its own cache
and co-simulates 0.05 s, which must agree with the same run of the checkout
to 1e-12 of each signal's peak.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
#: The checkout's folders installed as the flexlink package (pyproject.toml).
SOURCES = ("flexlink", "fmus", "orchestrator")
RUN = ["cosim", "run", "--stop", "0.05", "--rerun", "off", "--json"]


def _clean_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME", "FLEXLINK_CACHE")}
    env.update(extra)
    return env


def _run(cmd: list, cwd: Path, env: dict, timeout: float = 600) -> subprocess.CompletedProcess:
    proc = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=timeout)
    assert proc.returncode == 0, f"{cmd}:\n{proc.stdout}\n{proc.stderr}"
    return proc


def _packages_in_checkout() -> set[str]:
    """Every package of the checkout, by its installed name (flexlink.fmus.plant, ...)."""
    names = set()
    for top in SOURCES:
        for init in (ROOT / top).rglob("__init__.py"):
            rel = init.parent.relative_to(ROOT / top).parts
            names.add(".".join(("flexlink",) + (() if top == "flexlink" else (top,)) + rel))
    return names


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(venv python, timings): flexlink installed from its wheel into a fresh venv."""
    tmp = tmp_path_factory.mktemp("packaging")
    timings = {}
    started = time.perf_counter()
    src = tmp / "src"  # a copy, so the build leaves nothing in the checkout
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    for top in SOURCES:
        shutil.copytree(ROOT / top, src / top,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    env = _clean_env()
    _run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--wheel-dir",
          tmp / "dist", src], tmp, env)
    wheels = list((tmp / "dist").glob("flexlink-*.whl"))
    assert len(wheels) == 1
    timings["wheel"] = time.perf_counter() - started
    venv = tmp / "venv"
    _run([sys.executable, "-m", "venv", venv], tmp, env)
    python = venv / "bin" / "python"
    _run([python, "-m", "pip", "install", "--quiet", "--no-compile", wheels[0]], tmp, env)
    timings["install"] = time.perf_counter() - started - timings["wheel"]
    yield python, wheels[0], timings
    shutil.rmtree(venv, ignore_errors=True)  # about 1 GB (rerun-sdk, scipy, numpy)


def test_wheel_holds_every_package_and_the_shim(installed):
    _, wheel, _ = installed
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
    packages = {str(Path(n).parent).replace("/", ".") for n in names if n.endswith("/__init__.py")}
    assert packages == _packages_in_checkout()
    assert "flexlink/fmus/status_shim.c" in names
    assert {"flexlink/fmus/status_shim3.c", "flexlink/fmus/shim_python.h"} <= names
    assert not [n for n in names if n.startswith(("tests/", "benchmarks/"))]


def test_installed_wheel_builds_the_fmus_and_runs(installed, tmp_path, fmu_cache):
    python, _, timings = installed
    started = time.perf_counter()
    work = tmp_path / "work"  # outside the checkout: nothing of it is importable
    work.mkdir()
    env = _clean_env(FLEXLINK_CACHE=str(tmp_path / "cache"))
    where = _run([python, "-c", "import flexlink, fmpy; print(flexlink.__file__)"], work, env)
    location = Path(where.stdout.strip())
    assert location.is_relative_to(python.parent.parent), location
    assert not location.is_relative_to(ROOT)
    flexlink = python.parent / "flexlink"
    proc = _run([flexlink, *RUN, "--out", work / "run"], work, env)
    summary = json.loads(proc.stdout)
    assert summary["status"] == "complete" and summary["final_time"] == pytest.approx(0.05)
    built = sorted(p.name for p in (tmp_path / "cache").rglob("*.fmu"))
    assert built == ["FlexlinkFsmc.fmu", "FlexlinkObserver.fmu", "FlexlinkPlant.fmu"]
    timings["run"] = time.perf_counter() - started
    # The same job from the checkout (its FMUs built by the test session).
    _run([sys.executable, "-m", "flexlink.cli", *RUN, "--out", tmp_path / "checkout"], ROOT,
         _clean_env(FLEXLINK_CACHE=str(fmu_cache)))
    mine = np.loadtxt(work / "run" / "results.csv", delimiter=",", skiprows=1)
    theirs = np.loadtxt(tmp_path / "checkout" / "results.csv", delimiter=",", skiprows=1)
    assert mine.shape == theirs.shape == (51, theirs.shape[1])
    scale = np.maximum(np.abs(theirs).max(axis=0), 1e-300)
    assert np.max(np.abs(mine - theirs) / scale) <= 1e-12
    print("packaging test wall times [s]:", {k: round(v, 1) for k, v in timings.items()})


def test_installed_wheel_builds_an_fmi3_fmu_that_fmpy_validates_and_runs(installed, tmp_path):
    python, _, _ = installed
    work = tmp_path / "work"
    work.mkdir()
    env = _clean_env(FLEXLINK_CACHE=str(tmp_path / "cache"))
    _run([python.parent / "flexlink", "fmus", "build", "encoder", "--fmi", "3", "--out",
          work / "fmus"], work, env)
    fmu = work / "fmus" / "FlexlinkEncoder.fmu"
    check = ("import sys; from fmpy import read_model_description, simulate_fmu;"
             "from fmpy.validation import validate_fmu;"
             "assert validate_fmu(sys.argv[1]) == [];"
             "assert read_model_description(sys.argv[1]).fmiVersion == '3.0';"
             "r = simulate_fmu(sys.argv[1], stop_time=0.01, output_interval=1e-3);"
             "print(len(r))")
    proc = _run([python, "-c", check, fmu], work, env)
    assert proc.stdout.split()[-1] == "11"
