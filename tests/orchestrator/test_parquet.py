"""results.parquet (``--parquet``): the table of results.csv, value for value."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pyarrow.parquet as pq
import pytest
from flexlink.orchestrator.parquet import write_parquet
from flexlink.orchestrator.results_process import format_rows


def test_the_parquet_table_holds_the_csv_values_exactly(tmp_path):
    rng = np.random.default_rng(7)
    values = np.column_stack([np.arange(11) * 1e-3, rng.standard_normal((11, 2)) * 1e-9,
                              [np.pi, -0.0, 1e308, -1e-308, 5e-324, 0, 1, 2, 3, 4, 5]])
    csv = tmp_path / "results.csv"
    with open(csv, "w") as fh:
        fh.write('"time","plant.theta","plant.q1","controller.tau"\n')
        fh.write(format_rows(values.ravel().tolist(), values.shape[1]))  # the run's writer
    assert write_parquet(csv, tmp_path / "results.parquet") == 11
    table = pq.read_table(tmp_path / "results.parquet")
    assert table.column_names == ["time", "plant.theta", "plant.q1", "controller.tau"]
    np.testing.assert_array_equal(np.column_stack([c.to_numpy() for c in table.columns]),
                                  values)
    assert np.signbit(table.column("controller.tau").to_numpy()[1])  # -0.0 stays -0.0


def test_a_csv_that_is_not_numbers_is_an_os_error(tmp_path):
    csv = tmp_path / "results.csv"
    csv.write_text('"time","plant.theta"\n0,abc\n')
    with pytest.raises(OSError, match="could not be converted to Parquet"):
        write_parquet(csv, tmp_path / "results.parquet")


def test_cosim_run_parquet_writes_it_beside_the_csv(fmu_cache, tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "flexlink", "cosim", "run", "--stop", "0.2", "--rerun", "off",
         "--parquet", "--out", str(out)], capture_output=True, text=True, timeout=300,
        env={**os.environ, "FLEXLINK_CACHE": str(fmu_cache)})
    assert proc.returncode == 0, proc.stderr
    csv = np.loadtxt(out / "results.csv", delimiter=",", skiprows=1)
    table = pq.read_table(out / "results.parquet")
    assert table.num_rows == 201 == len(csv)
    assert table.column_names == [c.strip('"') for c in
                                  (out / "results.csv").read_text().splitlines()[0].split(",")]
    np.testing.assert_array_equal(np.column_stack([c.to_numpy() for c in table.columns]), csv)
    import json

    manifest = json.loads((out / ".flexlink-manifest.json").read_text())
    assert "results.parquet" in str(manifest)
