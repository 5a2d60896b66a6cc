"""The lag compensation of the cores, on their own (no FMI): the observer's measurement
timeline and the controllers' prediction of late state inputs."""

from __future__ import annotations

import numpy as np
import pytest
from flexlink.fmus.controllers.sliding import SlidingModeCore, SmcParameters
from flexlink.fmus.observer.kalman import KalmanCore
from flexlink.fmus.observer.luenberger import STARTUP_POLES, LuenbergerCore
from flexlink.fmus.observer.stamped import MeasurementTimeline
from scipy.linalg import expm

from flexlink.nominal import linearise

H = 1e-3
PRIOR = (0.1, 0.004, 0.2, 0.5)


def _signals(points: int = 40):
    """A hub-angle record and torques (any sequence: the estimator is linear)."""
    k = np.arange(points)
    return 0.3 * np.sin(7.0 * k * H) + 1e-4 * np.cos(400.0 * k * H), 50.0 * np.cos(5.0 * k * H)


def _in_startup(k: int) -> bool:
    """Whether the sample after step ``k`` is in the start-up stage (before 0.02 s)."""
    return (k + 1) * H < 0.02 - 1e-9


def _timeline(make):
    """A started core of ``make`` on a measurement timeline."""
    core = make()
    core.start(H, startup=True)
    return core, MeasurementTimeline(core)


def _on_time(core, theta, tau):
    """The current estimator as the FMU runs it without time stamps: correct at t_k with
    theta_k, predict with tau_k. Returns the corrected estimates and the priors."""
    core.start(H, startup=True)
    estimates, priors = [], [core.prior]
    for k in range(len(theta)):
        estimates.append(core.correct(theta[k]))
        priors.append(core.predict(tau[k], H, startup=_in_startup(k)))
    return np.array(estimates), np.array(priors)


def _cores():
    return [lambda: LuenbergerCore(initial_estimate=PRIOR, startup_poles=STARTUP_POLES),
            lambda: KalmanCore(2, 1e-10, initial_estimate=PRIOR)]


@pytest.mark.parametrize("make", _cores(), ids=["luenberger", "kalman"])
def test_on_time_measurements_give_the_current_estimator(make):
    """Lag 0 (flexlink's Gauss-Seidel): the estimate at t_k is the one corrected with theta_k."""
    theta, tau = _signals()
    expected, _ = _on_time(make(), theta, tau)
    _, timeline = _timeline(make)
    for k in range(len(theta)):
        got = timeline.estimate(theta[k], k * H, H)
        np.testing.assert_array_equal(got, expected[k])
        # read again (a master reads after setting another input): no second correction
        np.testing.assert_array_equal(timeline.estimate(theta[k], k * H, H), expected[k])
        timeline.predict(tau[k], H, _in_startup(k), (k + 1) * H)


@pytest.mark.parametrize("make", _cores(), ids=["luenberger", "kalman"])
def test_a_measurement_used_at_the_step_gives_the_prediction_form(make):
    """Jacobi: theta_k arrives for doStep(t_k), the outputs at t_k+1 are read before theta_k+1
    arrives: they are the prediction for t_k+1 from the estimate corrected with theta_k."""
    theta, tau = _signals()
    _, priors = _on_time(make(), theta, tau)
    _, timeline = _timeline(make)
    for k in range(len(theta)):
        timeline.estimate(theta[k], k * H, H)  # doStep(t_k) refreshes with theta_k
        timeline.predict(tau[k], H, _in_startup(k), (k + 1) * H)
        published = timeline.estimate(theta[k], k * H, H)  # read at t_k+1, theta_k still held
        np.testing.assert_array_equal(published, priors[k + 1])


@pytest.mark.parametrize("make", _cores(), ids=["luenberger", "kalman"])
def test_an_early_measurement_waits_for_its_time(make):
    """Step-then-pass: theta_k+1 is set before doStep(t_k); it is used at t_k+1 only, and the
    estimates are the current estimator's (not corrected twice)."""
    theta, tau = _signals()
    expected, _ = _on_time(make(), theta, tau)
    _, timeline = _timeline(make)
    np.testing.assert_array_equal(timeline.estimate(theta[0], 0.0, H), expected[0])
    for k in range(len(theta) - 1):
        early = timeline.estimate(theta[k + 1], (k + 1) * H, H)  # doStep(t_k)'s refresh
        np.testing.assert_array_equal(early, expected[k])
        timeline.predict(tau[k], H, _in_startup(k), (k + 1) * H)
        np.testing.assert_array_equal(timeline.estimate(theta[k + 1], (k + 1) * H, H),
                                      expected[k + 1])


