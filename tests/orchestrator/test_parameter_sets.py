"""The Jacobi parameter sets, validated on three Jacobi masters against flexlink's own loop.

For every step with a validated Jacobi set, all eight loops (CSMC/FSMC x observer/true
states x one/two modes, 5 s), with the set bound by role (:func:`bind_set`) as
``flexlink export`` binds it (the observer of its Kalman kind as the Kalman observer
FMU, whose parameters are all numbers), run on

- flexlink's master with the Jacobi schedule (libcosim's initial value iterations),
- OSP libcosim through libcosimpy, from an SSP written with the set's bindings,
- fmpy's ``simulate_ssp`` from the same SSP (connectors start at 0.0),

and each run must, against flexlink's Gauss-Seidel run of the same loop with the same
set at the same step: complete; settle (2 % band) within 2 %; have max |tip deflection|
and max |torque| within 10 %; end within 1e-3 rad of its final hub angle; and keep the
rms torque at rest (t > 3.5 s) within 2x (measured 0.97-1.21x: the controllers' lag
correction gives the late loop the on-time loop's slow mode, ``studies/master_lag.py``).
flexlink's Jacobi run equals libcosim's to 1e-9 of each signal's peak.

The figures each set was chosen with are in its ``evidence``
(:data:`flexlink.orchestrator.parameter_sets.VALIDATED_SETS`).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from flexlink.orchestrator.job import roles_of
from flexlink.orchestrator.master import CoSimulation
from flexlink.orchestrator.metrics import summarise
from flexlink.orchestrator.parameter_sets import bind_set, validated_set, validated_steps
from flexlink.orchestrator.schedules import GaussSeidel, Jacobi
from flexlink.orchestrator.system import (
    CONTROLLERS,
    STATE_SOURCES,
    drop_time_stamps,
    preset,
    use_kalman_observer_fmu,
)

THETA_D = math.pi / 2
STOP = 5.0
PAPERS_STEP = 1e-3
LOOPS = [(c, s, m) for c in CONTROLLERS for s in STATE_SOURCES for m in (1, 2)]
HOSTS = ("flexlink", "libcosim", "fmpy")
JACOBI_STEPS = validated_steps("jacobi")

#: Asserted bands against the Gauss-Seidel run of the same loop and set.
SETTLING_BAND = 0.02
PEAK_BAND = 0.10
FINAL_BAND = 1e-3  # rad
REST_FACTOR = 2.0


def _stop(step: float) -> float:
    """A whole number of steps, up to :data:`STOP` (a step that does not divide 5 s ends
    with a shorter one, which each master takes its own way)."""
    return round(math.floor(STOP / step + 1e-9) * step, 12)


def _spec(loop, step, sensor="ideal"):
    spec = preset(*loop, step=step, stop=_stop(step), sensor=sensor)
    bind_set(spec, roles_of(spec), validated_set("jacobi", step))
    return use_kalman_observer_fmu(spec)


class _Runs:
    """Every run once, on first use (the tests below share them)."""

    def __init__(self, fmus, tmp_path_factory) -> None:
        self.fmus = fmus
        self.tmp = tmp_path_factory
        self.cache: dict = {}

    def gauss_seidel(self, loop, step, sensor="ideal"):
        key = ("gauss-seidel", loop, step, sensor)
        if key not in self.cache:
            spec = _spec(loop, step, sensor)
            result = CoSimulation(spec, self.fmus, schedule=GaussSeidel()).run()
            self.cache[key] = (result, summarise(result, roles_of(spec), THETA_D))
        return self.cache[key]

    def jacobi(self, loop, step, host, sensor="ideal"):
        key = (host, loop, step, sensor)
        if key not in self.cache:
            spec = _spec(loop, step, sensor)
            if host == "flexlink":
                result = CoSimulation(spec, self.fmus, schedule=Jacobi()).run()
            else:
                from flexlink.export import (
                    simulate_ssp_fmpy,
                    simulate_ssp_libcosim,
                    write_ssp,
                )

                ssp = write_ssp(spec, self.fmus, self.tmp.mktemp("ssp") / "loop.ssp")
                run = simulate_ssp_libcosim if host == "libcosim" else simulate_ssp_fmpy
                result = run(ssp, step, _stop(step))
            self.cache[key] = (result, summarise(result, roles_of(spec), THETA_D))
        return self.cache[key]


@pytest.fixture(scope="module")
def runs(all_fmus, tmp_path_factory):
    return _Runs(all_fmus, tmp_path_factory)


@pytest.mark.parametrize(("given", "master", "kind"), [
    ({}, "gauss-seidel", "kalman"),               # behind an encoder: the quiet kind
    ({"kind": "luenberger"}, "gauss-seidel", "luenberger"),  # the user's choice wins
    ({}, "jacobi", "kalman"),                     # the set's kind too
    # poles of its own (the robust design's): behind an encoder the quiet kind all the same
    ({"flex_pole_re": -196.5, "flex_pole_im": 679.0, "rigid_pole_1": -63.7,
      "rigid_pole_2": -63.8}, "jacobi", "kalman"),
])
def test_the_observer_behind_an_encoder_is_the_kalman_kind_unless_chosen(given, master, kind):
    spec = preset("fsmc", "observer", 2, PAPERS_STEP, STOP, "encoder")
    spec.instances["sensor"].parameters["counts_per_revolution"] = 1024
    spec.instances["observer"].parameters.update(given)
    bind_set(spec, roles_of(spec), validated_set(master, PAPERS_STEP))
    observer = spec.instances["observer"].parameters
    assert observer.get("kind") == kind
    if kind == "kalman":  # told the encoder's count angle
        assert observer["measurement_resolution"] == 2 * math.pi / 1024
        assert observer["measurement_noise_std"] == 0.0
    else:
        assert "measurement_resolution" not in observer


def test_bind_set_records_every_value_it_sets_and_what_set_it():
    """The bindings list exactly the parameters bind_set added (the spec's before/after
    difference), each with the cause the caller named; a value the user gave is neither
    overwritten nor listed. (A loop without the time stamps: the set's switches too.)"""
    spec = drop_time_stamps(preset("fsmc", "observer", 2, PAPERS_STEP, STOP, "encoder"))
    spec.instances["observer"].parameters["rigid_pole_1"] = -321.0  # the user's choice
    before = {n: dict(i.parameters) for n, i in spec.instances.items()}
    causes = {"step": "--step 0.001", "sensor": "--sensor encoder", "set": "--master jacobi"}
    made = bind_set(spec, roles_of(spec), validated_set("jacobi", PAPERS_STEP), causes)
    added = {(n, k): v for n, i in spec.instances.items() for k, v in i.parameters.items()
             if k not in before[n]}
    assert {(b.instance, b.parameter): b.value for b in made} == added
    assert spec.bindings == made
    jacobi = validated_set("jacobi", PAPERS_STEP).loop_parameters()
    by_set = {(b.instance, b.parameter) for b in made if b.option == "--master jacobi"}
    # the kind: the sensor's (bound first, for the encoder), and the set's too
    assert by_set == {(role, k) for role, values in jacobi.items() for k in values} - {
        ("observer", "kind")}
    assert spec.instances["observer"].parameters["rigid_pole_1"] == -321.0
    step = [b for b in made if b.option == "--step 0.001"]
    assert [(b.parameter, b.value) for b in step] == [("communication_step", PAPERS_STEP)]
    assert [b.parameter for b in made if b.option == "--sensor encoder"] == [
        "kind", "measurement_resolution", "measurement_noise_std"]


@pytest.mark.parametrize(("states", "master"), [("observer", "jacobi"), ("true", "jacobi"),
                                               ("observer", "gauss-seidel")])
def test_behind_an_encoder_a_lagging_controller_keeps_its_lag_correction(states, master):
    """Behind an encoder the set binds no ``lag_correction``: the FMU's default (on) runs.
    With the Kalman observer's dead zone the correction feeds no count back (before it,
    7.5-9.1 N m at rest on the CSMC; the encoder test below holds the bands with it)."""
    spec = preset("csmc", states, 2, PAPERS_STEP, STOP, "encoder")
    bind_set(spec, roles_of(spec), validated_set(master, PAPERS_STEP))
    assert "lag_correction" not in spec.instances["controller"].parameters


def test_without_a_sensor_the_observer_kind_is_the_fmus_default():
    spec = preset("fsmc", "observer", 2, PAPERS_STEP, STOP, "ideal")
    bind_set(spec, roles_of(spec), validated_set("gauss-seidel", PAPERS_STEP))
    assert "kind" not in spec.instances["observer"].parameters


def test_there_is_a_jacobi_set_at_the_papers_step():
    assert PAPERS_STEP in JACOBI_STEPS
    jacobi = validated_set("jacobi", PAPERS_STEP)
    assert jacobi.parameters == {"observer": {"kind": "kalman"}}
    assert jacobi.unstamped["controller"]["predict_steps"] == 1
    assert jacobi.unstamped["observer"]["prediction_estimator"] is True


def test_the_set_binds_only_numbers_as_exported():
    """An exported loop sets no String (fmpy's simulate_ssp cannot, CoFmuPy sets every
    parameter as a Real): with the stamps and the Kalman observer FMU, what the set and
    the step bind is one Real and one Integer, the Kalman model's modes told the controller
    (the preset's own choice is the plant's ``n_modes``)."""
    spec = _spec(("fsmc", "observer", 2), PAPERS_STEP)
    assert spec.instances["observer"].fmu == "kalman_observer"
    assert {name: inst.parameters for name, inst in spec.instances.items()
            if inst.parameters} == {"observer": {"communication_step": PAPERS_STEP},
                                    "controller": {"state_model_modes": 2},
                                    "plant": {"n_modes": 2}}


CASES = [(step, loop, host) for step in JACOBI_STEPS for loop in LOOPS for host in HOSTS]


@pytest.mark.parametrize(("step", "loop", "host"), CASES,
                         ids=[f"{s * 1e3:g}ms-{'-'.join(map(str, lp))}-{h}"
                              for s, lp, h in CASES])
def test_jacobi_set_runs_the_papers_loop_as_gauss_seidel_does(runs, step, loop, host):
    if host == "libcosim":
        pytest.importorskip("libcosimpy")
    _assert_within_bands(runs.jacobi(loop, step, host), runs.gauss_seidel(loop, step))


def _assert_within_bands(run, reference_run):
    (result, summary), (reference_result, reference) = run, reference_run
    assert result.error is None and np.all(np.isfinite(result.values)), result.error
    assert result.time[-1] == pytest.approx(reference_result.time[-1])
    assert reference_result.time[-1] > STOP - 2e-3  # a whole number of steps, to 5 s
    settling = summary["settling_time"]
    assert settling is not None, summary
    assert abs(settling / reference["settling_time"] - 1.0) <= SETTLING_BAND, (
        settling, reference["settling_time"])
    for metric in ("max_abs_tip_deflection", "max_abs_torque"):
        ratio = summary[metric] / reference[metric]
        assert abs(ratio - 1.0) <= PEAK_BAND, (metric, summary[metric], reference[metric])
    final = reference_result.column("plant.theta")[-1]
    assert abs(result.column("plant.theta")[-1] - final) <= FINAL_BAND
    rest = summary["rms_torque_at_rest"] / reference["rms_torque_at_rest"]
    assert 1.0 / REST_FACTOR <= rest <= REST_FACTOR, (summary["rms_torque_at_rest"],
                                                      reference["rms_torque_at_rest"])


@pytest.mark.covers("FlexlinkCsmc.state_model_modes=2", "FlexlinkFsmc.state_model_modes=2",
                    "FlexlinkCsmc.state_model_modes=0", "FlexlinkFsmc.state_model_modes=0")
@pytest.mark.parametrize("controller", CONTROLLERS)
def test_at_2_ms_a_late_controller_on_true_states_holds_on_the_links_own_prediction(
        runs, all_fmus, controller):
    """The two-mode plant's true states at 2 ms on Jacobi: told the plant's modes (the
    preset's ``state_model_modes = 2``) the controller predicts them on the link and the
    loop holds the bands (above); on the design model (``state_model_modes = 0``) the
    loop diverges (analysis: radius 1.33)."""
    loop = (controller, "true", 2)
    spec = _spec(loop, 2e-3)
    assert spec.instances["controller"].parameters["state_model_modes"] == 2
    _assert_within_bands(runs.jacobi(loop, 2e-3, "flexlink"), runs.gauss_seidel(loop, 2e-3))
    spec.instances["controller"].parameters["state_model_modes"] = 0
    result = CoSimulation(spec, all_fmus, schedule=Jacobi()).run()
    assert result.error is not None and "diverged" in str(result.error), result.error


ENCODER_CASES = [(step, loop) for step in JACOBI_STEPS for loop in LOOPS]


@pytest.mark.parametrize(("step", "loop"), ENCODER_CASES,
                         ids=[f"{s * 1e3:g}ms-{'-'.join(map(str, lp))}" for s, lp in ENCODER_CASES])
def test_behind_the_12_bit_encoder_jacobi_runs_the_loop_as_gauss_seidel_does(runs, step, loop):
    """The Kalman observer does not correct a prediction within the count the encoder
    reads (``KalmanCore``'s dead zone), and the late controllers keep their lag
    correction: without the dead zone the filter chased the rounding error near rest and
    4 of the 8 loops missed at 0.5 ms (the Gauss-Seidel observer loops kept a limit cycle
    at rest 2.5-20 times the Jacobi ones'); with it but without the correction the four
    observer loops at 1 ms kept 2.05-2.3x the Gauss-Seidel rest torque."""
    _assert_within_bands(runs.jacobi(loop, step, "flexlink", "encoder"),
                         runs.gauss_seidel(loop, step, "encoder"))
    spec = _spec(loop, step, "encoder")
    if loop[1] == "observer":  # the observer was told the encoder's count
        assert spec.instances["observer"].parameters["measurement_resolution"] == (
            pytest.approx(2 * math.pi / 4096))


LIBCOSIM_CASES = [(step, loop) for step in JACOBI_STEPS for loop in LOOPS]


@pytest.mark.parametrize(("step", "loop"), LIBCOSIM_CASES,
                         ids=[f"{s * 1e3:g}ms-{'-'.join(map(str, lp))}"
                              for s, lp in LIBCOSIM_CASES])
def test_flexlink_jacobi_equals_libcosim(runs, step, loop):
    """Same FMUs, same calls: to 1e-9 of each signal's peak (libcosim counts time in
    integer nanoseconds). Row 0 is skipped: libcosim's observer has nothing before the
    first step."""
    pytest.importorskip("libcosimpy")
    ours, _ = runs.jacobi(loop, step, "flexlink")
    theirs, _ = runs.jacobi(loop, step, "libcosim")
    assert sorted(theirs.columns) == sorted(ours.columns)
    np.testing.assert_allclose(theirs.time, ours.time, rtol=0, atol=1e-12)
    for name in ours.columns:
        want = ours.column(name)[1:]
        np.testing.assert_allclose(theirs.column(name)[1:], want, rtol=0,
                                   atol=1e-9 * max(1.0, np.abs(want).max()), err_msg=name)


@pytest.mark.parametrize(("master", "step", "kind", "bound"), [
    ("jacobi", 1e-3, "kalman", 2),      # the Kalman model of two modes below 1.886 ms
    ("jacobi", 2e-3, "kalman", 1),      # of one above
    ("gauss-seidel", 1e-3, "kalman", None),   # no lag: nothing to predict
    ("jacobi", 1e-3, "luenberger", None),     # the design model's estimates: its default
])
def test_a_late_controller_on_kalman_estimates_is_told_the_observers_model(
        master, step, kind, bound):
    """bind_set tells a controller on a Kalman observer's estimates the modes of the
    observer's model (kalman.model_modes_for), on a lagging master's set only."""
    spec = preset("fsmc", "observer", 2, step, STOP)
    spec.instances["observer"].parameters["kind"] = kind
    made = bind_set(spec, roles_of(spec), validated_set(master, step))
    assert spec.instances["controller"].parameters.get("state_model_modes") == bound
    assert [b.value for b in made if b.parameter == "state_model_modes"] == (
        [bound] if bound else [])
