"""The observer FMU through fmpy against computations that do not use flexlink.

Luenberger kind: the gain the FMU applies is read back from its outputs (two values of
``theta`` at the same instant: ``L = d xhat / d theta``) and checked by the eigenvalues
of the error dynamics ``(I - L C) Ad`` at ``z = exp(s h)``, with ``Ad`` from
``scipy.signal.cont2discrete`` on the hand-linearised nominal model, at the first step and
after each change of the step size; the prediction by ``Ad xhat + Bd tau``. The robust
gain with ``startup_time = 0``; the start-up stage's gain before ``startup_time``.

Kalman kind: the gain read back the same way against the steady-state Kalman gain of the
independent test-bed model (``tests/independent/observer.py``: the link's constants,
``cont2discrete``, quadrature, ``scipy.linalg.solve_discrete_are``), and in the start-up
stage against the time-varying Kalman recursion from ``P0``.

Sliding-mode kind: every parameter changed alone against the separate transcription of
eq. 29-30, 37-39 in ``tests/independent/observer.py``.
"""

from __future__ import annotations

import numpy as np
import pytest

from ...independent import observer as ind
from ..helpers import Instance, instance, observer_of_kind

ESTIMATES = ("theta_hat", "q1_hat", "theta_dot_hat", "q1_dot_hat")
DEFAULT_POLES = ind.DEFAULT_POLES
STARTUP_POLES = ind.STARTUP_POLES
#: The robust gain alone (the start-up stage is tested on its own below).
ROBUST = {"startup_time": 0.0}
PRIOR = np.array([0.1, 0.004, 0.2, 0.5])


def applied_gain(obs, theta_a: float = 0.0, theta_b: float = 0.01) -> tuple[np.ndarray, ...]:
    """``(L, prior)`` the FMU uses at the current instant, from two measurements."""
    obs.set(theta=theta_a)
    xa = np.array(obs.get(*ESTIMATES))
    innovation_a = obs.get("innovation")[0]
    obs.set(theta=theta_b)
    xb = np.array(obs.get(*ESTIMATES))
    gain = (xb - xa) / (theta_b - theta_a)
    prior = xa - gain * innovation_a
    return gain, prior


def error_poles(gain: np.ndarray, h: float) -> np.ndarray:
    ad, _ = ind.discrete(h)
    c = np.array([[1.0, 0.0, 0.0, 0.0]])
    return np.linalg.eigvals((np.eye(4) - gain[:, None] @ c) @ ad)


def assert_poles(gain, h, poles, rtol=1e-7):
    z = np.sort_complex(error_poles(gain, h))
    want = np.sort_complex(np.exp(np.asarray(poles, dtype=complex) * h))
    np.testing.assert_allclose(z, want, rtol=rtol, atol=0)


@pytest.mark.covers("FlexlinkObserver.theta_hat", "FlexlinkObserver.q1_hat",
                    "FlexlinkObserver.theta_dot_hat", "FlexlinkObserver.q1_dot_hat",
                    "FlexlinkObserver.innovation")
def test_gain_follows_the_step_size(observer_fmu):
    with instance(observer_fmu, "gain", **ROBUST) as obs:
        gain, prior = applied_gain(obs)
        np.testing.assert_allclose(prior, PRIOR, rtol=1e-9)
        assert_poles(gain, 1e-3, DEFAULT_POLES)
        estimate = np.array(obs.get(*ESTIMATES))
        assert obs.get("innovation")[0] == pytest.approx(0.01 - PRIOR[0], rel=1e-12)
        t, tau = 0.0, 40.0
        for h in (5e-4, 2e-3, 1e-3):
            obs.set(tau=tau)
            obs.slave.doStep(t, h)
            t += h
            gain_h, prior_h = applied_gain(obs, 0.02, 0.03)
            assert_poles(gain_h, h, DEFAULT_POLES)
            ad, bd = ind.discrete(h)
            np.testing.assert_allclose(prior_h, ad @ estimate + bd * tau, rtol=1e-8, atol=1e-12)
            estimate = np.array(obs.get(*ESTIMATES))
            tau = -tau
    # the gains differ by step (the check above would see a gain left at the first one's)
    with instance(observer_fmu, "gain2", **ROBUST) as obs:
        first = applied_gain(obs)[0]
        obs.slave.doStep(0.0, 5e-4)
        second = applied_gain(obs)[0]
    assert np.abs(first - second).max() > 0.1 * np.abs(first).max()


POLE_CASES = [("flex_pole_re", -150.0), ("flex_pole_im", 250.0), ("rigid_pole_1", -220.0),
              ("rigid_pole_2", -330.0)]


