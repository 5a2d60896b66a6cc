"""The linear loop analysis: its parts, its schedules, and its predictions against the
nonlinear FMU loop (flexlink's master, 1 ms).

The nonlinear checks fit the dominant discrete eigenvalue of a run's signal with a
second-order linear prediction (``y_(k+1) = a1 y_k + a2 y_(k-1)`` by least squares,
``z`` the roots of ``z^2 - a1 z - a2``): that is the mode the analysis predicts,
measured without any of the analysis' code.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from flexlink.fmus.build import cached_fmu
from flexlink.fmus.controllers.sliding import SlidingModeCore, SmcParameters
from flexlink.fmus.observer.kalman import KalmanCore
from flexlink.orchestrator.job import roles_of
from flexlink.orchestrator.master import CoSimulation
from flexlink.orchestrator.parameter_sets import VALIDATED_SETS, bind_set, validated_set
from flexlink.orchestrator.schedules import Jacobi, StepThenPass
from flexlink.orchestrator.system import drop_time_stamps, preset

from flexlink.analysis import (
    MASTERS,
    PHASES,
    LoopDesign,
    analyse,
    closed_loop_matrix,
    law_gain,
    observer_block,
    plant_block,
)
from flexlink.physics import LinkModel, LinkParameters

THETA_D = math.pi / 2
STEP = 1e-3
LOOPS = [(modes, states) for modes in (1, 2) for states in ("observer", "true")]


def _dominant_mode(y: np.ndarray, h: float) -> complex:
    """``ln(z) / h`` of the root pair of the least-squares AR(2) fit of ``y``."""
    design = np.column_stack([y[1:-1], y[:-2]])
    (a1, a2), *_ = np.linalg.lstsq(design, y[2:], rcond=None)
    z = np.roots([1.0, -a1, -a2]).astype(complex)
    s = np.log(z[np.argmax(z.imag)]) / h
    return complex(s.real, abs(s.imag))


def _run(controller, states, modes, schedule, stop, parameter_set=None, fmu_cache=None,
         **observer):
    # without the time stamps: the FMUs' form is their switches' (prediction_estimator,
    # predict_steps), as the analysis models it
    spec = drop_time_stamps(preset(controller, states, modes, step=STEP, stop=stop))
    bind_set(spec, roles_of(spec), parameter_set)
    spec.instances["observer"].parameters.update(observer)
    paths = {k: cached_fmu(k, fmu_cache) for k in {i.fmu for i in spec.instances.values()}}
    return CoSimulation(spec, paths, schedule=schedule).run()


# ------------------------------------------------------------------ the parts
@pytest.mark.parametrize("phase", PHASES)
def test_law_gain_is_the_derivative_of_the_controller_core(phase):
    """K == central differences of the CSMC core's torque, inside the boundary layer at
    the set-point and in the reaching phase (s = -20, far outside Phi = 0.59)."""
    core = SlidingModeCore(SmcParameters())
    base = np.array([THETA_D, 0.0, 0.0, 0.0] if phase == "boundary-layer"
                    else [THETA_D - 0.5, 0.0, 0.0, 0.0])
    steps = (1e-7, 1e-9, 1e-6, 1e-6)
    numeric = []
    for j, d in enumerate(steps):
        up, down = base.copy(), base.copy()
        up[j] += d
        down[j] -= d
        numeric.append((core.evaluate(1.0, tuple(up)).tau
                        - core.evaluate(1.0, tuple(down)).tau) / (2 * d))
    gain = law_gain(40.0, phase)
    np.testing.assert_allclose(gain, numeric, rtol=1e-5, atol=1e-6 * np.abs(gain).max())
    assert gain[1] == pytest.approx(-41_310.6, rel=1e-5)  # the 41 kN m per unit q21


def test_plant_block_samples_the_link():
    """ln(eig(Ad)) / h are the link's hub-free elastic frequencies (and the rigid zeros)."""
    for modes in (1, 2):
        block = plant_block(modes, STEP)
        s = np.log(np.linalg.eigvals(block.a).astype(complex)) / STEP
        elastic = np.sort(np.abs(s.imag[s.imag > 1.0]))
        want = LinkModel(LinkParameters(n_modes=modes)).free_hub_frequencies()
        np.testing.assert_allclose(elastic, want, rtol=1e-9)
        assert np.sum(np.abs(s) < 1e-6) == 2  # the rigid body: a double integrator


