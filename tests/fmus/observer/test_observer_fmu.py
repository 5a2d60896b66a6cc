"""The observer FMU through fmpy: validation, feedthrough, errors, agreement with the cores."""

from __future__ import annotations

import numpy as np
import pytest
from flexlink.fmus.observer.kalman import KalmanCore, measurement_variance
from flexlink.fmus.observer.luenberger import LuenbergerCore
from flexlink.fmus.observer.sliding import SlidingModeCore
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from ..helpers import Instance, instance, observer_of_kind

ESTIMATES = ("theta_hat", "q1_hat", "theta_dot_hat", "q1_dot_hat")
PAPER_X0 = [0.1, 0.004, 0.2, 0.5]


def _sliding(fmu, name="smo", **params):
    return observer_of_kind(fmu, "sliding-mode", name, **params)


def _error_messages(inst, call) -> list[str]:
    with pytest.raises(FMICallException) as err:
        call()
    assert err.value.status == 3  # fmi2Error
    return [text for status, text in inst.messages if status == 3]


def _error_text(inst, call) -> str:
    return " ".join(_error_messages(inst, call))


def test_validates_clean_with_string_parameter(observer_fmu):
    assert validate_fmu(str(observer_fmu)) == []
    md = read_model_description(str(observer_fmu))
    by_name = {v.name: v for v in md.modelVariables}
    assert by_name["kind"].type == "String" and by_name["kind"].start == "luenberger"
    assert by_name["theta"].unit == "rad" and by_name["tau"].unit == "N.m"
    outputs = {o.variable.name: o for o in md.outputs}
    assert set(outputs) == {*ESTIMATES, "innovation", "estimate_time"}
    # the estimate time is the observer's own (no feedthrough); the rest feed through from
    # theta and its time stamp, never from tau
    assert [d.name for d in outputs.pop("estimate_time").dependencies] == []
    for out in outputs.values():
        assert [d.name for d in out.dependencies] == ["theta", "theta_time"]


def test_estimate_at_a_point_uses_the_measurement_at_that_point(observer_fmu):
    h = 1e-3
    core = LuenbergerCore(initial_estimate=PAPER_X0)
    core.start(h)
    with instance(observer_fmu, "feed", startup_time=0.0) as obs:  # the robust gain only
        got0 = obs.get(*ESTIMATES, "innovation")
        assert got0 == pytest.approx([*core.correct(0.0), -0.1], rel=1e-12, abs=1e-15)
        obs.set(theta=0.01)  # no doStep: the outputs must follow theta at once
        want = core.correct(0.01)
        assert obs.get(*ESTIMATES) == pytest.approx(list(want), rel=1e-12)
        assert obs.get("innovation")[0] == pytest.approx(0.01 - 0.1, rel=1e-12)
        before = obs.get(*ESTIMATES)
        obs.set(tau=100.0)  # the torque acts only through the next prediction
        assert obs.get(*ESTIMATES) == before
        obs.slave.doStep(0.0, h)
        core.predict(100.0, h)
        obs.set(theta=0.02)
        assert obs.get(*ESTIMATES) == pytest.approx(list(core.correct(0.02)), rel=1e-12)


def test_luenberger_fmu_matches_core_with_changing_step(observer_fmu):
    rng = np.random.default_rng(4)
    steps = [1e-3] * 20 + [5e-4] * 20 + [2e-3] * 10
    core = LuenbergerCore(initial_estimate=[0.0, 0.0, 0.0, 0.0])
    core.start(1e-3)
    t = 0.0
    with instance(observer_fmu, "steps", theta_hat_start=0.0, q1_hat_start=0.0,
                  theta_dot_hat_start=0.0, q1_dot_hat_start=0.0, startup_time=0.0) as obs:
        for h in steps:
            theta, tau = rng.normal(0.0, 0.1), rng.normal(0.0, 50.0)
            obs.set(theta=theta)
            want = core.correct(theta)
            assert obs.get(*ESTIMATES) == pytest.approx(list(want), rel=1e-10, abs=1e-14)
            obs.set(tau=tau)
            obs.slave.doStep(t, h)
            core.predict(tau, h)
            t += h
    assert set(core._cache) == {1e-3, 5e-4, 2e-3}  # the gain follows the step


