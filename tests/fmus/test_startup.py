"""FMU start-up: no scipy on the default job's path, byte-code compiled at build time.

The whole default job runs in a fresh interpreter (as a user starts it) with
``compile`` counted; the FMUs' archives are checked for what makes that so: an
unchecked hash-based ``.pyc`` for every source and the table of matrix
exponentials.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import textwrap
import zipfile

import numpy as np
import pytest
from flexlink.fmus import matrix_exponential
from flexlink.fmus.plant.kernel import LIBRARY_NAME

_PROBE = textwrap.dedent("""
    import builtins, json, sys
    compiled = []
    real_compile = builtins.compile
    def counting_compile(source, filename, *args, **kwargs):
        compiled.append(str(filename))
        return real_compile(source, filename, *args, **kwargs)
    builtins.compile = counting_compile

    # positive control: a module without byte-code is counted
    with open(sys.argv[2] + "/control_module.py", "w") as f:
        f.write("VALUE = 1\\n")
    sys.path.insert(0, sys.argv[2])
    import control_module

    from flexlink.cli import main
    try:
        main(["cosim", "run", "--rerun", "off", "--stop", "0.01", "--out", sys.argv[1],
              *sys.argv[3:]])
    except SystemExit as exc:
        assert exc.code in (0, None), exc.code
    print(json.dumps({
        "control": [f for f in compiled if f.endswith("control_module.py")],
        "fmu_sources": [f for f in compiled if "/resources/" in f],
        "scipy": sorted(m for m in sys.modules if m.partition(".")[0] == "scipy"),
        "fmus": sorted(m for m in sys.modules if m.startswith("flexlink_")),
    }))
""")


def _probe(fmu_cache, tmp_path_factory, *args: str) -> dict:
    tmp = tmp_path_factory.mktemp("probe")
    proc = subprocess.run(
        [sys.executable, "-c", _PROBE, str(tmp / "run"), str(tmp), *args],
        capture_output=True, text=True, timeout=300,
        env={**os.environ, "FLEXLINK_CACHE": str(fmu_cache)})
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.splitlines()[-1])


@pytest.fixture(scope="module")
def default_job_probe(fmu_cache, all_fmus, tmp_path_factory):
    return _probe(fmu_cache, tmp_path_factory)


def test_default_job_imports_no_scipy(default_job_probe):
    assert any(m.startswith("flexlink_plant_") for m in default_job_probe["fmus"])
    assert any(m.startswith("flexlink_observer_") for m in default_job_probe["fmus"])
    assert default_job_probe["scipy"] == []


@pytest.mark.parametrize("controller", ["fsmc", "csmc"])
def test_jacobi_job_imports_no_scipy(fmu_cache, all_fmus, tmp_path_factory, controller):
    """With the Jacobi set bound (the controllers' prediction, the observer's prediction
    form) the exponentials are shipped too."""
    probe = _probe(fmu_cache, tmp_path_factory, "--master", "jacobi", "--controller",
                   controller)
    assert any(m.startswith(f"flexlink_{controller}_") for m in probe["fmus"])
    assert probe["scipy"] == []


def test_default_job_compiles_no_fmu_source(default_job_probe):
    assert default_job_probe["control"]  # the probe does see compile() calls
    assert default_job_probe["fmu_sources"] == []


@pytest.mark.parametrize("key", ["plant", "fsmc", "observer"])
def test_every_source_has_unchecked_hash_bytecode(all_fmus, key):
    with zipfile.ZipFile(all_fmus[key]) as z:
        names = set(z.namelist())
        sources = [n for n in names if n.startswith("resources/") and n.endswith(".py")]
        assert len(sources) > 10
        for name in sources:
            pyc = importlib.util.cache_from_source(name, optimization="")
            assert pyc in names, name
            data = z.read(pyc)
            assert data[:4] == importlib.util.MAGIC_NUMBER
            # PEP 552 flags: hash-based (bit 0), not checked against the source (bit 1)
            assert int.from_bytes(data[4:8], "little") == 0b01
            assert data[8:16] == importlib.util.source_hash(z.read(name))


def _table_entries(data: bytes):
    table = matrix_exponential.read_table(data)
    for key, value in table.items():
        n = int.from_bytes(key[:4], "little")
        yield np.frombuffer(key[4:], dtype=np.float64).reshape(n, n), value


@pytest.mark.parametrize("key", ["plant", "observer", "kalman_observer", "csmc", "fsmc"])
def test_shipped_exponentials_are_scipys(all_fmus, key):
    from scipy.linalg import expm

    with zipfile.ZipFile(all_fmus[key]) as z:
        (name,) = [n for n in z.namelist() if n.endswith(matrix_exponential.TABLE_NAME)]
        entries = list(_table_entries(z.read(name)))
    # plant: exp(A h/2) and the phi-functions of the 0.5 ms internal step, for two
    # modes and one; observer and controllers (their prediction): the zero-order hold
    # of the design model at the 1 ms step; the observer's Kalman kind, for a two- and
    # a one-mode model: the zero-order hold and the two process-noise integrals (the
    # Kalman observer: those six alone); the controllers' lag correction: the
    # zero-order hold of the two-mode test bed it is designed on
    assert len(entries) == {"plant": 4, "observer": 7, "kalman_observer": 6}.get(key, 2)
    for matrix, value in entries:
        assert np.abs(matrix).max() > 0.1
        np.testing.assert_array_equal(value, expm(matrix))


def test_only_the_plant_ships_the_kernel(all_fmus):
    for key, path in all_fmus.items():
        with zipfile.ZipFile(path) as z:
            assert (f"binaries/linux64/{LIBRARY_NAME}" in z.namelist()) == (key == "plant")
