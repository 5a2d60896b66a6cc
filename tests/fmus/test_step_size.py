"""A communication step whose last bit varies (libcosim's nanosecond clock) shares one design.

The expectation is the design for the step itself: the same matrices (the same objects:
made once), and an ETDRK4 step, an observer's prediction and a controller's lag rows
that equal those of the exact step.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from flexlink.fmus.controllers.sliding import SlidingModeCore, SmcParameters
from flexlink.fmus.observer.kalman import KalmanCore
from flexlink.fmus.observer.luenberger import LuenbergerCore
from flexlink.fmus.plant.integrator import ZohStepper
from flexlink.fmus.step_size import design_step, per_step

from flexlink.nominal import ZohPredictor
from flexlink.physics import LinkModel, LinkParameters

#: 1 ms as libcosim hands it at later times (the difference of two float times).
LAST_BITS = (1e-3, math.nextafter(1e-3, 1.0), math.nextafter(1e-3, 0.0),
             0.0010000000000000002, 0.0009999999999999998,
             4.001 - 4.0, 0.0009999999999994458, 1000.001 - 1000.0)


def test_the_design_step_is_the_step_to_nine_digits():
    # the clock's error at 4 s and at 1000 s of simulated time is absorbed
    assert 1000.001 - 1000.0 != 1e-3 and {design_step(h) for h in LAST_BITS} == {1e-3}
    # the steps a user gives stay themselves, and apart
    for step in (2.5e-4, 5e-4, 1.5e-3, 2e-3, 1e-3 / 3):
        assert math.isclose(design_step(step), step, rel_tol=1e-9)
    assert design_step(1.5e-3) == 1.5e-3 != design_step(1.5e-3 * (1 + 1e-8))


def test_per_step_makes_once_and_remembers_each_step_given():
    made = []
    cache: dict[float, object] = {}
    values = [per_step(cache, h, lambda step: made.append(step) or object()) for h in LAST_BITS]
    assert made == [1e-3]
    assert all(v is values[0] for v in values)
    assert set(cache) == {*LAST_BITS}


@pytest.mark.parametrize("core", [LuenbergerCore(), KalmanCore(2)], ids=["luenberger", "kalman"])
def test_an_observer_shares_its_matrices_over_the_last_bit(core):
    first = core.matrices(LAST_BITS[0])
    for h in LAST_BITS[1:]:
        assert core.matrices(h) is first


def test_the_plant_and_the_prediction_share_their_step_matrices():
    stepper = ZohStepper(LinkModel(LinkParameters(n_modes=2)))
    mats = stepper.matrices(LAST_BITS[0])
    assert all(stepper.matrices(h) is mats for h in LAST_BITS[1:])
    predictor = ZohPredictor()
    x = (0.1, 1e-3, 0.5, -0.2)
    exact = predictor.predict(x, 3.0, 1e-3)
    assert all(predictor.predict(x, 3.0, h) == exact for h in LAST_BITS[1:])
    np.testing.assert_array_equal(predictor.matrices(LAST_BITS[3])[0], predictor.matrices(1e-3)[0])


def test_a_controller_designs_its_lag_rows_once_per_step():
    core = SlidingModeCore(SmcParameters())
    rows = core._lag_rows(LAST_BITS[0])
    assert all(core._lag_rows(h) is rows for h in LAST_BITS[1:])
    assert core._lag_rows(2e-3) is not rows
