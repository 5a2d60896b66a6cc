"""The observer in the closed loop: plant, observer and controller FMUs, 1 ms, 5 s.

Run through the co-simulation master (``orchestrator.master.CoSimulation``,
Gauss-Seidel: plant -> observer -> controller at each t_k). Every run happens
once (module-scoped fixtures); the figures below were measured on the
development machine, theta_d = pi/2, settling = 2 % band.

Ratio to the run of the same controller and plant on true states (``states="true"``),
from the paper's initial estimate (and, Luenberger, from a zero one):

==========  =====  =====  =====  ========  ========  ============  ===============
kind        ctrl   modes  x0     ts ratio  tip rat.  torque ratio  max |e| [1]
==========  =====  =====  =====  ========  ========  ============  ===============
luenberger  csmc   1      paper  0.993     1.119     1.117         3.2e-5/7.5e-5
luenberger  csmc   2      paper  0.993     1.094     1.093         3.2e-5/6.9e-5
luenberger  fsmc   1      paper  0.995     1.111     1.110         1.2e-5/2.9e-5
luenberger  fsmc   2      paper  0.995     1.101     1.100         1.3e-5/2.7e-5
luenberger  (all)         zero   +0.001    the same  the same      the same
kalman      csmc   1      paper  1.000     1.018     1.018         9.6e-6/1.6e-5
kalman      csmc   2      paper  1.000     1.000     1.000         1.1e-8/1.2e-7
kalman      fsmc   1      paper  1.000     1.019     1.019         3.9e-6/6.5e-6
kalman      fsmc   2      paper  1.000     1.000     1.000         7.4e-9/1.8e-7
==========  =====  =====  =====  ========  ========  ============  ===============

[1] max |theta_hat - theta| [rad] / max |q1_hat - q21| [m] after 0.1 s.
True-state runs: settling 2.719 s (csmc), 2.753 s (fsmc); max |tip| 10.8 / 11.2 mm
(csmc, 1 / 2 modes), 4.24 / 4.36 mm (fsmc); max |tau| 232 / 235 N m (csmc),
90.7 / 91.7 N m (fsmc). Both kinds converge in their start-up stage, before the
controller switches on at 0.02 s (q1 error then 5.8e-5 m Luenberger, 7.9e-9 m
Kalman; 2.7e-3 m with the old Luenberger defaults, which made the 176.5 N m kick
at the switch-on that was the default job's peak torque): from the paper's initial
estimate and from a zero one the peaks are the same. What remains of the
Luenberger kind's 10-12 % is its nominal design model (eq. 10 and 28); the Kalman
kind's model is the link itself (on the one-mode plant its default two-mode model
is the mismatch of 2 %).

With a sensor, default job (FSMC, two modes; at rest = after 3.5 s):

=========================  ==========  ===============  ===========  ==========
sensor                     kind        torque RMS       tip RMS      ts ratio
=========================  ==========  ===============  ===========  ==========
12-bit encoder             luenberger  27.5 N m         1.43 mm      0.999
12-bit encoder             kalman      0.18 N m         0.028 mm     1.000
white noise 1e-3 rad       kalman      1.4 N m          0.475 mm     0.996
=========================  ==========  ===============  ===========  ==========

(ts ratio: to the same kind on an ideal sensor. White noise, seeds 0-4: torque RMS
1.4-2.7 N m, tip RMS 0.29-0.48 mm, settling within 0.7 %.)

Sliding-mode kind as published (published kbar, eq. 37-39, default internal step
5 us): at 0.02 s the estimate is still off by 0.025 rad, 0.78 m, 3.9 rad/s and
3.6 m/s (no convergence within 0.02 s); once the CSMC switches on with it, the
torque reaches 3e5 N m within 10 ms. On the one-mode plant the loop does not merely
degrade (model-facts.md: "diverges or degrades badly"): with these defaults it
diverges, the observer stops with fmi2Error at 0.029 s (q1_hat left its 1 m
bound), tip deflection 0.73 m by then. On the two-mode plant the plant stops with
fmi2Error at 0.025 s (its state diverged).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from flexlink.fmus.build import cached_fmu
from flexlink.fmus.observer.slave import ESTIMATE_NAMES
from flexlink.orchestrator.job import roles_of
from flexlink.orchestrator.master import CoSimulation
from flexlink.orchestrator.metrics import summarise
from flexlink.orchestrator.parameter_sets import bind_set
from flexlink.orchestrator.system import apply_parameter, preset

THETA_D = math.pi / 2
STEP = 1e-3
STOP = 5.0
CONTROLLERS = ("csmc", "fsmc")
PLANTS = (1, 2)
STARTS = ("paper", "zero")
PAPER_X0 = (0.1, 0.004, 0.2, 0.5)

#: (Bands of the design claim "as good as on true states"; regression guards on the
#: same ratios around the independent closed loops are in tests/test_cli.py.)
#: Asserted limits of issue 15 (measured maxima in brackets: Luenberger / Kalman).
SETTLING_TOLERANCE = 0.02  # |ts / ts_true - 1| (0.007 / 0.0002)
PEAK_RATIO = 1.15  # max |tip| and max |tau| over the true-state run's (1.119 / 1.019)
#: max |estimate - true| after 0.1 s: theta [rad], q21 [m], thetadot [rad/s], q21dot [m/s]
ERROR_BOUNDS = {"theta": 1e-4, "q1": 2.5e-4, "theta_dot": 0.12, "q1_dot": 0.1}
# measured: 3.2e-5, 7.5e-5, 0.04, 0.03 (Luenberger; Kalman: 9.6e-6, 1.6e-5, 0.01, 0.01)
#: The sensor targets of issue 15 (default job; measured in the module docstring).
QUIET = {"12-bit": (11.0, 0.6e-3), "white": (17.0, 0.6e-3)}  # torque RMS [N m], tip RMS [m]
SENSOR_SETTLING_TOLERANCE = 0.05


def _run(fmu_cache, controller: str, modes: int, states: str = "observer",
         start: str = "paper", stop: float = STOP, sensor: dict | None = None,
         **observer_params):
    spec = preset(controller=controller, states=states, plant_modes=modes, step=STEP,
                  stop=stop, sensor="ideal" if sensor is None else "encoder")
    if start == "zero":
        for name in ESTIMATE_NAMES:
            apply_parameter(spec, "observer", name + "_start", 0.0)
    for name, value in observer_params.items():
        apply_parameter(spec, "observer", name, value)
    for name, value in (sensor or {}).items():
        apply_parameter(spec, "sensor", name, value)
    bind_set(spec, roles_of(spec), None)  # as cosim run: the Kalman kind's sensor model
    paths = {k: cached_fmu(k, fmu_cache) for k in {i.fmu for i in spec.instances.values()}}
    result = CoSimulation(spec, paths).run()
    return result, summarise(result, roles_of(spec), theta_d=THETA_D)


def _paper(paper_loop_runs, controller: str, modes: int, states: str):
    """The loop with every default (the paper's initial estimate): the session's run."""
    result = paper_loop_runs(controller, states, modes)
    spec = preset(controller=controller, states=states, plant_modes=modes, step=STEP, stop=STOP)
    return result, summarise(result, roles_of(spec), theta_d=THETA_D)


@pytest.fixture(scope="module")
def true_runs(paper_loop_runs):
    return {(c, m): _paper(paper_loop_runs, c, m, "true") for c in CONTROLLERS for m in PLANTS}


@pytest.fixture(scope="module")
def luenberger_runs(fmu_cache, paper_loop_runs):
    return {(c, m, s): (_paper(paper_loop_runs, c, m, "observer") if s == "paper"
                        else _run(fmu_cache, c, m, start=s))
            for c in CONTROLLERS for m in PLANTS for s in STARTS}


@pytest.fixture(scope="module")
def kalman_runs(fmu_cache):
    return {(c, m): _run(fmu_cache, c, m, kind="kalman") for c in CONTROLLERS for m in PLANTS}


CASES = [(c, m, s) for c in CONTROLLERS for m in PLANTS for s in STARTS]
LOOPS = [(c, m) for c in CONTROLLERS for m in PLANTS]


def test_true_state_runs_settle(true_runs):
    # The reference itself: complete, settled within the 5 s, the tip at rest.
    for (c, m), (result, summary) in true_runs.items():
        assert result.complete, (c, m, result.error)
        assert 2.0 < summary["settling_time"] < 3.5, (c, m, summary)
        theta = result.column("plant.theta")
        assert abs(theta[-1] - THETA_D) < 0.02 * THETA_D
        assert abs(result.column("plant.tip_deflection")[-1]) < 1e-3


def test_the_initial_estimate_is_applied(luenberger_runs):
    # The prior is the parameter; the first correction moves theta_hat towards 0.
    (paper, _), (zero, _) = luenberger_runs["csmc", 1, "paper"], luenberger_runs["csmc", 1, "zero"]
    assert 0.0 < paper.column("observer.theta_hat")[0] < PAPER_X0[0]
    assert paper.column("observer.q1_dot_hat")[0] != 0.0
    assert [zero.column(f"observer.{n}")[0] for n in ESTIMATE_NAMES] == [0.0] * 4


def _assert_as_good_as_true_states(result, summary, reference, error_bounds) -> None:
    """Issue 15's "as good as on true states": stable and at rest on the set-point,
    2 % settling within 2 % of the true-state run, peaks at most 1.15x its."""
    assert result.complete, result.error
    assert summary["final_time"] == pytest.approx(STOP)
    theta = result.column("plant.theta")
    assert np.all(np.abs(theta[-500:] - THETA_D) < 0.02 * THETA_D)
    assert np.abs(result.column("plant.tip_deflection")[-500:]).max() < 1e-3
    ratio = summary["settling_time"] / reference["settling_time"]
    assert abs(ratio - 1.0) <= SETTLING_TOLERANCE, (summary["settling_time"], ratio)
    tip = summary["max_abs_tip_deflection"] / reference["max_abs_tip_deflection"]
    torque = summary["max_abs_torque"] / reference["max_abs_torque"]
    assert tip <= PEAK_RATIO and torque <= PEAK_RATIO, (tip, torque)
    errors = summary["max_abs_estimation_error"]
    for state, bound in error_bounds.items():
        assert errors[state] < bound, (state, errors[state])


@pytest.mark.parametrize("case", CASES, ids=["-".join(map(str, c)) for c in CASES])
def test_luenberger_closes_the_loop(case, luenberger_runs, true_runs):
    controller, modes, _ = case
    result, summary = luenberger_runs[case]
    _assert_as_good_as_true_states(result, summary, true_runs[controller, modes][1],
                                   ERROR_BOUNDS)


@pytest.mark.parametrize("loop", LOOPS, ids=["-".join(map(str, c)) for c in LOOPS])
def test_kalman_closes_the_loop_as_on_true_states(loop, kalman_runs, true_runs):
    """On its own model (the two-mode plant) the Kalman kind's loop is the true-state
    loop to 1 % (measured: the same to 4 digits); on the one-mode plant within 1.15x."""
    result, summary = kalman_runs[loop]
    reference = true_runs[loop][1]
    _assert_as_good_as_true_states(result, summary, reference,
                                   {k: v / 3 for k, v in ERROR_BOUNDS.items()})
    if loop[1] == 2:
        for key in ("max_abs_tip_deflection", "max_abs_torque", "settling_time"):
            assert summary[key] == pytest.approx(reference[key], rel=0.01), key


def test_the_start_up_stage_converges_before_the_controller_acts(fmu_cache, luenberger_runs,
                                                                kalman_runs):
    """At 0.02 s (the switch-on) the q1 error is below 1e-4 m (Luenberger, measured
    5.8e-5) and 1e-6 m (Kalman, 7.9e-9), from 0.004 m; without the start-up stage the
    Luenberger kind's robust poles leave 1.5e-2 m, and the loop fails (measured at 0.152 s:
    the stage is what makes these poles usable)."""
    def error_at_switch_on(result):
        k = int(np.argmin(np.abs(result.time - 0.02)))
        assert result.time[k] == pytest.approx(0.02)
        return abs(result.column("observer.q1_hat")[k] - result.column("plant.q1")[k])

    assert error_at_switch_on(luenberger_runs["fsmc", 2, "paper"][0]) < 1e-4
    assert error_at_switch_on(kalman_runs["fsmc", 2][0]) < 1e-6
    without, _ = _run(fmu_cache, "fsmc", 2, stop=0.5, startup_time=0.0)
    assert error_at_switch_on(without) > 1e-3
    assert without.error is not None and "diverged" in str(without.error)


def test_luenberger_estimation_errors_independently(luenberger_runs):
    # Recompute the metric from the columns (not through summarise): the worst case.
    result, _ = luenberger_runs["csmc", 2, "paper"]
    late = result.time > 0.1
    e_theta = result.column("observer.theta_hat") - result.column("plant.theta")
    e_q = result.column("observer.q1_hat") - result.column("plant.q1")
    assert np.abs(e_theta[late]).max() < ERROR_BOUNDS["theta"]
    assert np.abs(e_q[late]).max() < ERROR_BOUNDS["q1"]
    # and the observer has converged long before: over the last second, errors of
    # the same order as the true-state run's (the unmodelled second mode)
    tail = result.time > STOP - 1.0
    assert np.abs(e_theta[tail]).max() < 2e-5


# ---------------------------------------------------------------- with a sensor
#: The encoders of issue 15's targets (the encoder FMU's parameters).
TWELVE_BIT = {"counts_per_revolution": 4096}
WHITE = {"counts_per_revolution": 0, "noise_std": 1e-3}


@pytest.fixture(scope="module")
def sensor_runs(fmu_cache):
    """The default job (FSMC, two modes) with the Kalman kind behind a 12-bit encoder and
    behind white noise of 1e-3 rad, and the Luenberger kind behind the 12-bit encoder."""
    return {("kalman", "12-bit"): _run(fmu_cache, "fsmc", 2, sensor=TWELVE_BIT, kind="kalman"),
            ("kalman", "white"): _run(fmu_cache, "fsmc", 2, sensor=WHITE, kind="kalman"),
            ("luenberger", "12-bit"): _run(fmu_cache, "fsmc", 2, sensor=TWELVE_BIT,
                                           kind="luenberger")}


@pytest.mark.parametrize("sensor", ["12-bit", "white"])
def test_the_kalman_loop_is_quiet_at_rest_behind_a_coarse_or_noisy_sensor(
        sensor, sensor_runs, kalman_runs):
    """Issue 15: torque RMS at rest <= 11 N m (12-bit; white noise: 17 N m), tip RMS <= 0.6
    mm, settling within 5 % of the ideal-sensor run, no divergence (measured 0.18 N m,
    0.028 mm, 1.000; white: 1.4 N m, 0.475 mm, 0.996). The observer was told the sensor
    (measurement_resolution 2 pi / 4096 or measurement_noise_std 1e-3, bound from the
    encoder's parameters as cosim run binds them). Behind the encoder the count's dead
    zone keeps the torque at rest within 1.5x of the ideal sensor's (1.0x; without it the
    filter chased the rounding error: 3.2 N m, 18x); white noise raises it (7.9x)."""
    (result, summary), (_, ideal) = sensor_runs["kalman", sensor], kalman_runs["fsmc", 2]
    assert result.complete, result.error
    torque_bound, tip_bound = QUIET[sensor]
    assert summary["rms_torque_at_rest"] <= torque_bound
    assert summary["rms_tip_deflection_at_rest"] <= tip_bound
    ratio = summary["settling_time"] / ideal["settling_time"]
    assert abs(ratio - 1.0) <= SENSOR_SETTLING_TOLERANCE, ratio
    # the sensor was really in the loop, and the observer was told about it
    measured = result.column("sensor.theta_measured")
    assert np.abs(measured - result.column("plant.theta")).max() > 1e-4
    if sensor == "12-bit":
        assert summary["rms_torque_at_rest"] <= 1.5 * ideal["rms_torque_at_rest"]
    else:
        assert summary["rms_torque_at_rest"] > 3 * ideal["rms_torque_at_rest"]


def test_the_kalman_kind_halves_the_luenberger_chatter_of_a_12_bit_encoder(sensor_runs):
    """At most half of the Luenberger kind's torque RMS at rest behind the same encoder
    (measured 0.18 against 27.5 N m; issue 15 measured 21.9 N m with the old defaults),
    and the tip's (0.028 against 1.43 mm)."""
    (_, kalman), (_, luenberger) = sensor_runs["kalman", "12-bit"], sensor_runs[
        "luenberger", "12-bit"]
    assert kalman["rms_torque_at_rest"] <= 0.5 * luenberger["rms_torque_at_rest"]
    assert kalman["rms_tip_deflection_at_rest"] <= 0.5 * luenberger["rms_tip_deflection_at_rest"]