@pytest.mark.covers("FlexlinkObserver.prediction_estimator=True")
def test_prediction_estimator_publishes_the_prediction_from_the_corrected_estimate(
        observer_fmu):
    """prediction_estimator: theta_k corrects the estimate when set (only the innovation
    shows it); after doStep the estimates are xbar_(k+1) = Ad (xbar_k + L (theta_k -
    xbar_k[0])) + Bd tau_k, the recursion written out here, with no correction by the
    stale theta. A theta not set again is held: it is the measurement of the next point
    (the innovation after doStep is that theta against the new prediction)."""
    h = 1e-3
    ad, bd, gain = LuenbergerCore().matrices(h)
    rng = np.random.default_rng(7)
    xbar = np.array(PAPER_X0)
    theta = 0.0
    with instance(observer_fmu, "pred", prediction_estimator=True, startup_time=0.0) as obs:
        assert obs.get(*ESTIMATES) == PAPER_X0  # the prior at the start
        for k in range(40):
            if k % 7 != 3:  # sometimes theta is left as it was
                theta = float(rng.normal(0.0, 0.1))
                obs.set(theta=theta)
            assert obs.get(*ESTIMATES) == pytest.approx(list(xbar), rel=1e-10, abs=1e-14)
            assert obs.get("innovation")[0] == pytest.approx(theta - xbar[0], rel=1e-10,
                                                             abs=1e-15)
            tau = float(rng.normal(0.0, 50.0))
            obs.set(tau=tau)
            obs.slave.doStep(k * h, h)
            xbar = ad @ (xbar + gain * (theta - xbar[0])) + bd * tau
            assert obs.get(*ESTIMATES) == pytest.approx(list(xbar), rel=1e-10, abs=1e-14)
        assert np.abs(xbar).max() > 1.0  # the estimates moved far from the prior


def test_prediction_estimator_changes_nothing_for_the_sliding_mode_kind(observer_fmu):
    """The sliding-mode kind's estimates are in prediction form already."""
    runs = []
    for flag in (False, True):
        obs = _sliding(observer_fmu, f"smo{flag}", internal_step=5e-5,
                       prediction_estimator=flag)
        try:
            rows = []
            for k in range(5):
                obs.set(theta=0.002 * k, tau=30.0)
                rows.append(obs.get(*ESTIMATES, "innovation"))
                obs.slave.doStep(k * 1e-3, 1e-3)
            runs.append(rows)
        finally:
            obs.free()
    assert runs[0] == runs[1]


def test_sliding_mode_fmu_matches_core_and_feedthrough(observer_fmu):
    core = SlidingModeCore(initial_estimate=PAPER_X0, internal_step=5e-5)
    obs = _sliding(observer_fmu, internal_step=5e-5)
    try:
        for k in range(10):
            theta = 0.001 * k
            obs.set(theta=theta)
            core.correct(theta)
            assert obs.get(*ESTIMATES) == pytest.approx(list(core.estimate), rel=1e-12)
            assert obs.get("innovation")[0] == pytest.approx(core.innovation, rel=1e-12)
            states = obs.get(*ESTIMATES)
            obs.set(theta=theta + 0.5)  # states integrate theta held from t_(k-1)...
            assert obs.get(*ESTIMATES) == states
            assert obs.get("innovation")[0] == pytest.approx(core.innovation + 0.5)  # ...not this
            obs.set(theta=theta, tau=20.0)
            obs.slave.doStep(k * 1e-3, 1e-3)
            core.predict(theta, 20.0, 1e-3)
    finally:
        obs.free()


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_non_finite_theta_is_an_error_naming_time_and_variable(observer_fmu, value):
    with instance(observer_fmu, "o1") as obs:
        obs.slave.doStep(0.0, 1e-3)
        before = obs.get(*ESTIMATES, "innovation")
        message = f"o1 at t = 0.001 s: input theta = {value!r}: must be finite"
        assert _error_messages(obs, lambda: obs.set(theta=value)) == [message]
        after = obs.get(*ESTIMATES, "innovation")
        assert after == before and all(np.isfinite(after))
        assert _error_messages(obs, lambda: obs.slave.doStep(1e-3, 1e-3)) == [
            message, "o1 at t = 0.001 s: fmi2DoStep is not allowed in state 'error': "
            "the instance failed earlier (restore an FMU state, reset or free it)"]


