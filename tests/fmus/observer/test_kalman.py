"""The Kalman kind's core: Riccati solution, noise discretisation, gains, start-up stage."""

from __future__ import annotations

import math

import numpy as np
import pytest
from flexlink.fmus.observer.kalman import (
    KalmanCore,
    measurement_variance,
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
