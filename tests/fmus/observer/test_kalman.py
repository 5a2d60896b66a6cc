"""The Kalman kind's core: Riccati solution, noise discretisation, gains, start-up stage."""

from __future__ import annotations

import math

import numpy as np
import pytest
from flexlink.fmus.observer.kalman import (
    KalmanCore,
    measurement_variance,
    model_modes_for,
    process_noise_covariances,
    riccati_doubling,
    steady_state_gain,
)
from scipy.integrate import quad_vec
from scipy.linalg import expm, solve_discrete_are

from flexlink.nominal import zoh
from flexlink.physics import LinkModel, LinkParameters

H = 1e-3


def _residual(ad, c, qd, r, p) -> float:
    """Relative residual of the filter's Riccati equation at ``p``."""
    pc = p @ c
    rhs = ad @ p @ ad.T - np.outer(ad @ pc, ad @ pc) / (c @ pc + r) + qd
    return float(np.max(np.abs(rhs - p)) / np.max(np.abs(p)))


@pytest.mark.parametrize("modes", [1, 2])
@pytest.mark.parametrize(("r", "w"), [(1e-10, 9e-6), (1.9e-7, 9e-6), (1e-6, 1e-8),
                                      (1e-10, 1e-3)])
def test_the_doubling_solves_the_riccati_equation_as_scipy_does(modes, r, w):
    """Same gain as scipy's Schur-method DARE (to 1e-5: scipy's own residual is 1e-8 to
    1e-11 here), and a residual below 1e-12."""
    core = KalmanCore(modes, r, (w, w))
    ad, _, qd, gain = core.matrices(H)
    p = riccati_doubling(ad.T, np.outer(core.c, core.c) / r, qd)
    assert _residual(ad, core.c, qd, r, p) < 1e-12
    assert np.all(np.linalg.eigvalsh(p) > -1e-12 * np.abs(p).max())  # a covariance
    reference = solve_discrete_are(ad.T, core.c[:, None], qd, np.array([[r]]))
    want = reference @ core.c / (core.c @ reference @ core.c + r)
    np.testing.assert_allclose(gain, want, rtol=0, atol=1e-5 * np.abs(want).max())
    assert np.abs(np.linalg.eigvals(core.error_matrix(H))).max() < 1.0


def test_the_steady_state_gain_is_the_limit_of_the_time_varying_filter():
    """The recursion P <- Ad (P - P c c' P / (c' P c + r)) Ad' + Qd, written out, from a
    diagonal P0: after 10000 samples its gain is the steady-state one (to 1e-6: the
    plain recursion's own rounding drifts by 1e-8 to 1e-7, measured)."""
    core = KalmanCore(2, 1e-8, (1e-3, 1e-3))
    ad, _, qd, gain = core.matrices(H)
    c, r = core.c, core.r
    p = np.diag([0.1, 0.01, 0.01, 1.0, 1.0, 1.0]) ** 2
    for _ in range(10000):
        pc = p @ c
        p = ad @ (p - np.outer(pc, pc) / (c @ pc + r)) @ ad.T + qd
    np.testing.assert_allclose((p @ c) / (c @ p @ c + r), gain, rtol=1e-6)
    assert steady_state_gain(ad, c, qd, r)[0] == pytest.approx(gain, rel=1e-14)


def test_the_process_noise_is_the_integral_of_the_continuous_one():
    """Van Loan's exponential against the quadrature of e^(A s) G G' e^(A' s) over [0, h],
    for noise on the hub acceleration and on each modal one."""
    a, _ = LinkModel(LinkParameters(n_modes=2)).linear_system()
    q_hub, q_modal = process_noise_covariances(a, H)
    for columns, got in (([3], q_hub), ([4, 5], q_modal)):
        g = np.zeros((6, len(columns)))
        for j, col in enumerate(columns):
            g[col, j] = 1.0

        def integrand(s, g=g):
            e = expm(a * s)
            return e @ g @ g.T @ e.T

        want, _ = quad_vec(integrand, 0.0, H, epsrel=1e-12)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-9 * np.abs(want).max())
        np.testing.assert_array_equal(got, got.T)
    # the velocity entry grows as W h, the position one as W h^3 / 3
    assert q_hub[3, 3] == pytest.approx(H, rel=1e-3)
    assert q_hub[0, 0] == pytest.approx(H**3 / 3, rel=1e-3)


def test_the_measurement_variance_counts_an_encoders_rounding_as_q2_over_12():
    q = 2 * math.pi / 4096
    assert measurement_variance(0.0, q, 0.0) == pytest.approx(q * q / 12, rel=1e-15)
    assert measurement_variance(1e-5, q, 1e-3) == pytest.approx(1e-10 + q * q / 12 + 1e-6,
                                                                rel=1e-15)