@pytest.mark.parametrize("lag", [1, 2])
@pytest.mark.parametrize("make", _cores(), ids=["luenberger", "kalman"])
def test_a_late_measurement_corrects_its_own_time_and_is_predicted_forward(make, lag):
    """theta_k arriving at t_k+lag: the estimate at t_k+lag is the on-time estimator's
    estimate of t_k (corrected with theta_k) predicted over the torques held since, with
    no correction in between (the model's Ad, Bd: x <- Ad x + Bd tau)."""
    theta, tau = _signals()
    expected, _ = _on_time(make(), theta, tau)
    core, timeline = _timeline(make)
    ad, bd = core.matrices(H)[:2]
    checked = 0
    for k in range(len(theta)):
        if k >= lag:
            got = timeline.estimate(theta[k - lag], (k - lag) * H, H)
            z = expected[k - lag]
            for j in range(k - lag, k):
                z = ad @ z + bd * tau[j]
            np.testing.assert_allclose(got, z, rtol=1e-10, atol=1e-13)
            checked += 1
        timeline.predict(tau[k], H, _in_startup(k), (k + 1) * H)
    assert checked >= 10


def test_the_controller_brings_late_states_to_its_time_on_the_zoh_model():
    """state_after: the exact solution of the linearised design model over the steps with
    each torque held (an independent matrix exponential)."""
    core = SlidingModeCore(SmcParameters())
    x = (0.2, 0.003, 1.5, -0.4)
    assert core.state_after(x, [], H) == x
    a, b = linearise(core.design)
    augmented = np.zeros((5, 5))
    augmented[:4, :4], augmented[:4, 4] = a, b
    step = expm(augmented * H)
    for torques in ([12.0], [12.0, -30.0]):
        z = np.array(x)
        for tau in torques:
            z = step[:4, :4] @ z + step[:4, 4] * tau
        np.testing.assert_allclose(core.state_after(x, torques, H), z, rtol=1e-10, atol=1e-13)


def test_the_lag_torque_is_the_gain_on_the_design_models_prediction_error():
    """lag_torque: g (x - (Ad previous + Bd tau)) with Ad, Bd an independent matrix
    exponential and g the step's design (flexlink.nominal.lag_correction); zero for inputs
    the model explains and before the switch-on."""
    from flexlink.nominal import lag_correction, law_gain

    core = SlidingModeCore(SmcParameters())
    g = lag_correction(H, law_gain()).gain
    assert core.lag_gain(H) == pytest.approx(tuple(g), rel=1e-12)
    assert abs(g[1]) > 1e3  # a real correction at 1 ms
    a, b = linearise(core.design)
    augmented = np.zeros((5, 5))
    augmented[:4, :4], augmented[:4, 4] = a, b
    step = expm(augmented * H)
    previous, tau = (0.2, 0.003, 1.5, -0.4), 12.0
    explained = step[:4, :4] @ np.array(previous) + step[:4, 4] * tau
    assert abs(core.lag_torque(0.5, tuple(explained), previous, tau, H)) < 1e-6
    x = tuple(explained + np.array([1e-4, -2e-5, 3e-3, 0.01]))
    want = float(g @ (np.array(x) - explained))
    assert core.lag_torque(0.5, x, previous, tau, H) == pytest.approx(want, rel=1e-6)
    assert abs(want) > 0.1
    assert core.lag_torque(0.01, x, previous, tau, H) == 0.0  # before t_on = 0.02 s


@pytest.mark.parametrize("design", ["paper", "robust"])
def test_the_lag_correction_applies_where_its_design_uses_it(design):
    """lag_applies follows flexlink.nominal.lag_correction's verdict for the law: the
    paper's law gets a correction at 1 ms, the robust design's law (whose one-step-late
    loop keeps its slow mode) none, so its controller skips the correction's inputs."""
    from flexlink.designs import DESIGNS
    from flexlink.nominal import lag_correction, law_gain

    values = DESIGNS[design].parameters_for("jacobi").get("fsmc", {})
    params = SmcParameters(lam=values.get("lambda", 40.0),
                           coupling_scale=values.get("coupling_scale", 1.0),
                           modal_damping=values.get("modal_damping", 0.0),
                           hub_damping=values.get("hub_damping", 0.0))
    verdict = lag_correction(H, law_gain(params.lam, None, params.coupling_scale,
                                         params.modal_damping, params.hub_damping))
    core = SlidingModeCore(params)
    assert core.lag_applies(H) is verdict.used
    assert core.lag_applies(H) is (design == "paper")
    if not verdict.used:
        assert core.lag_torque(0.5, (0.2, 0.003, 1.5, -0.4), (0.1, 0.0, 0.0, 0.0), 5.0, H) == 0.0