# ------------------------------------------------------------- the schedules
def test_jacobi_on_true_states_is_the_loop_with_the_torque_one_step_late():
    """Hand-built: x_(k+1) = Ad x_k + Bd K C x_(k-1), state (x_k, x_(k-1)); Gauss-Seidel:
    x_(k+1) = (Ad + Bd K C) x_k. The observer runs alongside, outside the loop: its own
    error poles exp(s h) join the spectrum. Same nonzero spectra as the generic
    interconnection."""
    observer = np.exp(np.array(LoopDesign(STEP).observer_poles) * STEP)
    for modes in (1, 2):
        block = plant_block(modes, STEP)
        kc = law_gain()[None, :] @ block.c
        n = block.a.shape[0]
        delayed = np.block([[block.a, block.b @ kc], [np.eye(n), np.zeros((n, n))]])
        for master, hand in (("gauss-seidel", block.a + block.b @ kc), ("jacobi", delayed)):
            got = np.linalg.eigvals(closed_loop_matrix(LoopDesign(STEP, modes, "true"), master))
            got = np.sort_complex(got[np.abs(got) > 1e-9])
            want = np.concatenate([np.linalg.eigvals(hand), observer])
            want = np.sort_complex(want[np.abs(want) > 1e-9])
            np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)


def test_without_feedthrough_both_schedules_are_one_loop():
    """Predictor and prediction estimator: no output depends on an input of the same
    point, so Jacobi adds no delay (only the exact zeros of its held inputs)."""
    design = LoopDesign(STEP, 2, "observer", prediction_estimator=True, predict_steps=1)
    spectra = []
    for master in MASTERS:
        z = np.linalg.eigvals(closed_loop_matrix(design, master))
        spectra.append(np.sort_complex(z[np.abs(z) > 1e-9]))
    np.testing.assert_allclose(spectra[0], spectra[1], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("step", [5e-4, 1e-3])
def test_stamped_jacobi_with_the_lag_correction_has_the_gauss_seidel_slow_mode(step):
    """The stamped controller one step late with its lag correction, assembled by the
    analysis' own wiring: the slow mode of the two-mode loop on true states is Gauss-Seidel's
    (1 ms: -7.22 + 23.56j rad/s; -6.19 + 23.58j without the correction), the loop is
    stable, and on the one-mode plant the mode stays within 0.5 % of Gauss-Seidel's."""
    def slow(modes, master, **late):
        return analyse(LoopDesign(step, plant_modes=modes, states="true", **late), master)

    for modes, band in ((2, 1e-6), (1, 5e-3)):
        reference = slow(modes, "gauss-seidel").slow_mode.s
        late = slow(modes, "jacobi", predict_steps=1, lag_correction=True)
        assert late.stable
        assert abs(late.slow_mode.s - reference) <= band * abs(reference), modes
    reference = slow(2, "gauss-seidel").slow_mode.s
    plain = slow(2, "jacobi", predict_steps=1).slow_mode.s
    assert -plain.real < 0.98 * -reference.real  # what the correction is for


def test_bad_input_is_refused_naming_the_field():
    with pytest.raises(ValueError, match="master = 'parallel'"):
        analyse(LoopDesign(STEP), "parallel")
    with pytest.raises(ValueError, match="phase = 'coasting'"):
        analyse(LoopDesign(STEP), "jacobi", "coasting")
    with pytest.raises(ValueError) as err:
        LoopDesign(0.0, plant_modes=3, states="estimated", predict_steps=2)
    for fragment in ("step = 0.0", "plant_modes = 3", "states = 'estimated'",
                     "predict_steps = 2"):
        assert fragment in str(err.value)
    with pytest.raises(ValueError, match="negative real part"):
        analyse(LoopDesign(STEP, observer_poles=(1.0, -2.0, -3.0, -4.0)), "jacobi")
    with pytest.raises(ValueError, match="lag_correction = True: needs predict_steps = 1"):
        LoopDesign(STEP, lag_correction=True)


# ---------------------------------------------------------- the Kalman kind
@pytest.mark.parametrize("master", ["gauss-seidel", "jacobi"])
def test_a_kalman_observer_on_the_plants_own_model_separates(master):
    """The separation principle: with the Kalman kind on the two-mode test-bed model
    (the plant's own linearisation), the loop on the estimates has the eigenvalues of the
    loop on the true states (where the observer runs alongside, out of the loop), to
    rounding, on either schedule; and the observer's own are its error dynamics
    ``(I - M C) Ad`` (:meth:`KalmanCore.error_matrix`)."""
    switches = {"observer": {"kind": "kalman", "prediction_estimator": master == "jacobi"},
                "controller": {"predict_steps": int(master == "jacobi")}}
    on_estimates, on_true = (
        np.sort_complex(analyse(LoopDesign.from_parameters(STEP, 2, states, switches),
                                master).eigenvalues) for states in ("observer", "true"))
    np.testing.assert_allclose(on_estimates, on_true, rtol=0, atol=1e-12)
    block = observer_block(STEP, kind="kalman")
    error = KalmanCore().error_matrix(STEP)
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(block.a)),
                               np.sort_complex(np.linalg.eigvals(error)), rtol=0, atol=1e-12)


