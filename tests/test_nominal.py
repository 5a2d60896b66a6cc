"""The design model linearised at rest, its zero-order hold and the one-step predictor."""

from __future__ import annotations

import numpy as np
import pytest

from flexlink.nominal import DesignModel, ZohPredictor, lag_correction, law_gain, linearise, zoh


def test_linearisation_matches_analytic_derivative():
    a, b = linearise()
    # Analytic: every term of eq. 10 and eq. 28 carries a factor q, so at 0 only
    # d/dq survives: 770000/6 and -930000/6.
    want = np.zeros((4, 4))
    want[0, 2] = want[1, 3] = 1.0
    want[2, 1] = 770_000.0 / 6.0
    want[3, 1] = -930_000.0 / 6.0
    assert np.array_equal(a, want) or np.abs(a - want).max() < 1e-9
    d = DesignModel()
    assert b[2] == d.b1(0.0) and b[3] == d.b2(0.0)
    # central differences agree too (independent of the complex step)
    h = 1e-7
    x = np.zeros(4)
    x[1] = h
    fd = (d.g_hat_r2(*x) - d.g_hat_r2(*-x)) / (2 * h)
    assert fd == pytest.approx(a[3, 1], rel=1e-6)


def test_zoh_matches_fine_integration():
    a, b = linearise()
    ad, bd = zoh(a, b, 1e-3)
    # integrate x' = a x + b from 0 with many RK4 steps
    n, dt = 2000, 1e-3 / 2000
    xs = np.eye(4)
    xb = np.zeros(4)
    for _ in range(n):
        def f(x, u):
            return a @ x + (b[:, None] * u if x.ndim == 2 else b * u)
        for x, u in ((xs, 0.0), (xb, 1.0)):
            k1 = f(x, u)
            k2 = f(x + dt / 2 * k1, u)
            k3 = f(x + dt / 2 * k2, u)
            k4 = f(x + dt * k3, u)
            x += dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    assert np.abs(ad - xs).max() < 1e-9 * np.abs(ad).max()
    assert np.abs(bd - xb).max() < 1e-9 * np.abs(bd).max()


@pytest.mark.parametrize("h", [1e-3, 5e-4])
def test_predictor_matches_the_linear_model_integrated_finely(h):
    """One prediction == x' = A x + B tau integrated from x with tau held (RK4, 4000
    substeps; independent of the matrix exponential), and it is linear in (x, tau)."""
    a, b = linearise()
    predictor = ZohPredictor()
    x0, tau = np.array([0.3, 2e-3, -0.5, 0.04]), 37.0
    x, dt = x0.copy(), h / 4000
    for _ in range(4000):
        k1 = a @ x + b * tau
        k2 = a @ (x + dt / 2 * k1) + b * tau
        k3 = a @ (x + dt / 2 * k2) + b * tau
        k4 = a @ (x + dt * k3) + b * tau
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    got = np.array(predictor.predict(tuple(x0), tau, h))
    np.testing.assert_allclose(got, x, rtol=1e-10, atol=1e-13)
    # theta enters only through its own integral: the prediction moves with a shifted angle
    shifted = np.array(predictor.predict((x0[0] + 1.0, *x0[1:]), tau, h))
    np.testing.assert_allclose(shifted - got, [1.0, 0.0, 0.0, 0.0], atol=1e-12)
    assert predictor.matrices(h) is predictor.matrices(h)  # computed once per step


# ------------------------------------------------------------------ the lag correction
def _late_loop_independently(h: float, g: np.ndarray, modes: int = 2) -> np.ndarray:
    """The loop with the controller one step late, stepped by hand from unit states (no
    code of :func:`flexlink.nominal.lag_correction`): plant ``p``, the inputs of the two
    samples before and the torques held after them."""
    from flexlink.physics import LinkModel, LinkParameters

    link = LinkModel(LinkParameters(n_modes=modes))
    pa, pb = zoh(*link.linear_system(), h)
    n = link.n_coordinates
    ad, bd = zoh(*linearise(), h)
    k = law_gain()

    def step(state):
        p, u1, u2, t1, t2 = state[:2 * n], state[2 * n:2 * n + 4], state[2 * n + 4:2 * n + 8], \
            state[-2], state[-1]
        tau = k @ (ad @ u1 + bd * t1) + g @ (u1 - ad @ u2 - bd * t2)
        return np.concatenate([pa @ p + pb * tau, p[[0, 1, n, n + 1]], u1, [tau, t1]])

    size = 2 * n + 10
    return np.column_stack([step(e) for e in np.eye(size)])