def _poles(changes: dict, prefix: str = "", default=DEFAULT_POLES) -> tuple:
    re = changes.get(f"{prefix}flex_pole_re", default[0].real)
    im = changes.get(f"{prefix}flex_pole_im", default[0].imag)
    return (complex(re, im), complex(re, -im),
            changes.get(f"{prefix}rigid_pole_1", default[2].real),
            changes.get(f"{prefix}rigid_pole_2", default[3].real))


@pytest.mark.parametrize(("name", "value"), [
    pytest.param(n, v, marks=pytest.mark.covers(f"FlexlinkObserver.{n}={v!r}"), id=n)
    for n, v in POLE_CASES])
def test_each_pole_parameter_places_the_error_dynamics(observer_fmu, name, value):
    with instance(observer_fmu, "poles", **ROBUST, **{name: value}) as obs:
        gain = applied_gain(obs)[0]
        assert_poles(gain, 1e-3, _poles({name: value}))
        obs.slave.doStep(0.0, 2e-3)
        assert_poles(applied_gain(obs)[0], 2e-3, _poles({name: value}))
    # independent gain by place_poles
    np.testing.assert_allclose(gain, ind.current_estimator_gain(_poles({name: value}), 1e-3),
                               rtol=1e-7)


@pytest.mark.covers("FlexlinkObserver.flex_pole_im=0.0")
def test_a_zero_imaginary_part_is_a_double_real_pole(observer_fmu):
    with instance(observer_fmu, "double", flex_pole_im=0.0, **ROBUST) as obs:
        gain = applied_gain(obs)[0]
    # a double pole is defective: its eigenvalues split by sqrt(rounding); compare the
    # characteristic polynomial instead
    ad, _ = ind.discrete(1e-3)
    error = (np.eye(4) - gain[:, None] @ np.array([[1.0, 0, 0, 0]])) @ ad
    re = DEFAULT_POLES[0].real
    want = np.poly(np.exp(np.array([re, re, -250.0, -300.0]) * 1e-3))
    np.testing.assert_allclose(np.poly(error), want, rtol=0, atol=1e-9)


@pytest.mark.covers("FlexlinkObserver.communication_step=0.0005")
def test_communication_step_sets_the_gain_of_the_first_correction(observer_fmu):
    with instance(observer_fmu, "first", communication_step=5e-4, **ROBUST) as obs:
        gain = applied_gain(obs)[0]
    assert_poles(gain, 5e-4, DEFAULT_POLES)
    with pytest.raises(AssertionError):
        assert_poles(gain, 1e-3, DEFAULT_POLES)


START_CASES = [("theta_hat_start", -0.2), ("q1_hat_start", 0.001), ("theta_dot_hat_start", 1.5),
               ("q1_dot_hat_start", -0.3)]


@pytest.mark.parametrize(("name", "value"), [
    pytest.param(n, v, marks=pytest.mark.covers(f"FlexlinkObserver.{n}={v!r}"), id=n)
    for n, v in START_CASES])
def test_each_start_value_is_the_prior(observer_fmu, name, value):
    prior = PRIOR.copy()
    prior[[f"{e}_start" for e in ESTIMATES].index(name)] = value
    with instance(observer_fmu, "start", **ROBUST, **{name: value}) as obs:
        obs.set(theta=prior[0])  # no innovation: the estimate is the prior itself
        assert obs.get(*ESTIMATES) == pytest.approx(list(prior), rel=1e-15, abs=1e-15)
        obs.set(theta=0.0)
        got = np.array(obs.get(*ESTIMATES))
    gain = ind.current_estimator_gain(DEFAULT_POLES, 1e-3)
    np.testing.assert_allclose(got, prior + gain * (0.0 - prior[0]), rtol=1e-7)


# -------------------------------------------------------------- start-up stage
STARTUP_CASES = [("startup_flex_pole_re", -500.0), ("startup_flex_pole_im", 450.0),
                 ("startup_rigid_pole_1", -650.0), ("startup_rigid_pole_2", -900.0)]


@pytest.mark.parametrize(("name", "value"), [
    pytest.param(n, v, marks=pytest.mark.covers(f"FlexlinkObserver.{n}={v!r}",
                                                 "FlexlinkObserver.startup_time=0.005"),
                 id=n) for n, v in STARTUP_CASES])