@pytest.mark.parametrize("startup", [False, True])
def test_behind_an_encoder_a_prediction_within_the_count_read_is_not_corrected(startup):
    """The dead zone q/2 after the start-up stage: an innovation r within it corrects
    nothing, one beyond it corrects by M (r - sign(r) q/2), the plain filter's gain on
    the excess (M from the same core without a resolution); in the start-up stage the
    plain correction; the published innovation is the raw one."""
    q = 2 * math.pi / 4096
    plain, coarse = KalmanCore(2, 1e-6), KalmanCore(2, 1e-6, resolution=q)
    for core in (plain, coarse):
        core.start(H, startup=startup)
    prior = plain.prior.copy()
    gain = plain.correct(prior[0] + 1.0) - prior  # M times a unit innovation
    for r in (0.3 * q, -0.49 * q, 0.8 * q, -2.5 * q):
        plain.correct(prior[0] + r)
        got = coarse.correct(prior[0] + r)
        assert coarse.innovation == pytest.approx(r, rel=1e-12)
        if startup:
            np.testing.assert_allclose(got, plain.estimate, rtol=1e-12, atol=1e-15)
            continue
        excess = 0.0 if abs(r) <= q / 2 else r - math.copysign(q / 2, r)
        np.testing.assert_allclose(got, prior + gain * excess, rtol=1e-9, atol=1e-15)
    with pytest.raises(ValueError, match="measurement_resolution = -1.0: must be >= 0"):
        KalmanCore(2, resolution=-1.0)


def test_the_model_is_the_link_linearised_and_sampled_with_the_one_zero_order_hold():
    core = KalmanCore(2)
    a, b = LinkModel(LinkParameters(n_modes=2)).linear_system()
    np.testing.assert_array_equal(core.a, a)
    ad, bd = zoh(a, b, H)
    np.testing.assert_array_equal(core.matrices(H)[0], ad)
    np.testing.assert_array_equal(core.matrices(H)[1], bd)
    assert core.index == (0, 1, 3, 4)
    assert KalmanCore(1).index == (0, 1, 2, 3)


def test_the_start_up_stage_finds_a_resting_plant_within_a_few_samples():
    """Ideal measurements of the link at rest (theta = 0, tau = 0) from the paper's initial
    estimate: after the 20 samples of the default stage the time-varying filter's estimate
    is the resting state to 1e-6 (measured 1e-7; 3e-8 after 12 samples, then rounding);
    the steady-state gain alone is still 1e-3 or more off."""
    results = {}
    for startup in (True, False):
        core = KalmanCore(2, 1e-12)
        core.start(H, startup)
        for _ in range(20):
            core.correct(0.0)
            core.predict(0.0, H, startup)
        results[startup] = np.abs(core.correct(0.0)).max()
    assert results[True] < 1e-6
    assert results[False] > 1e-3


def test_a_second_correction_in_the_same_sample_repeats_the_first():
    core = KalmanCore(2, 1e-9)
    core.start(H, True)
    first = core.correct(0.01).copy()
    core.correct(0.5)  # a master that sets theta twice in one sample
    np.testing.assert_array_equal(core.correct(0.01), first)
    core.predict(3.0, H, True)
    again = KalmanCore(2, 1e-9)
    again.start(H, True)
    again.correct(0.01)
    again.predict(3.0, H, True)
    np.testing.assert_array_equal(core.correct(0.02), again.correct(0.02))


@pytest.mark.parametrize(("kwargs", "fragment"), [
    ({"model_modes": 3}, "model_modes = 3"),
    ({"measurement_var": 0.0}, "measurement variance = 0.0"),
    ({"process_noise": (1e-6, 0.0)}, "process_noise_modal = 0.0"),
    ({"process_noise": (-1.0, 1e-6)}, "process_noise_hub = -1.0"),
    ({"startup_std": (0.1, 0.0, 1.0, 1.0)}, "start-up standard deviations"),
    ({"initial_estimate": (0.1, math.nan, 0.0, 0.0)}, "initial estimate"),
])
def test_bad_settings_are_refused_naming_them(kwargs, fragment):
    with pytest.raises(ValueError, match=fragment.replace("(", r"\(")):
        KalmanCore(**kwargs)


