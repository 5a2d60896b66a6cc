"""studies/master_lag.py: its verdict against the Gauss-Seidel run, criterion by criterion."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

_PATH = Path(__file__).resolve().parents[1] / "studies" / "master_lag.py"
_spec = importlib.util.spec_from_file_location("master_lag", _PATH)
study = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(study)

REFERENCE = {"complete": True, "settling_time": 2.74, "max_abs_tip_deflection": 4.8e-3,
             "max_abs_torque": 101.0, "final_angle": 1.5708, "rms_torque_at_rest": 0.2}


def test_a_run_like_the_reference_misses_nothing():
    assert study.failures(dict(REFERENCE), REFERENCE) == []


@pytest.mark.parametrize("key, value, missed", [
    ("settling_time", 2.74 * 1.021, "settling"),
    ("max_abs_tip_deflection", 4.8e-3 * 1.11, "tip"),
    ("max_abs_torque", 101.0 * 0.89, "torque"),
    ("final_angle", 1.5708 + 1.1e-3, "angle"),
    ("rms_torque_at_rest", 0.2 * 2.1, "rest"),
    ("settling_time", None, "settling"),
])
def test_each_band_is_its_own_criterion(key, value, missed):
    assert study.failures({**REFERENCE, key: value}, REFERENCE) == [missed]


def test_inside_each_band_holds_and_quiet_runs_count_as_equal():
    ours = {**REFERENCE, "settling_time": 2.74 * 1.019, "max_abs_torque": 101.0 * 1.09,
            "final_angle": 1.5708 + 0.9e-3, "rms_torque_at_rest": 0.2 * 1.9}
    assert study.failures(ours, REFERENCE) == []
    quiet = {**REFERENCE, "rms_torque_at_rest": 0.01}
    assert study.failures({**quiet, "rms_torque_at_rest": 0.04}, quiet) == []
    assert study.failures({**REFERENCE, "complete": False}, REFERENCE) == ["failed"]


def test_a_loaded_table_prints_the_hosts_and_sensors_it_holds(tmp_path, monkeypatch, capsys):
    """``--load`` of a ``--json`` run of some hosts and one sensor: one table per step with
    those hosts' columns, the counts from the verdicts stored (a missed criterion counts
    the loop out), no KeyError for the hosts and sensors the run left out."""
    import json
    import sys

    rows = []
    for i, loop in enumerate(study.LOOPS):
        for host in ("gauss-seidel", "jacobi"):
            missed = ["rest"] if host == "jacobi" and i < 3 else []
            rows.append({"step": 0.002, "sensor": "ideal", "loop": list(loop), "host": host,
                         "metrics": dict(REFERENCE), "missed": missed})
    saved = tmp_path / "table.json"
    saved.write_text(json.dumps(rows) + "\n")
    monkeypatch.setattr(sys, "argv", ["master_lag.py", "--load", str(saved)])
    study.main()
    out = capsys.readouterr().out
    assert "### step 2 ms, ideal sensor" in out and "encoder sensor" not in out
    assert "| loop | gauss-seidel | jacobi |" in out
    assert f"within the bands of the Gauss-Seidel loop: jacobi {len(study.LOOPS) - 3}/8" in out
