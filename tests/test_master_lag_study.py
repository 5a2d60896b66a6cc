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