def test_the_start_up_stage_places_its_own_poles_until_startup_time(observer_fmu, name,
                                                                   value):
    """Corrections at t < startup_time (here 5 ms) place the start-up poles; at and
    after it, the robust poles; the gain of each by place_poles as well."""
    startup = _poles({name: value}, "startup_", STARTUP_POLES)
    h = 1e-3
    with instance(observer_fmu, "startup", startup_time=0.005, **{name: value}) as obs:
        gains = []
        for k in range(8):
            gains.append(applied_gain(obs)[0])
            obs.set(tau=30.0)
            obs.slave.doStep(k * h, h)
    for k, gain in enumerate(gains):
        assert_poles(gain, h, startup if k < 5 else DEFAULT_POLES)
    np.testing.assert_allclose(gains[0], ind.current_estimator_gain(startup, h), rtol=1e-7)
    np.testing.assert_allclose(gains[6], ind.current_estimator_gain(DEFAULT_POLES, h),
                               rtol=1e-7)


def test_the_default_start_up_stage_lasts_until_the_controllers_switch_on(observer_fmu):
    """startup_time defaults to the controllers' t_on (0.02 s): the start-up poles at the
    samples 0 ... 0.019 s, the robust ones from 0.02 s."""
    h = 1e-3
    with instance(observer_fmu, "default") as obs:
        for k in range(22):
            gain = applied_gain(obs)[0]
            if k in (0, 19, 20, 21):
                assert_poles(gain, h, STARTUP_POLES if k < 20 else DEFAULT_POLES)
            obs.slave.doStep(k * h, h)


# ------------------------------------------------------------------ Kalman kind
def _kalman(fmu, name: str = "kf", **params):
    return observer_of_kind(fmu, "kalman", name, **params)


KALMAN = {"measurement_resolution": 2 * np.pi / 2**14, "measurement_noise_std": 3e-4,
          "measurement_noise_floor": 2e-5, "process_noise_hub": 4e-6,
          "process_noise_modal": 2.5e-5}
KALMAN_STARTUP = {"startup_std_theta": 0.05, "startup_std_q": 0.02,
                  "startup_std_theta_dot": 0.5, "startup_std_q_dot": 2.0}


def _variance(p: dict) -> float:
    return (p["measurement_noise_floor"] ** 2 + p["measurement_resolution"] ** 2 / 12
            + p["measurement_noise_std"] ** 2)


@pytest.mark.covers(*(f"FlexlinkObserver.{k}={v!r}" for k, v in KALMAN.items()),
                    "FlexlinkObserver.kind='kalman'")
@pytest.mark.parametrize("modes", [2, 1])
def test_the_kalman_gain_is_the_test_bed_models(observer_fmu, modes):
    """After the start-up stage the applied gain is the steady-state Kalman gain of the
    independent test-bed model with R = floor^2 + q^2/12 + std^2 and the two process
    noises (the four published components; to 1e-5: scipy's solver's accuracy)."""
    h = 1e-3
    _, _, _, want = ind.kalman_design(modes, _variance(KALMAN), KALMAN["process_noise_hub"],
                                      KALMAN["process_noise_modal"], h)
    index = [0, 1, modes + 1, modes + 2]
    obs = _kalman(observer_fmu, "kf", startup_time=0.0, model_modes=modes, **KALMAN)
    try:
        gain = applied_gain(obs)[0]
    finally:
        obs.free()
    np.testing.assert_allclose(gain, want[index], rtol=1e-5,
                               atol=1e-6 * np.abs(want[index]).max())


@pytest.mark.covers(*(f"FlexlinkObserver.{k}={v!r}" for k, v in KALMAN_STARTUP.items()),
                    "FlexlinkObserver.model_modes=1")
def test_the_kalman_start_up_stage_is_the_time_varying_filter_from_p0(observer_fmu):
    """Before startup_time the gain of sample k is that of the time-varying recursion from
    P0 = diag(std)^2 (the first: only theta, sigma_theta^2 / (sigma_theta^2 + R)); one-mode
    model, so every published component is a state."""
    h = 1e-3
    ad, _, qd, steady = ind.kalman_design(1, _variance(KALMAN), KALMAN["process_noise_hub"],
                                          KALMAN["process_noise_modal"], h)
    stds = [KALMAN_STARTUP[k] for k in ("startup_std_theta", "startup_std_q",
                                         "startup_std_theta_dot", "startup_std_q_dot")]
    want = ind.time_varying_gains(ad, qd, _variance(KALMAN), np.diag(np.square(stds)), 6)
    obs = _kalman(observer_fmu, "kf0", startup_time=0.005, model_modes=1, **KALMAN,
                  **KALMAN_STARTUP)
    try:
        got = []
        for k in range(7):
            got.append(applied_gain(obs)[0])
            obs.set(tau=20.0)
            obs.slave.doStep(k * h, h)
    finally:
        obs.free()
    r = _variance(KALMAN)
    np.testing.assert_allclose(got[0], [stds[0] ** 2 / (stds[0] ** 2 + r), 0, 0, 0],
                               rtol=1e-12, atol=1e-15)
    for k in range(5):
        np.testing.assert_allclose(got[k], want[k], rtol=1e-7,
                                   atol=1e-9 * np.abs(want[k]).max())
    np.testing.assert_allclose(got[6], steady, rtol=1e-5, atol=1e-6 * np.abs(steady).max())