def test_non_finite_torque_is_an_error(observer_fmu):
    with instance(observer_fmu, "o2") as obs:
        obs.set(tau=float("nan"))
        assert _error_messages(obs, lambda: obs.slave.doStep(0.0, 1e-3)) == [
            "o2 at t = 0 s: input tau = nan: must be finite"]
        assert all(np.isfinite(obs.get(*ESTIMATES)))


def test_diverging_estimate_is_an_error_not_nan(observer_fmu):
    # The published sliding-mode observer, open loop with a constant torque: its
    # q21 estimate drifts past the 1 m bound within a fraction of a second.
    obs = _sliding(observer_fmu, "diverge", internal_step=2e-5)
    try:
        with pytest.raises(FMICallException) as err:
            for k in range(2000):
                obs.set(theta=0.0, tau=200.0)
                obs.slave.doStep(k * 1e-3, 1e-3)
        assert err.value.status == 3
        text = " ".join(t for s, t in obs.messages if s == 3)
        assert "diverged" in text and "_hat" in text and "t = " in text
        assert all(np.isfinite(obs.get(*ESTIMATES, "innovation")))
    finally:
        obs.slave.freeInstance()


@pytest.mark.parametrize(
    ("params", "fragment"),
    [({"flex_pole_re": 10.0}, "negative real part"),
     ({"rigid_pole_1": float("nan")}, "not finite"),
     ({"communication_step": 0.0}, "communication_step = 0.0")],
)
def test_bad_parameters_are_errors(observer_fmu, params, fragment):
    obs = Instance(observer_fmu, "bad_param")
    obs.slave.setupExperiment(startTime=0.0)
    obs.slave.enterInitializationMode()
    obs.set(**params)
    assert fragment in _error_text(obs, obs.slave.exitInitializationMode)
    obs.slave.freeInstance()


def test_bad_kind_is_an_error(observer_fmu):
    obs = Instance(observer_fmu, "bad_kind")
    obs.slave.setupExperiment(startTime=0.0)
    obs.slave.enterInitializationMode()
    obs.slave.setString([obs.vr["kind"]], ["extended-kalman"])
    text = _error_text(obs, obs.slave.exitInitializationMode)
    assert "kind = 'extended-kalman'" in text and "'luenberger', 'kalman' and 'sliding-mode'" \
        in text
    obs.slave.freeInstance()


# --------------------------------------------------------------- Kalman kind
def _kalman(fmu, name="kf", **params):
    return observer_of_kind(fmu, "kalman", name, **params)


