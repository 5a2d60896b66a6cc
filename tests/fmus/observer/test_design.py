"""Observer design: linearisation, ZOH, pole placement (both kinds), published kbar."""

from __future__ import annotations

import numpy as np
import pytest
from flexlink.fmus.observer.design import (
    C_THETA,
    PAPER_POLES,
    PUBLISHED_KBAR,
    linearise,
    place_observer,
    zoh,
)
from flexlink.fmus.observer.luenberger import DEFAULT_POLES, LuenbergerCore
from flexlink.fmus.observer.sliding import SlidingModeCore

from flexlink.nominal import DesignModel


def _match(got, want) -> float:
    """Largest relative distance between two pole sets (greedy nearest match)."""
    got, want = list(np.asarray(got, complex)), list(np.asarray(want, complex))
    worst = 0.0
    for w in want:
        i = int(np.argmin([abs(g - w) for g in got]))
        worst = max(worst, abs(got.pop(i) - w) / abs(w))
    return worst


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


def test_published_kbar_is_the_sign_slipped_placement():
    a, _ = linearise()
    slipped = a.copy()
    slipped[3, 1] = -slipped[3, 1]
    k = place_observer(slipped, PAPER_POLES)
    assert k == pytest.approx(PUBLISHED_KBAR, rel=2e-5)  # the paper's digits, rounded
    # ... and on the correct linearisation the published gain is unstable
    poles = np.linalg.eigvals(a - np.outer(PUBLISHED_KBAR, C_THETA))
    assert poles.real.max() > 160.0
    assert _match(poles, [168.37 + 444.14j, 168.37 - 444.14j,
                          -191.37 + 421.24j, -191.37 - 421.24j]) < 1e-4


def test_sliding_mode_placed_kbar_places_correct_linearisation():
    core = SlidingModeCore(kbar="placed")
    assert core.kbar == pytest.approx([46.0, -55.5115, -154209.0, 186252.6], rel=1e-5)
    a, _ = linearise()
    poles = np.linalg.eigvals(a - np.outer(core.kbar, C_THETA))
    assert _match(poles, PAPER_POLES) < 1e-6
    assert np.array_equal(SlidingModeCore().kbar, PUBLISHED_KBAR)


@pytest.mark.parametrize("h", [1e-3, 5e-4, 2e-3])
@pytest.mark.parametrize("poles", [DEFAULT_POLES, (-100.0, -120.0, -140.0, -160.0)])
def test_current_estimator_places_error_dynamics(h, poles):
    core = LuenbergerCore(poles)
    z = np.linalg.eigvals(core.error_matrix(h))
    assert _match(z, np.exp(np.asarray(poles, complex) * h)) < 1e-6
    assert _match(np.log(z.astype(complex)) / h, poles) < 1e-6


def test_bad_poles_are_rejected():
    with pytest.raises(ValueError, match="conjugation"):
        LuenbergerCore((-1 + 1j, -2, -3, -4))
    with pytest.raises(ValueError, match="negative real part"):
        LuenbergerCore((-1.0, 2.0, -3.0, -4.0))
    with pytest.raises(ValueError, match="kbar"):
        SlidingModeCore(kbar="guess")
