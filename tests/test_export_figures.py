"""The figures the export's README quotes (``flexlink/export/loop_figures.json``, written
by ``studies/master_lag.py --write-figures``) are those of today's FMUs: the default loop
(FSMC on the estimates, two modes, ideal sensor, 1 ms, 5 s), run again on flexlink's
Jacobi schedule against its Gauss-Seidel run, lies within each stored worst case, and
every host the README names has figures for both sensors."""

from __future__ import annotations

import json
import math

import pytest
from flexlink.orchestrator.job import roles_of
from flexlink.orchestrator.master import CoSimulation
from flexlink.orchestrator.metrics import summarise
from flexlink.orchestrator.parameter_sets import LOOP_SET, ParameterSet, bind_set
from flexlink.orchestrator.schedules import schedule_named
from flexlink.orchestrator.system import preset, use_kalman_observer_fmu

from flexlink.export.readme import LOOP_FIGURES, measured_lines


@pytest.fixture(scope="module")
def figures():
    return json.loads(LOOP_FIGURES.read_text())


def test_every_host_has_figures_for_both_sensors_of_all_8_loops(figures):
    assert (figures["step"], figures["stop"]) == (1e-3, 5.0)
    assert set(figures["hosts"]) == {"jacobi", "step-then-pass", "libcosim", "fmpy-ssp"}
    for host, sensors in figures["hosts"].items():
        assert set(sensors) == {"ideal", "encoder"}, host
        for entry in sensors.values():
            assert entry["loops"] == 8 and 0 <= entry["within"] <= 8
    lines = measured_lines()
    assert sum(line.startswith("- **") for line in lines) == 4


def test_the_default_loop_on_jacobi_lies_within_the_stored_worst_cases(figures, all_fmus):
    runs = {}
    for schedule in ("gauss-seidel", "jacobi"):
        spec = preset("fsmc", "observer", 2, step=1e-3, stop=5.0)
        bind_set(spec, roles_of(spec), ParameterSet("any", 1e-3, LOOP_SET))
        use_kalman_observer_fmu(spec)
        result = CoSimulation(spec, all_fmus, schedule=schedule_named(schedule)).run()
        assert result.complete, result.error
        runs[schedule] = (summarise(result, roles_of(spec), math.pi / 2),
                          float(result.column("plant.theta")[-1]))
    (ours, ours_final), (ref, ref_final) = runs["jacobi"], runs["gauss-seidel"]
    stored = figures["hosts"]["jacobi"]["ideal"]
    assert abs(ours["settling_time"] / ref["settling_time"] - 1) <= stored["settling"] + 1e-12
    for key in ("max_abs_tip_deflection", "max_abs_torque"):
        assert abs(ours[key] / ref[key] - 1) <= stored["peaks"] + 1e-12, key
    assert abs(ours_final - ref_final) <= stored["final_angle"] + 1e-15
    low, high = stored["rest_ratio"]
    ratio = ours["rms_torque_at_rest"] / ref["rms_torque_at_rest"]
    assert low - 1e-12 <= ratio <= high + 1e-12