def _slowest(matrix: np.ndarray, h: float, below: float) -> complex:
    """The least damped mode slower than ``below`` [rad/s] of a loop, ``ln(z) / h``."""
    z = np.array([v for v in np.linalg.eigvals(matrix) if abs(v) > 1e-9], dtype=complex)
    s = np.log(z) / h
    s = s[np.abs(s) < below]
    best = s[np.argmax(s.real)]
    return complex(best.real, abs(best.imag))


@pytest.mark.parametrize("h", [5e-4, 1e-3])
def test_lag_correction_gives_the_late_loop_the_on_time_slow_mode(h):
    """At 0.5 and 1 ms the correction makes the slow mode of the two-mode loop with the
    controller one step late that of the loop on time (checked on a loop stepped by hand),
    and it is stable; without it the mode decays slower (1 ms: 6.19/s against 7.22/s)."""
    from flexlink.physics import LinkModel, LinkParameters

    found = lag_correction(h, law_gain())
    assert found.converged and found.used and found.radius < 1.0
    below = float(LinkModel(LinkParameters(n_modes=2)).free_hub_frequencies()[0])
    corrected = _slowest(_late_loop_independently(h, found.gain), h, below)
    late = _slowest(_late_loop_independently(h, np.zeros(4)), h, below)
    assert corrected == pytest.approx(found.on_time, rel=1e-7)
    assert late == pytest.approx(found.late, rel=1e-9)
    assert -late.real < 0.98 * -found.on_time.real  # what the correction is for
    assert np.abs(np.linalg.eigvals(_late_loop_independently(h, found.gain))).max() < 1.0


def test_lag_correction_leaves_the_one_mode_loop_as_it_was():
    """The correction acts on what the design model leaves out: on the one-mode link (the
    model to its 2-3 % perturbation) the late loop's slow mode is within 0.5 % of the
    on-time loop's with the correction as without it (measured: 0.1 % and 0.45 %)."""
    from flexlink.physics import LinkModel, LinkParameters

    h = 1e-3
    g = lag_correction(h, law_gain()).gain
    pa, pb = zoh(*LinkModel(LinkParameters(n_modes=1)).linear_system(), h)
    on_time = _slowest(pa + np.outer(pb, law_gain()), h, 398.0)
    with_it = _slowest(_late_loop_independently(h, g, modes=1), h, 398.0)
    without = _slowest(_late_loop_independently(h, np.zeros(4), modes=1), h, 398.0)
    assert abs(with_it - on_time) < 5e-3 * abs(on_time)
    assert abs(without - on_time) < 5e-3 * abs(on_time)


def test_lag_correction_is_not_used_where_it_destabilises():
    """At 2 ms the gain that matches the slow mode makes the aliased second mode grow:
    the design returns a zero gain and the uncorrected loop's radius (1.33)."""
    found = lag_correction(2e-3, law_gain())
    assert not found.used and np.array_equal(found.gain, np.zeros(4))
    late = _late_loop_independently(2e-3, np.zeros(4))
    assert found.radius == pytest.approx(np.abs(np.linalg.eigvals(late)).max(), rel=1e-9)
    assert found.radius > 1.0


def test_law_gain_is_the_linearised_equivalent_control():
    """K = -(A_3 + [lambda^2, 0, 2 lambda, 0]) / b1(0): with A_3 = [0, 770000/6, 0, 0]
    (eq. 10 at rest) the q1 entry is -770000/6/b1(0), about -41.3 kN m per unit q1."""
    d = DesignModel()
    k = law_gain(40.0)
    np.testing.assert_allclose(k, -np.array([1600.0, 770_000.0 / 6.0, 80.0, 0.0]) / d.b1(0.0),
                               rtol=1e-12)
    assert law_gain(40.0, reaching=True)[0] == 0.0
    assert law_gain(40.0, hub_damping=5.0)[2] == pytest.approx(-85.0 / d.b1(0.0))
