"""The exponential ZOH stepper against a tight-tolerance monolithic solve."""

from __future__ import annotations

import numpy as np
import pytest
from flexlink.fmus.plant.integrator import ZohStepper
from scipy.integrate import solve_ivp

from flexlink.physics import LinkModel, LinkParameters
from flexlink.profiles import paper_like_torque


def reference_run(model, x0, torques, h):
    """Step by step with solve_ivp (DOP853, rtol 1e-11), torque held on each step."""
    xs = [np.asarray(x0, float)]
    for k, tau in enumerate(torques):
        sol = solve_ivp(model.state_derivative, (k * h, (k + 1) * h), xs[-1], args=(tau,),
                        method="DOP853", rtol=1e-11, atol=1e-13)
        xs.append(sol.y[:, -1])
    return np.array(xs)


@pytest.mark.parametrize("modes", [1, 2])
def test_stepper_matches_monolithic_solve(modes):
    model = LinkModel(LinkParameters(n_modes=modes))
    stepper = ZohStepper(model)
    h, stop = 1e-3, 1.0
    torques = [paper_like_torque(k * h) for k in range(int(stop / h))]
    x = np.zeros(model.n_states)
    xs = [x]
    for tau in torques:
        x = stepper.step(x, tau, h)
        xs.append(x)
    ref = reference_run(model, np.zeros(model.n_states), torques, h)
    err = np.array(xs) - ref
    n = model.n_coordinates
    assert np.abs(ref[:, 0]).max() > 0.3  # the profile really moves the link
    assert np.abs(err[:, 0]).max() < 5e-8
    assert np.abs(err[:, 1:n] @ model.tip_shape).max() < 1e-7


def test_long_step_is_split_and_stays_accurate():
    model = LinkModel(LinkParameters(n_modes=2))
    stepper = ZohStepper(model)
    x0 = np.array([0.0, 0.002, -0.0001, 0.5, 0.0, 0.0])
    one = stepper.step(x0, 50.0, 4e-3)
    ref = reference_run(model, x0, [50.0], 4e-3)[-1]
    np.testing.assert_allclose(one, ref, rtol=0, atol=5e-5 * np.abs(ref).max())
    assert abs(one[0] - ref[0]) < 1e-8


def test_zero_torque_rest_stays_at_rest():
    model = LinkModel(LinkParameters(n_modes=2))
    x = ZohStepper(model).step(np.zeros(6), 0.0, 1e-3)
    assert np.all(x == 0.0)