# ------------------------------------------------------------------ sliding mode
BASE = {"internal_step": 5e-5}
SMO_CASES = [
    ("eq39_terms", False), ("eq39_gain_2", 4.0), ("eq39_gain_3", 25.0), ("eq39_gain_4", 3.0),
    ("eta_ob", 2.0), ("e3_bound", 0.8), ("e4_guess", 2.0), ("df3_bound", 300.0),
    ("df4_bound", 30.0), ("internal_step", 2e-5),
]


def _smo_fmu(fmu, params: dict, steps: int) -> np.ndarray:
    inst = Instance(fmu, "smo")
    rows = []
    try:
        inst.slave.setupExperiment(startTime=0.0)
        inst.slave.enterInitializationMode()
        inst.slave.setString([inst.vr["kind"]], ["sliding-mode"])
        strings = {k: v for k, v in params.items() if isinstance(v, str)}
        for k, v in strings.items():
            inst.slave.setString([inst.vr[k]], [v])
        inst.set(**{k: v for k, v in params.items() if not isinstance(v, str)})
        inst.slave.exitInitializationMode()
        for k in range(steps):
            inst.set(theta=0.01 * k, tau=20.0)
            rows.append(inst.get(*ESTIMATES, "innovation"))
            inst.slave.doStep(k * 1e-3, 1e-3)
    finally:
        inst.slave.freeInstance()
    return np.array(rows)


def _smo_paper(params: dict, steps: int) -> np.ndarray:
    g = {k: params.get(k, d) for k, d in (("eq39_gain_2", 10.0), ("eq39_gain_3", 10.0),
                                          ("eq39_gain_4", 10.0))}
    eq39 = (g["eq39_gain_2"], g["eq39_gain_3"], g["eq39_gain_4"]) \
        if params.get("eq39_terms", True) else (0.0, 0.0, 0.0)
    if params.get("kbar") == "placed":
        kbar = ind.continuous_gain([params.get(f"smo_pole_{i}", -9.0 - i) for i in (1, 2, 3, 4)])
    else:
        kbar = ind.PUBLISHED_KBAR
    obs = ind.SlidingModeObserver(
        kbar=kbar, eq39=eq39, **{k: params[k] for k in ("eta_ob", "e3_bound", "e4_guess",
                                                           "df3_bound", "df4_bound",
                                                           "internal_step") if k in params})
    rows = []
    for k in range(steps):
        obs.correct(0.01 * k)
        rows.append([*obs.estimate, obs.innovation])
        obs.predict(0.01 * k, 20.0, 1e-3)
    return np.array(rows)


@pytest.fixture(scope="module")
def smo_default(observer_fmu):
    return _smo_fmu(observer_fmu, dict(BASE), 8)


@pytest.mark.parametrize(("name", "value"), [
    pytest.param(n, v, marks=pytest.mark.covers(f"FlexlinkObserver.{n}={v!r}",
                                                "FlexlinkObserver.kind=sliding-mode"), id=n)
    for n, v in SMO_CASES])
def test_each_sliding_mode_parameter_follows_the_paper(observer_fmu, smo_default, name, value):
    params = {**BASE, name: value}
    got = _smo_fmu(observer_fmu, params, 8)
    want = _smo_paper(params, 8)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
    assert np.abs(got - smo_default).max() > 1e-6 * np.abs(smo_default).max()


SMO_POLES = [("smo_pole_1", -20.0), ("smo_pole_2", -21.0), ("smo_pole_3", -5.0),
             ("smo_pole_4", -30.0)]


@pytest.mark.parametrize(("name", "value"), [
    pytest.param(n, v, marks=pytest.mark.covers(f"FlexlinkObserver.{n}={v!r}",
                                                "FlexlinkObserver.kbar=placed"), id=n)
    for n, v in SMO_POLES])
def test_placed_sliding_mode_gain_follows_place_poles(observer_fmu, name, value):
    """kbar = "placed" places A - kbar C at the smo poles on the correct linearisation;
    place_poles (another algorithm than the FMU's Ackermann) agrees to about 1e-6 on
    these ill-conditioned gains, so the comparison is over the first steps only."""
    params = {**BASE, "kbar": "placed", name: value}
    got = _smo_fmu(observer_fmu, params, 3)
    want = _smo_paper(params, 3)
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-9)
    default_placed = _smo_fmu(observer_fmu, {**BASE, "kbar": "placed"}, 3)
    assert np.abs(got - default_placed).max() > 1e-3 * np.abs(default_placed).max()
