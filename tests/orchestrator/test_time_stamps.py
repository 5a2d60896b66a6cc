"""Time-stamped signals: one FMU set, with the same parameters, on every schedule."""

from __future__ import annotations

import math

import numpy as np
import pytest
from flexlink.orchestrator.job import roles_of
from flexlink.orchestrator.master import CoSimulation
from flexlink.orchestrator.metrics import summarise
from flexlink.orchestrator.parameter_sets import LOOP_SET, bind_set, validated_set
from flexlink.orchestrator.schedules import SCHEDULES, Jacobi, schedule_named
from flexlink.orchestrator.system import drop_time_stamps, preset

STEP = 1e-3


@pytest.mark.covers("FlexlinkPlant.sample_time", "FlexlinkObserver.estimate_time")
@pytest.mark.parametrize("schedule", list(SCHEDULES))
def test_each_stamp_is_the_time_its_outputs_are_for(schedule, all_fmus):
    """Read at t_k, the plant's and the observer's outputs are for t_k on every schedule
    (Jacobi reads them after the step that reached t_k; step-then-pass too)."""
    result = CoSimulation(preset("fsmc", "observer", 2, stop=0.05), all_fmus,
                          schedule=schedule_named(schedule)).run()
    for column in ("plant.sample_time", "observer.estimate_time"):
        np.testing.assert_allclose(result.column(column), result.time, rtol=0, atol=1e-12)


@pytest.mark.covers("FlexlinkCsmc.lag_correction=false")
@pytest.mark.parametrize("states", ["observer", "true"])
def test_stamps_on_jacobi_are_the_jacobi_sets_predictions(states, all_fmus):
    """On a Jacobi master the stamps show the FMUs the lag, and they compensate it as the
    Jacobi set's switches do on a loop without them (observer: the prediction form;
    controller: the law one step ahead): bound as a run binds the set, with the
    controller's lag correction off (the stamps' own addition), the stamped loop is the
    unstamped loop, to rounding."""
    jacobi = validated_set("jacobi", STEP)
    assert jacobi.unstamped  # the switches a loop without the stamps gets

    def run(spec):
        bind_set(spec, roles_of(spec), jacobi)
        return spec, CoSimulation(spec, all_fmus, schedule=Jacobi()).run()

    stamped_spec = preset("csmc", states, 2, stop=1.0)
    stamped_spec.instances["controller"].parameters["lag_correction"] = False
    stamped_spec, stamped = run(stamped_spec)
    switched_spec, switched = run(drop_time_stamps(preset("csmc", states, 2, stop=1.0)))
    assert "predict_steps" not in stamped_spec.instances["controller"].parameters
    assert switched_spec.instances["controller"].parameters["predict_steps"] == 1
    assert stamped.complete and switched.complete
    for name in ("plant.theta", "plant.q1", "plant.q2", "controller.tau"):
        np.testing.assert_allclose(stamped.column(name), switched.column(name),
                                   rtol=1e-9, atol=1e-12, err_msg=name)
    # the estimates too, but at the start: the switched prediction form publishes the prior
    # there, the stamped observer the estimate corrected with the measurement of t = 0
    for name in ("observer.theta_hat", "observer.q1_dot_hat"):
        np.testing.assert_allclose(stamped.column(name)[1:], switched.column(name)[1:],
                                   rtol=1e-9, atol=1e-12, err_msg=name)
    assert switched.column("observer.theta_hat")[0] == 0.1  # the prior
    assert abs(stamped.column("observer.theta_hat")[0]) < 0.05  # pulled towards theta = 0
    assert np.abs(stamped.column("controller.tau")).max() > 10.0


#: The one set for every master: the loop set's observer (the Kalman kind).
ONE_SET = LOOP_SET["observer"]


def _default_loop(schedule: str, fmus, step: float = STEP) -> tuple[dict, object]:
    """The default loop (FSMC on the observer, two modes) with :data:`ONE_SET`, 5 s."""
    spec = preset("fsmc", "observer", 2, step=step, stop=5.0)
    spec.instances["observer"].parameters.update({"communication_step": step, **ONE_SET})
    result = CoSimulation(spec, fmus, schedule=schedule_named(schedule)).run()
    assert result.complete, result.error
    return summarise(result, roles_of(spec), math.pi / 2), result


@pytest.fixture(scope="module")
def gauss_seidel_loops(all_fmus):
    return {step: _default_loop("gauss-seidel", all_fmus, step) for step in STEPS}


@pytest.fixture(scope="module")
def gauss_seidel_loop(gauss_seidel_loops):
    return gauss_seidel_loops[STEP]


#: The steps of the issue's range the default loop is held at on each schedule.
STEPS = (0.5e-3, 1e-3, 2e-3)