def test_the_kalman_kind_follows_its_fmu_parameters():
    """``from_parameters`` reads the kind and its noise model; a coarser sensor (larger
    ``R``) makes a slower estimator: the error dynamics' radius grows."""
    fine = LoopDesign.from_parameters(STEP, 2, "observer", {"observer": {"kind": "kalman"}})
    coarse = LoopDesign.from_parameters(STEP, 2, "observer", {"observer": {
        "kind": "kalman", "measurement_resolution": 2 * math.pi / 4096}})
    assert fine.observer_kind == "kalman" and fine.measurement_var == pytest.approx(1e-10)
    assert coarse.measurement_var == pytest.approx(1e-10 + (2 * math.pi / 4096) ** 2 / 12)

    def radius(design):
        block = observer_block(STEP, kind="kalman", measurement_var=design.measurement_var)
        return np.abs(np.linalg.eigvals(block.a)).max()

    assert radius(coarse) > radius(fine)
    with pytest.raises(ValueError, match="observer kind = 'sliding-mode'"):
        LoopDesign(STEP, observer_kind="sliding-mode")


# ---------------------------------------------------------- the parameter sets
def _steps_of(parameter_set) -> list[float]:
    """The set's step, or a 0.05 ms grid of its range with its ends and measured steps."""
    if parameter_set.up_to is None:
        return [parameter_set.step]
    grid = np.arange(parameter_set.step, parameter_set.up_to + 1e-9, 0.05e-3)
    return sorted({*np.round(grid, 9).tolist(), parameter_set.up_to,
                   *parameter_set.steps_measured})


@pytest.mark.parametrize("parameter_set", VALIDATED_SETS,
                         ids=[f"{s.master}-{s.steps_text().replace(' ', '')}"
                              for s in VALIDATED_SETS])
def test_every_bound_set_is_stable_for_both_plants(parameter_set):
    """Radius < 1 in both phases of the law, one- and two-mode plant, both state sources,
    at every step of the set's range (a 0.05 ms grid)."""
    for step in _steps_of(parameter_set):
        assert parameter_set.covers(step)
        for modes, states in LOOPS:
            design = LoopDesign.from_parameters(step, modes, states,
                                                parameter_set.loop_parameters())
            for phase in PHASES:
                result = analyse(design, parameter_set.master, phase)
                assert result.spectral_radius < 1.0, (step, modes, states, phase, result)


@pytest.mark.parametrize("states", ["observer", "true"])
def test_the_unbound_jacobi_loop_at_1ms_on_two_modes_is_unstable(states):
    """The failure of issue 9: the FMUs' defaults on a Jacobi master, 1 ms, two modes.
    The second elastic mode (1665 rad/s hub-free) grows; on one mode the loop is stable."""
    result = analyse(LoopDesign(STEP, 2, states), "jacobi")
    assert result.spectral_radius > 1.0
    assert result.second_elastic_mode.damping < 0.0
    assert analyse(LoopDesign(STEP, 2, states), "gauss-seidel").stable
    assert analyse(LoopDesign(STEP, 1, "true"), "jacobi").stable


