"""Open-loop estimation against the plant core (paper-like torque, 1 ms samples).

Luenberger bounds asserted after the first 0.1 s (measured values in brackets,
both initial estimates give the same figures to 3 digits):

=============  ==================  ==================
state          one-mode plant      two-mode plant
=============  ==================  ==================
theta [rad]    5e-5  (1.72e-5)     2.5e-4 (1.03e-4)
q21 [m]        2e-4  (7.11e-5)     1e-3   (3.77e-4)
thetadot       0.05  (0.0224)      0.35   (0.174)
q21dot         0.03  (0.0119)      0.4    (0.206)
=============  ==================  ==================

The two-mode errors are the second mode the one-mode design model lacks.
"""

from __future__ import annotations

import numpy as np
import pytest
from flexlink.fmus.observer.luenberger import STARTUP_POLES, LuenbergerCore
from flexlink.fmus.observer.sliding import SlidingModeCore
from flexlink.fmus.plant.core import PlantCore

from flexlink.physics import LinkParameters
from flexlink.profiles import paper_like_torque

from ..helpers import instance

H = 1e-3
PAPER_X0 = (0.1, 0.004, 0.2, 0.5)
BOUNDS = {1: (5e-5, 2e-4, 0.05, 0.03), 2: (2.5e-4, 1e-3, 0.35, 0.4)}


def _run(observer, modes: int, steps: int) -> np.ndarray:
    """|estimate - true| at every sample, current-estimator timing."""
    plant = PlantCore(LinkParameters(n_modes=modes), np.zeros(6))
    errors = []
    for k in range(steps):
        theta = float(plant.state[0])
        xhat = observer(theta, None)
        full = plant.full_state()
        errors.append(np.abs(xhat - np.array([full[0], full[1], full[3], full[4]])))
        tau = paper_like_torque(k * H)
        observer(theta, tau)
        plant.step(tau, H)
    return np.array(errors)


def _luenberger(x0, startup_until: float = 0.0):
    """The core as the FMU drives it: the start-up poles for the samples before
    ``startup_until``, the robust poles after."""
    core = LuenbergerCore(initial_estimate=x0, startup_poles=STARTUP_POLES)
    samples = [0]
    core.start(H, startup=0.0 < startup_until)

    def call(theta, tau):
        if tau is None:
            return core.correct(theta)
        samples[0] += 1
        return core.predict(tau, H, startup=samples[0] * H < startup_until - 1e-9)

    return call


@pytest.mark.parametrize("modes", [1, 2])
@pytest.mark.parametrize("x0", [PAPER_X0, (0.0, 0.0, 0.0, 0.0)])
def test_luenberger_errors_after_0_1_s(modes, x0):
    errors = _run(_luenberger(x0), modes, 1000)
    late = errors[100:].max(axis=0)
    assert np.all(late < BOUNDS[modes]), late
    assert errors[:, 0].max() <= max(abs(x0[0]), 1e-3)  # the angle error never grows


def test_luenberger_fmu_reproduces_the_open_loop_run(observer_fmu):
    plant = PlantCore(LinkParameters(n_modes=2), np.zeros(6))
    core = _luenberger(PAPER_X0, startup_until=0.02)  # the FMU's default start-up stage
    worst = 0.0
    with instance(observer_fmu, "open_loop") as obs:
        for k in range(200):
            theta = float(plant.state[0])
            obs.set(theta=theta)
            got = np.array(obs.get("theta_hat", "q1_hat", "theta_dot_hat", "q1_dot_hat"))
            worst = max(worst, float(np.abs(got - core(theta, None)).max()))
            tau = paper_like_torque(k * H)
            obs.set(tau=tau)
            obs.slave.doStep(k * H, H)
            core(theta, tau)
            plant.step(tau, H)
    assert worst < 1e-9


def _sliding(**kwargs):
    core = SlidingModeCore(initial_estimate=PAPER_X0, **kwargs)
    held = {}

    def call(theta, tau):
        if tau is None:
            held["theta"] = theta
            return core.correct(theta)
        return core.predict(held["theta"], tau, H)

    return call


def test_sliding_mode_as_published_does_not_converge_within_0_02_s():
    # Published kbar, eq. 37-38 switching gains, eq. 39 terms with k = [10, 10, 10].
    errors = _run(_sliding(internal_step=5e-6), 1, 100)
    at_20ms = errors[20]
    # the paper claims convergence within 0.02 s; the errors at 0.02 s are large
    # (measured 0.025 rad, 0.78 m, 3.9 rad/s, 3.6 m/s)
    assert at_20ms[0] > 0.01 and at_20ms[1] > 0.1 and at_20ms[2] > 1.0
    # and the modal estimate (0.004 m wrong at the start) oscillates ever wider
    assert errors[50:, 1].max() > 2 * at_20ms[1] > 100 * errors[0, 1]


def test_sliding_mode_placed_kbar_is_worse():
    # With kbar placed on the correct linearisation, the switching gains of eq. 38
    # (positive ratios) leave the sliding dynamics undamped: the estimate runs away.
    errors = _run(_sliding(kbar="placed", internal_step=5e-6), 1, 21)
    assert errors[20, 1] > 1.0


def test_sliding_mode_depends_little_on_internal_step_below_5_us():
    fine = _run(_sliding(internal_step=2.5e-6), 1, 21)[20]
    default = _run(_sliding(internal_step=5e-6), 1, 21)[20]
    coarse = _run(_sliding(internal_step=1e-4), 1, 21)[20]
    # theta, q21, thetadot at 0.02 s (q21dot chatters with the switching term)
    rel_default = np.abs(default - fine)[:3] / fine[:3]
    rel_coarse = np.abs(coarse - fine)[:3] / fine[:3]
    assert rel_default.max() < 5e-3  # measured 0.05 ... 0.1 %
    assert rel_coarse.min() > 1e-2  # measured 2 ... 3 % at 0.1 ms