@pytest.mark.parametrize("step", STEPS, ids=[f"{s * 1e3:g}ms" for s in STEPS])
@pytest.mark.parametrize("schedule", ["jacobi", "step-then-pass"])
def test_one_fmu_set_runs_the_default_loop_alike_on_each_schedule(schedule, step,
                                                                 gauss_seidel_loops, all_fmus):
    """The default loop with one set for every master, against flexlink's Gauss-Seidel
    run of it at the same step: settling within 2 %, max |tip| and max |torque| within
    10 %, final angle within 1e-3 rad, rms torque at rest within 2x. Measured on Jacobi
    at 1 ms: 2.75 s / 4.36 mm / 91.6 N m / 0.18 N m against 2.75 / 4.36 / 91.7 / 0.18
    (without the controllers' lag correction the rest torque is 2.03x: see the test
    below); at 0.5 ms 1.00x, at 2 ms (no correction there, the model of one mode)
    4.43 mm / 93.0 N m / 5.4 N m against 4.34 / 91.2 / 3.7; step-then-pass: the
    Gauss-Seidel run."""
    reference, ref_run = gauss_seidel_loops[step]
    ours, result = _default_loop(schedule, all_fmus, step)
    assert ours["settling_time"] == pytest.approx(reference["settling_time"], rel=0.02)
    for key in ("max_abs_tip_deflection", "max_abs_torque"):
        assert ours[key] == pytest.approx(reference[key], rel=0.10), key
    assert abs(result.column("plant.theta")[-1] - ref_run.column("plant.theta")[-1]) < 1e-3
    ratio = ours["rms_torque_at_rest"] / reference["rms_torque_at_rest"]
    assert 0.5 <= ratio <= 2.0, ratio


@pytest.mark.covers("FlexlinkFsmc.lag_correction=false")
def test_the_lag_correction_is_what_keeps_the_jacobi_loop_quiet_at_rest(gauss_seidel_loop,
                                                                        all_fmus):
    """The default loop on Jacobi: with the controller's lag correction the rms torque at
    rest is Gauss-Seidel's to 10 % (measured 1.00x); without it 2.03x (the tail of the
    final approach decays slower, 6.2/s against 7.2/s in the linear analysis)."""
    reference, _ = gauss_seidel_loop
    rest = {}
    for on in (True, False):
        spec = preset("fsmc", "observer", 2, step=STEP, stop=5.0)
        spec.instances["observer"].parameters.update({"communication_step": STEP, **ONE_SET})
        spec.instances["controller"].parameters["lag_correction"] = on
        result = CoSimulation(spec, all_fmus, schedule=Jacobi()).run()
        assert result.complete, result.error
        rest[on] = (summarise(result, roles_of(spec), math.pi / 2)["rms_torque_at_rest"]
                    / reference["rms_torque_at_rest"])
    assert rest[True] == pytest.approx(1.0, abs=0.1), rest
    assert rest[False] > 1.8, rest


def test_step_then_pass_runs_the_robust_default_job_of_gauss_seidel(all_fmus):
    """The default job (robust design, FSMC on the observer, two modes, 1 ms) on the
    step-then-pass schedule is the Gauss-Seidel run bit for bit: what validates its
    parameter set (the FMUs' defaults) and the robust design on it."""
    from flexlink.designs import DESIGNS, apply_design

    def run(schedule):
        spec = preset("fsmc", "observer", 2, step=STEP, stop=1.0)
        apply_design(spec, DESIGNS["robust"], schedule)
        return CoSimulation(spec, all_fmus, schedule=schedule_named(schedule)).run()

    ours, gauss_seidel = run("step-then-pass"), run("gauss-seidel")
    assert ours.complete and ours.columns == gauss_seidel.columns
    np.testing.assert_array_equal(ours.values, gauss_seidel.values)
    assert np.abs(ours.column("controller.tau")).max() > 10.0
    assert validated_set("step-then-pass", STEP) is not None
    assert DESIGNS["robust"].validated_for("step-then-pass", STEP)


@pytest.mark.covers("FlexlinkPlant.torque_lead", "FlexlinkCsmc.tau_time", "FlexlinkFsmc.tau_time")
@pytest.mark.parametrize("order", [("controller", "plant", "observer"),
                                   ("observer", "controller", "plant"),
                                   ("controller", "observer", "plant")])
@pytest.mark.parametrize("controller", ["csmc", "fsmc"])
def test_a_controller_stepped_before_the_plant_allows_for_its_early_torque(order, controller,
                                                                          all_fmus):
    """Stepped before the plant, the controller's torque made for t_k+1 is held by the plant
    over t_k -> t_k+1: the plant's torque_lead (one step) shows it, and the controller takes
    the law at the state and time the torque meets, with no prediction. On true states the
    loop is then the Gauss-Seidel one (the torque over t_k -> t_k+1 from the state of t_k):
    bit for bit with the CSMC; the FSMC's boundary layer, which follows eta(theta), is one
    advance ahead of the torque it shapes (measured: theta within 1e-4 rad, peak torque
    within 0.5 %)."""
    from flexlink.orchestrator.schedules import StepThenPass

    def run(schedule):
        return CoSimulation(preset(controller, "true", 2, stop=1.0), all_fmus,
                            schedule=schedule).run()

    ours, gauss_seidel = run(StepThenPass(order)), run(schedule_named("gauss-seidel"))
    assert ours.complete
    np.testing.assert_allclose(ours.column("plant.torque_lead")[2:], STEP, rtol=1e-9)
    if controller == "csmc":
        for name in ("plant.theta", "plant.q1", "plant.q2", "plant.theta_dot"):
            np.testing.assert_array_equal(ours.column(name), gauss_seidel.column(name),
                                          err_msg=name)
    else:
        np.testing.assert_allclose(ours.column("plant.theta"), gauss_seidel.column("plant.theta"),
                                   rtol=0, atol=1e-4)
        peaks = [np.abs(r.column("controller.tau")).max() for r in (ours, gauss_seidel)]
        assert peaks[0] == pytest.approx(peaks[1], rel=5e-3)
    assert np.abs(gauss_seidel.column("controller.tau")).max() > 10.0