# ---------------------------------------------------------------- sliding mode
SMO_STOP = 0.1


@pytest.fixture(scope="module")
def sliding_runs(fmu_cache):
    return {m: _run(fmu_cache, "csmc", m, stop=SMO_STOP, kind="sliding-mode") for m in PLANTS}


def test_sliding_mode_does_not_converge_within_0_02_s(sliding_runs):
    # Torque is 0 before 0.02 s (controller off), so this is the observer alone.
    result, _ = sliding_runs[1]
    k = int(np.argmin(np.abs(result.time - 0.02)))
    assert result.time[k] == pytest.approx(0.02)
    errors = [abs(result.column(f"observer.{est}")[k] - result.column(f"plant.{true}")[k])
              for est, true in zip(ESTIMATE_NAMES, ("theta", "q1", "theta_dot", "q1_dot"),
                                   strict=True)]
    # measured 0.025 rad, 0.78 m, 3.9 rad/s, 3.6 m/s; the start errors were
    # 0.1 rad, 0.004 m, 0.2 rad/s, 0.5 m/s: q21 and the rates got worse
    assert errors[0] > 0.01
    assert errors[1] > 0.1  # 25x its start error
    assert errors[2] > 1.0 and errors[3] > 1.0


def test_sliding_mode_loop_diverges_on_the_one_mode_plant(sliding_runs):
    result, summary = sliding_runs[1]
    # far above the true-state run (10.8 mm, 232 N m) before it stops
    assert summary["max_abs_tip_deflection"] > 0.06  # measured 0.73 m
    assert summary["max_abs_torque"] > 400.0  # measured 3.05e5 N m
    # an error status from the observer FMU (its divergence bound), not a crash
    error = result.error
    assert error is not None and not result.complete
    assert "observer" in str(error) and "diverged" in str(error)
    assert 0.02 < result.time[-1] < 0.05  # measured 0.029 s


def test_sliding_mode_loop_diverges_on_the_two_mode_plant(sliding_runs):
    result, summary = sliding_runs[2]
    error = result.error
    assert error is not None and not result.complete
    # measured: the plant stops at 0.025 s, its state diverged (torque 1.4e5 N m)
    assert "plant" in str(error) or "observer" in str(error)
    assert "diverged" in str(error)
    assert 0.02 < result.time[-1] < 0.05
    assert summary["max_abs_torque"] > 1e4
    # the recorded values (up to the last good point) are finite
    assert np.all(np.isfinite(result.values))


def test_sliding_mode_loop_with_fsmc_on_the_two_mode_plant_stops_cleanly(fmu_cache):
    result, _ = _run(fmu_cache, "fsmc", 2, stop=SMO_STOP, kind="sliding-mode")
    assert result.error is not None
    assert any(word in str(result.error) for word in ("diverged", "non-finite"))
    assert 0.02 < result.time[-1] < 0.05