@pytest.mark.parametrize("prediction", [False, True])
def test_kalman_fmu_matches_its_core_through_the_start_up_stage(observer_fmu, prediction):
    """The FMU drives its core as documented: start-up corrections (time-varying gain)
    for the samples before startup_time = 0.02 s, the steady-state gain after; the
    estimates published are [theta, q1, theta_dot, q1_dot] of the six-state model
    (prediction form: those of the prior), with the encoder's count as the correction's
    dead zone after the start-up stage."""
    h = 1e-3
    params = {"measurement_resolution": 2 * np.pi / 4096, "measurement_noise_std": 1e-4}
    core = KalmanCore(2, measurement_variance(1e-5, params["measurement_resolution"], 1e-4),
                      initial_estimate=PAPER_X0, resolution=params["measurement_resolution"])
    core.start(h, True)
    rng = np.random.default_rng(11)
    obs = _kalman(observer_fmu, prediction_estimator=prediction, **params)
    try:
        for k in range(40):
            theta, tau = float(rng.normal(0.0, 0.05)), float(rng.normal(0.0, 40.0))
            obs.set(theta=theta)
            estimate = core.correct(theta)
            want = core.published(core.prior if prediction else estimate)
            assert obs.get(*ESTIMATES) == pytest.approx(want, rel=1e-12, abs=1e-15), k
            assert obs.get("innovation")[0] == pytest.approx(core.innovation, rel=1e-12)
            obs.set(tau=tau)
            obs.slave.doStep(k * h, h)
            core.predict(tau, h, (k + 1) * h < 0.02 - 1e-9)
    finally:
        obs.free()


@pytest.mark.parametrize(("params", "fragment"), [
    ({"measurement_noise_floor": 0.0}, "measurement_noise_floor = 0.0: must be > 0"),
    ({"process_noise_modal": 0.0}, "process_noise_modal = 0.0: must be > 0"),
    ({"communication_step": 2e-3, "model_modes": 2},
     "communication_step = 0.002: must be < 0.001886 s for the kalman kind with model_modes = 2"),
    ({"communication_step": 7.9e-3, "model_modes": 0}, "communication_step = 0.0079"),
    ({"startup_std_q": -1.0}, "startup_std_q = -1.0"),
])
def test_bad_kalman_parameters_are_errors_naming_them(observer_fmu, params, fragment):
    obs = Instance(observer_fmu, "bad_kalman")
    obs.slave.setupExperiment(startTime=0.0)
    obs.slave.enterInitializationMode()
    obs.slave.setString([obs.vr["kind"]], ["kalman"])
    obs.set(**params)
    assert fragment in _error_text(obs, obs.slave.exitInitializationMode)
    obs.slave.freeInstance()


def test_one_mode_kalman_may_use_a_longer_step(observer_fmu):
    obs = _kalman(observer_fmu, model_modes=1, communication_step=5e-3)
    obs.slave.doStep(0.0, 5e-3)
    assert all(np.isfinite(obs.get(*ESTIMATES)))
    obs.free()


@pytest.mark.covers("FlexlinkObserver.model_modes=0")
@pytest.mark.parametrize(("step", "modes"), [(1e-3, 2), (1.8e-3, 2), (2e-3, 1), (5e-3, 1)])
def test_by_default_the_kalman_model_has_the_modes_its_step_resolves(observer_fmu, step,
                                                                    modes):
    """``model_modes = 0`` (the default): two modes below the two-mode model's Nyquist step
    (pi / 1665.9 rad/s = 1.886 ms), one above; the FMU runs as with that many given."""
    from flexlink.fmus.observer.kalman import nyquist_step

    assert nyquist_step(2) == pytest.approx(1.886e-3, rel=1e-3)
    runs = []
    for given in (0, modes):
        obs = _kalman(observer_fmu, model_modes=given, communication_step=step)
        try:
            for k in range(5):
                obs.set(theta=0.01 * k, tau=1.0)
                obs.slave.doStep(k * step, step)
            runs.append(obs.get(*ESTIMATES))
        finally:
            obs.free()
    assert runs[0] == runs[1] and all(np.isfinite(runs[0]))


def test_the_kalman_kind_keeps_the_divergence_guard(observer_fmu):
    obs = _kalman(observer_fmu)
    try:
        text = ""
        for k in range(200):  # an angle the link cannot follow: the estimate runs away
            obs.set(theta=50.0 * k)
            try:
                obs.get(*ESTIMATES)
                obs.slave.doStep(k * 1e-3, 1e-3)
            except FMICallException:
                text = " ".join(t for status, t in obs.messages if status == 3)
                break
        assert "left the divergence bound" in text and "the observer diverged" in text
    finally:
        obs.slave.freeInstance()
