"""Observer design: pole placement (both kinds), published kbar.

The linearisation and the ZOH it places on are :mod:`flexlink.nominal`'s (tests/test_nominal.py).
"""

from __future__ import annotations

import numpy as np
import pytest
from flexlink.fmus.observer.design import (
    C_THETA,
    PAPER_POLES,
    PUBLISHED_KBAR,
    place_observer,
)
from flexlink.fmus.observer.luenberger import DEFAULT_POLES, STARTUP_POLES, LuenbergerCore
from flexlink.fmus.observer.sliding import SlidingModeCore

from flexlink.nominal import linearise


def _match(got, want) -> float:
    """Largest relative distance between two pole sets (greedy nearest match)."""
    got, want = list(np.asarray(got, complex)), list(np.asarray(want, complex))
    worst = 0.0
    for w in want:
        i = int(np.argmin([abs(g - w) for g in got]))
        worst = max(worst, abs(got.pop(i) - w) / abs(w))
    return worst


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


def test_the_start_up_gain_places_the_start_up_poles_and_the_robust_one_follows():
    """start(h, True) and predict(.., startup=True) correct with the gain of the start-up
    poles (independent placement: scipy's place_poles on the design model), the other
    corrections with the robust poles' gain; without start-up poles both are the robust."""
    from ...independent.observer import current_estimator_gain

    h, startup = 1e-3, STARTUP_POLES
    fast, robust = current_estimator_gain(startup, h), current_estimator_gain(DEFAULT_POLES, h)
    for begin, ahead in ((True, True), (True, False), (False, True), (False, False)):
        core = LuenbergerCore(DEFAULT_POLES, startup_poles=startup)
        core.start(h, begin)
        first = core.correct(0.01) - core.prior
        core.predict(1.0, h, ahead)
        second = core.correct(0.02) - core.prior
        want_first = (fast if begin else robust) * (0.01 - 0.1)
        np.testing.assert_allclose(first, want_first, rtol=1e-6)
        np.testing.assert_allclose(second, (fast if ahead else robust) * core.innovation,
                                   rtol=1e-6)
    plain = LuenbergerCore(DEFAULT_POLES, startup_poles=startup)
    plain.start(h)  # the default: the robust gain
    np.testing.assert_allclose(plain.correct(0.01) - plain.prior, robust * (0.01 - 0.1),
                               rtol=1e-6)
    plain.predict(1.0, h)
    np.testing.assert_allclose(plain.correct(0.02) - plain.prior, robust * plain.innovation,
                               rtol=1e-6)
    np.testing.assert_array_equal(LuenbergerCore(DEFAULT_POLES).startup_gain(h),
                                  LuenbergerCore(DEFAULT_POLES).matrices(h)[2])


def test_bad_start_up_poles_are_rejected_naming_them():
    with pytest.raises(ValueError) as err:
        LuenbergerCore(startup_poles=(-600.0, -700.0, -800.0))
    assert str(err.value) == "luenberger start-up poles: need 4, got 3"
    with pytest.raises(ValueError) as err:
        LuenbergerCore(startup_poles=(-600.0, 1.0, -700.0, -800.0))
    assert str(err.value) == ("luenberger start-up poles: pole (1+0j) must have a negative "
                              "real part")
