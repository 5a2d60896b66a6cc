"""The build-time table of matrix exponentials: the same doubles as scipy, or scipy itself."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import scipy.linalg
from flexlink.fmus import matrix_exponential
from flexlink.fmus.plant.integrator import ZohStepper

from flexlink.physics import LinkModel, LinkParameters


def _matrices(seed: int, n: int = 6) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, n)) * 3.0


def test_without_a_table_it_is_scipy():
    m = _matrices(1)
    np.testing.assert_array_equal(matrix_exponential.expm(m), scipy.linalg.expm(m))


def test_recorded_table_gives_the_same_doubles_without_scipy(monkeypatch):
    m1, m2, other = _matrices(2), _matrices(3, 4), _matrices(4)
    with matrix_exponential.recording() as record:
        expected = [matrix_exponential.expm(m1), matrix_exponential.expm(m2)]
        matrix_exponential.expm(m1)  # twice: one entry
    assert len(record) == 2
    table = matrix_exponential.read_table(matrix_exponential.table_bytes(record))
    assert len(table) == 2
    monkeypatch.setattr(matrix_exponential, "_TABLE", table)

    def no_scipy(matrix):
        raise AssertionError("scipy was called for a tabulated matrix")

    monkeypatch.setattr(scipy.linalg, "expm", no_scipy)
    got = [matrix_exponential.expm(m1), matrix_exponential.expm(m2)]
    for g, e in zip(got, expected, strict=True):
        np.testing.assert_array_equal(g, e)
    got[0][0, 0] = 1e300  # a copy: the table is not changed by the caller
    np.testing.assert_array_equal(matrix_exponential.expm(m1), expected[0])
    with pytest.raises(AssertionError, match="scipy was called"):
        matrix_exponential.expm(other)  # not in the table: computed (here: refused)


def test_a_table_is_the_same_bytes_for_the_same_record():
    m1, m2 = _matrices(5), _matrices(6)
    with matrix_exponential.recording() as a:
        matrix_exponential.expm(m1)
        matrix_exponential.expm(m2)
    with matrix_exponential.recording() as b:
        matrix_exponential.expm(m2)
        matrix_exponential.expm(m1)
    assert matrix_exponential.table_bytes(a) == matrix_exponential.table_bytes(b)


def test_plant_step_matrices_are_recorded_once_per_step_length():
    with matrix_exponential.recording() as record:
        stepper = ZohStepper(LinkModel(LinkParameters(n_modes=2)))
        stepper.matrices(1e-3)
        stepper.matrices(1e-3)  # cached per step length
        stepper.matrices(0.5e-3)  # the same internal step: the cache key differs, not the matrices
    # exp of the augmented matrices for h/2 (order 1) and h (order 3)
    assert sorted(len(v[0]) for v in record.values()) == [12, 24]


@pytest.mark.parametrize("schedule", ["gauss-seidel", "jacobi"])
def test_the_default_loop_imports_no_scipy_on_either_schedule(all_fmus, schedule):
    """The exponentials a run needs at the default step are shipped: on a Jacobi master
    too, where the controller designs its lag correction at the first late input (a
    fresh process: scipy.linalg is not imported by the end of a 0.1 s run)."""
    script = f"""
import sys
from pathlib import Path
from flexlink.orchestrator.master import CoSimulation
from flexlink.orchestrator.schedules import schedule_named
from flexlink.orchestrator.system import preset
fmus = {{k: Path(p) for k, p in {dict((k, str(v)) for k, v in all_fmus.items())!r}.items()}}
result = CoSimulation(preset("fsmc", "observer", 2, stop=0.1), fmus,
                      schedule=schedule_named({schedule!r})).run()
assert result.complete, result.error
print("scipy.linalg" in sys.modules)
"""
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == "False"