def test_the_kalman_kind_is_what_holds_the_loop_set_on_a_jacobi_master():
    """The loop set's one choice: with the predictions a Jacobi master's lag calls for
    (the stamps' form), the Luenberger kind (its default poles, the one-mode model)
    lets the second elastic mode grow on the two-mode observer loop; the Kalman kind,
    whose model has that mode, keeps it decaying. On Gauss-Seidel both are stable."""
    jacobi = validated_set("jacobi", STEP)
    assert jacobi.parameters["observer"]["kind"] == "kalman"
    switches = jacobi.loop_parameters()
    luenberger = {**switches, "observer": {**switches["observer"], "kind": "luenberger"}}
    kalman_loop = LoopDesign.from_parameters(STEP, 2, "observer", switches)
    luenberger_loop = LoopDesign.from_parameters(STEP, 2, "observer", luenberger)
    assert kalman_loop.observer_kind == "kalman"
    grows = analyse(luenberger_loop, "jacobi")
    assert not grows.stable and grows.second_elastic_mode.damping < 0.0
    for phase in PHASES:
        assert analyse(kalman_loop, "jacobi", phase).stable
    for kind in ({}, {"kind": "luenberger"}):
        on_time = LoopDesign.from_parameters(STEP, 2, "observer", {"observer": {
            "kind": "kalman", **kind}})
        assert analyse(on_time, "gauss-seidel").stable


# ------------------------------------------------ predictions against simulation
@pytest.mark.parametrize("master", MASTERS)
def test_slow_mode_is_the_nonlinear_loops_final_approach(master, fmu_cache, paper_loop_runs):
    """CSMC, true states, one mode, FMUs' defaults: theta - theta_d over 3.5-5 s (inside
    the boundary layer) decays as the predicted slow mode, frequency to 0.1 %, decay rate
    to 1 % (measured: -6.7126 + 23.5326j vs -6.7126 + 23.5327j on Gauss-Seidel;
    -0.779 + 21.557j vs -0.783 + 21.552j on Jacobi without the stamps; step-then-pass with
    them is the Gauss-Seidel loop)."""
    predicted = analyse(LoopDesign(STEP, 1, "true"), master).slow_mode.s
    if master == "gauss-seidel":
        result = paper_loop_runs("csmc", "true", 1)
    elif master == "jacobi":
        result = _run("csmc", "true", 1, Jacobi(), 5.0, fmu_cache=fmu_cache)
    else:  # with the time stamps, as the analysis models it
        spec = preset("csmc", "true", 1, step=STEP, stop=5.0)
        paths = {k: cached_fmu(k, fmu_cache) for k in {i.fmu for i in spec.instances.values()}}
        result = CoSimulation(spec, paths, schedule=StepThenPass()).run()
    late = result.time >= 3.5
    measured = _dominant_mode(result.column("plant.theta")[late] - THETA_D, STEP)
    assert measured.imag == pytest.approx(predicted.imag, rel=1e-3)
    assert measured.real == pytest.approx(predicted.real, rel=1e-2)


def test_growing_elastic_mode_is_the_nonlinear_loops_divergence(fmu_cache):
    """The unbound Jacobi loop, CSMC, true states, two modes: right after the switch-on
    the torque oscillates as the reaching-phase analysis predicts, growing (measured
    65 /s at 1946 rad/s over 0.03-0.08 s, predicted 67.4 /s at 1947 rad/s)."""
    predicted = analyse(LoopDesign(STEP, 2, "true"), "jacobi", "reaching").second_elastic_mode
    assert predicted.damping < 0.0
    result = _run("csmc", "true", 2, Jacobi(), 0.1, fmu_cache=fmu_cache)
    window = (result.time >= 0.03) & (result.time <= 0.08)
    tau = result.column("controller.tau")[window]
    measured = _dominant_mode(np.diff(tau, 2), STEP)  # the difference removes the trend
    assert measured.imag == pytest.approx(predicted.s.imag, rel=5e-3)
    assert measured.real == pytest.approx(predicted.s.real, rel=0.1)