# ------------------------------------------------ the filter against the textbook recursion
def test_the_filter_is_the_textbook_recursion_on_the_independent_test_bed_model():
    """From a prediction before the first measurement, through ten start-up samples
    (time-varying gain from P0) and ten steady-state ones, with a torque held: the
    estimates of the recursion x = x- + m (theta - x-[0]), m = P c / (c P c + r),
    x- <- Ad x + Bd tau, P <- Ad (P - m c P) Ad' + Qd on the model rebuilt from the link's
    constants (scipy's ZOH, Qd by quadrature, the steady gain by scipy's DARE)."""
    from ...independent.observer import kalman_design

    r, hub, modal = 1e-8, 2e-5, 5e-6
    stds, x0 = (0.05, 0.003, 0.7, 0.4), np.array([0.1, 0.004, 0.2, 0.5])
    core = KalmanCore(2, r, (hub, modal), startup_std=stds, initial_estimate=x0)
    ad, bd, qd, steady = kalman_design(2, r, hub, modal, H)
    c = np.eye(6)[0]
    x = np.zeros(6)
    x[[0, 1, 3, 4]] = x0
    p = np.diag(np.square([stds[0], stds[1], stds[1], stds[2], stds[3], stds[3]]))
    thetas = 0.02 * np.sin(np.arange(21) * 0.3) + 0.001
    taus = 5.0 * np.cos(np.arange(21) * 0.2)

    def predicted(x, p, tau, startup):
        return ad @ x + bd * tau, (ad @ p @ ad.T + qd) if startup else p

    prior = core.predict(taus[0], H, startup=True)
    x, p = predicted(x, p, taus[0], True)
    np.testing.assert_allclose(prior, x, rtol=1e-12, atol=1e-15)
    for k in range(1, 21):
        startup = k <= 10
        m = p @ c / (c @ p @ c + r) if startup else steady
        want = x + m * (thetas[k] - x[0])
        got = core.correct(thetas[k])
        np.testing.assert_allclose(got, want, rtol=1e-7, atol=1e-9 * np.abs(want).max())
        assert core.published(got) == [got[0], got[1], got[3], got[4]]
        p = p - np.outer(m, c @ p)
        core.predict(taus[k], H, startup=k < 10)
        x, p = predicted(want, p, taus[k], k < 10)


def test_a_correction_before_any_prediction_or_start_is_refused():
    with pytest.raises(RuntimeError) as err:
        KalmanCore(1).correct(0.0)
    assert str(err.value) == "call start(h) before the first correction"


def test_no_process_noise_on_the_hub_is_allowed_and_every_problem_is_named_at_once():
    core = KalmanCore(2, 1e-8, (0.0, 1e-6))
    assert np.abs(np.linalg.eigvals(core.error_matrix(H))).max() < 1.0
    with pytest.raises(ValueError) as err:
        KalmanCore(3, -1.0)
    assert str(err.value) == ("model_modes = 3: allowed are 1 and 2; "
                              "measurement variance = -1.0: must be > 0")


def test_a_riccati_equation_without_a_stabilising_solution_is_an_error():
    """An unstable state nothing measures: the solution grows without bound."""
    with pytest.raises(ValueError) as err, np.errstate(over="ignore", invalid="ignore"):
        riccati_doubling(np.array([[2.0]]), np.array([[0.0]]), np.array([[1.0]]))
    assert str(err.value) == (
        "the Kalman filter's Riccati equation has no stabilising solution (is there "
        "process noise on every mode, and a measurement variance > 0?)")


def test_the_cores_defaults_are_the_fmus_declared_ones():
    """A core made with no arguments is the one the FMU builds from its defaults."""
    from flexlink.fmus.observer.slave import VARIABLES

    start = {v.name: v.start for v in VARIABLES}
    core = KalmanCore()
    assert core.index == (0, 1, 3, 4)  # model_modes = 2
    assert model_modes_for(start["communication_step"], start["model_modes"]) == 2
    assert math.isclose(core.r, measurement_variance(start["measurement_noise_floor"], 0, 0),
                        rel_tol=1e-15)
    assert core.noise == (start["process_noise_hub"], start["process_noise_modal"])
    q, rate = start["startup_std_q"], start["startup_std_q_dot"]
    p0 = np.square([start["startup_std_theta"], q, q, start["startup_std_theta_dot"],
                    rate, rate])
    core.predict(0.0, H, startup=True)  # P = Ad P0 Ad' + Qd
    ad, _, qd, _ = core.matrices(H)
    np.testing.assert_allclose(core._p_prior, ad @ np.diag(p0) @ ad.T + qd, rtol=1e-12)


def test_without_the_start_up_flag_the_corrections_use_the_steady_state_gain():
    core, steady = KalmanCore(2, 1e-8), KalmanCore(2, 1e-8)
    core.start(H)
    steady.start(H, False)
    np.testing.assert_array_equal(core.correct(0.01), steady.correct(0.01))
    core.predict(2.0, H)
    steady.predict(2.0, H, False)
    np.testing.assert_array_equal(core.correct(0.02), steady.correct(0.02))
    gain = core.matrices(H)[3]
    np.testing.assert_allclose(core.estimate - core.prior, gain * core.innovation,
                               rtol=1e-12)
