"""The Kalman observer FMU: the observer's Kalman kind, bit for bit, with numbers only.

Each parameter is set to a value other than its start on both FMUs in the default loop
(FSMC on the estimates, two modes, flexlink's Gauss-Seidel master, 0.3 s; without the
time stamps for ``prediction_estimator``, which only such a loop uses): the two runs are
equal in every signal, and the value changes the estimates (the parameter reaches the
core).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from flexlink.fmus.observer.slave import KALMAN_VARIABLES, VARIABLES
from flexlink.orchestrator.master import CoSimulation
from flexlink.orchestrator.schedules import schedule_named
from flexlink.orchestrator.system import drop_time_stamps, preset, use_kalman_observer_fmu

MODEL = "FlexlinkKalmanObserver"
OUTPUTS = [v.name for v in KALMAN_VARIABLES if v.causality == "output"]
#: A value other than its start for every parameter of the Kalman observer FMU.
CHANGED = {
    "theta_hat_start": 0.05, "q1_hat_start": 0.002, "theta_dot_hat_start": 0.1,
    "q1_dot_hat_start": 0.2, "startup_time": 0.01, "model_modes": 1,
    "measurement_resolution": 2 * math.pi / 4096, "measurement_noise_std": 1e-4,
    "measurement_noise_floor": 1e-4, "process_noise_hub": 9e-4, "process_noise_modal": 9e-4,
    "startup_std_theta": 0.05, "startup_std_q": 0.02, "startup_std_theta_dot": 2.0,
    "startup_std_q_dot": 2.0, "communication_step": 1.5e-3, "prediction_estimator": True,
}
#: What a parameter needs to act: the Kalman kind corrects its first estimate with the
#: gain of ``communication_step`` only without a start-up stage (else the time-varying
#: filter's); ``prediction_estimator`` acts only without the time stamps (below).
CONTEXT = {"communication_step": {"startup_time": 0.0}}


def _run(fmus, fmu: str, parameters: dict, schedule: str = "gauss-seidel"):
    spec = preset("fsmc", "observer", 2, stop=0.3)
    if "prediction_estimator" in parameters:  # the form of a loop without the stamps
        drop_time_stamps(spec)
    observer = spec.instances["observer"]
    observer.parameters.update(parameters)
    if fmu == "kalman_observer":
        observer.fmu = fmu
    else:
        observer.parameters["kind"] = "kalman"
    result = CoSimulation(spec, fmus, schedule=schedule_named(schedule)).run()
    assert result.complete, result.error
    return result


@pytest.fixture(scope="module")
def default_run(all_fmus):
    return _run(all_fmus, "kalman_observer", {})


def test_its_variables_are_the_observers_less_the_other_kinds_and_all_numbers():
    names = {v.name for v in KALMAN_VARIABLES}
    assert names < {v.name for v in VARIABLES}
    assert "kind" not in names and "flex_pole_re" not in names and "kbar" not in names
    assert {v.type for v in KALMAN_VARIABLES} <= {"Real", "Integer", "Boolean"}
    parameters = {v.name for v in KALMAN_VARIABLES if v.causality == "parameter"}
    assert parameters == set(CHANGED)


@pytest.mark.covers(*(f"{MODEL}.{name}" for name in OUTPUTS))
@pytest.mark.parametrize("schedule", ["gauss-seidel", "jacobi", "step-then-pass"])
def test_it_runs_the_loop_of_the_observers_kalman_kind_bit_for_bit(all_fmus, schedule):
    ours = _run(all_fmus, "kalman_observer", {}, schedule)
    theirs = _run(all_fmus, "observer", {}, schedule)
    assert ours.columns == theirs.columns
    np.testing.assert_array_equal(ours.values, theirs.values)
    assert np.abs(ours.column("observer.q1_dot_hat")).max() > 0.0


@pytest.mark.parametrize("name, value", [
    pytest.param(n, v, marks=pytest.mark.covers(f"{MODEL}.{n}={v!r}".replace("True", "true")),
                 id=n) for n, v in CHANGED.items()])
def test_each_parameter_is_the_observers_of_that_name(all_fmus, default_run, name, value):
    context = CONTEXT.get(name, {})
    ours = _run(all_fmus, "kalman_observer", {**context, name: value})
    theirs = _run(all_fmus, "observer", {**context, name: value})
    np.testing.assert_array_equal(ours.values, theirs.values)
    baseline = _run(all_fmus, "kalman_observer", context) if context else default_run
    estimates = [ours.columns.index(f"observer.{n}") for n in OUTPUTS[:4]]
    assert not np.array_equal(ours.values[:, estimates], baseline.values[:, estimates])


def test_the_exporter_uses_it_for_an_observer_of_the_kalman_kind_only():
    kalman = preset("fsmc", "observer", 2)
    kalman.instances["observer"].parameters.update({"kind": "kalman", "model_modes": 1})
    use_kalman_observer_fmu(kalman)
    assert kalman.instances["observer"].fmu == "kalman_observer"
    assert kalman.instances["observer"].parameters == {"model_modes": 1}
    for given in ({}, {"kind": "luenberger"}, {"kind": "kalman", "flex_pole_re": -100.0}):
        other = preset("fsmc", "observer", 2)
        other.instances["observer"].parameters.update(given)
        use_kalman_observer_fmu(other)
        assert other.instances["observer"].fmu == "observer", given
