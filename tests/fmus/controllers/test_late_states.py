"""Late state inputs predicted on the test bed (fmus/controllers/late_states.py), on their
own (no FMI), and when a controller uses that prediction."""

from __future__ import annotations

import math

import numpy as np
import pytest
from flexlink.fmus.controllers.late_states import LinkStatePredictor, link_late_radius
from flexlink.fmus.controllers.sliding import SlidingModeCore, SmcParameters
from scipy.linalg import expm

from flexlink.analysis import LoopDesign, analyse
from flexlink.designs import DESIGNS
from flexlink.nominal import law_gain
from flexlink.physics import LinkModel, LinkParameters


def _test_bed_steps(h: float, modes: int):
    """The linear test bed over one step of ``h``, torque held: an independent matrix
    exponential of the augmented system (not flexlink.nominal.zoh)."""
    a, b = LinkModel(LinkParameters(n_modes=modes)).linear_system()
    n = a.shape[0]
    augmented = np.zeros((n + 1, n + 1))
    augmented[:n, :n], augmented[:n, n] = a, b
    step = expm(augmented * h)
    return step[:n, :n], step[:n, n]


@pytest.mark.parametrize("h", [1e-3, 2e-3])
def test_the_prediction_is_the_test_beds_next_state_once_its_second_mode_is_found(h):
    """The two-mode link driven by random torques from rest with its second mode excited:
    fed the four states a step late (the other mode unknown), the prediction meets the
    link's next four states to 1e-6 of their scale after 0.2 s; at the first sample
    (the other mode taken at rest) it misses by more than that."""
    ad, bd = _test_bed_steps(h, 2)
    pick = LinkModel(LinkParameters(n_modes=2)).design_states()
    rng = np.random.default_rng(3)
    x = np.array([0.1, 0.002, -0.001, 0.5, -0.3, 2.0])  # q2 and q2_dot not at rest
    predictor = LinkStatePredictor(2, h)
    errors, scale = [], []
    for k in range(int(0.3 / h)):
        tau = float(rng.normal(0.0, 20.0))
        got = np.array(predictor.state_after(tuple(pick @ x), k * h, [tau]))
        x = ad @ x + bd * tau
        errors.append(np.abs(got - pick @ x).max())
        scale.append(np.abs(pick @ x).max())
    settled = int(0.2 / h)
    assert max(errors[settled:]) <= 1e-6 * max(scale)
    assert errors[0] > 1e-6 * max(scale)


def test_two_late_steps_predict_over_both_torques_and_keep_the_prior_of_the_next_input():
    """Two torques: the state two steps on; the prior kept is the one for the next input's
    time (one step on), so one-step-late inputs after it continue from it."""
    h = 2e-3
    ad, bd = _test_bed_steps(h, 2)
    pick = LinkModel(LinkParameters(n_modes=2)).design_states()
    x = np.array([0.2, 0.001, 0.0, 0.1, 0.2, 0.0])
    predictor = LinkStatePredictor(2, h)
    two = predictor.state_after(tuple(pick @ x), 0.0, [5.0, -3.0])
    want = ad @ (ad @ x + bd * 5.0) + bd * -3.0
    np.testing.assert_allclose(two, pick @ want, rtol=1e-9, atol=1e-12)
    assert predictor._prior[0] == pytest.approx(h)
    with pytest.raises(ValueError, match="state_model_modes = 3: allowed are 1 and 2"):
        LinkStatePredictor(3, h)


@pytest.mark.parametrize(("h", "modes"), [(1e-3, 2), (2e-3, 2), (2e-3, 1)])
def test_the_late_loop_is_the_analysis_jacobi_loop(h, modes):
    """link_late_radius (the loop assembled by hand) against flexlink.analysis'
    Jacobi loop of the same controller (assembled from blocks and the preset's wiring)."""
    design = LoopDesign(step=h, plant_modes=modes, states="true", predict_steps=1,
                        test_bed_prediction=modes)
    assert link_late_radius(h, law_gain(), modes) == pytest.approx(
        analyse(design, "jacobi").spectral_radius, rel=1e-10)


def _core(design: str, modes: int) -> SlidingModeCore:
    values = DESIGNS[design].parameters_for("jacobi").get("csmc", {})
    params = SmcParameters(lam=values.get("lambda", 40.0),
                           coupling_scale=values.get("coupling_scale", 1.0),
                           modal_damping=values.get("modal_damping", 0.0),
                           hub_damping=values.get("hub_damping", 0.0))
    return SlidingModeCore(params, state_model_modes=modes)


@pytest.mark.parametrize(("design", "h", "modes", "used"), [
    ("paper", 2e-3, 2, True),     # the design model's late loop diverges (radius 1.33)
    ("paper", 1.5e-3, 2, True),   # 1.62; on the link 1.03, the on-time loop's own
    ("paper", 1e-3, 2, False),    # it holds: the design model and its correction stay
    ("paper", 2e-3, 1, False),    # the one-mode plant: the design model holds
    ("robust", 1e-3, 2, False),   # the robust law: its late loop holds at 1 ms
    ("robust", 2e-3, 2, True),    # 1.16 on the design model, 1.017 on the link
    ("paper", 2e-3, 0, False),    # not asked for
])
def test_a_controller_predicts_on_the_link_only_where_that_brings_the_late_loop_closer(
        design, h, modes, used):
    """Where used the late loop's radius on the link's prediction is below the design
    model's (independently: flexlink.nominal.lag_correction's), the lag correction is off,
    and the law's state is the link's prediction; elsewhere the design model's. The
    paper's law at 2 ms on two modes is then stable in both phases, as on time."""
    from flexlink.nominal import lag_correction

    core = _core(design, modes)
    x, tau = (1.2, 0.003, 0.8, -0.2), 30.0
    got = core.state_after(x, [tau], h, 0.5)
    if used:
        assert not core.lag_applies(h)
        assert got == pytest.approx(LinkStatePredictor(modes, h).state_after(x, 0.5, [tau]))
        p = core.params
        gain = law_gain(p.lam, None, p.coupling_scale, p.modal_damping, p.hub_damping)
        late = lag_correction(h, gain, None, LinkParameters(n_modes=modes)).radius
        assert 1.0 <= late and link_late_radius(h, gain, modes) < late
        if (design, h) == ("paper", 2e-3):
            for phase in ("boundary-layer", "reaching"):
                design_ = LoopDesign(step=h, plant_modes=modes, states="true",
                                     predict_steps=1, test_bed_prediction=modes)
                assert analyse(design_, "jacobi", phase).spectral_radius < 1.0
    else:
        from flexlink.nominal import ZohPredictor

        assert got == pytest.approx(ZohPredictor(core.design).predict(x, tau, h))
    # a master counting integer nanoseconds: the same predictor for the same step
    assert core._link_predictor_at(h * (1 + 1e-13)) is core._link_predictor_at(h)
    assert math.isfinite(got[0])


@pytest.mark.parametrize("h", [1.18e-3, 1.2e-3, 1.24e-3])
def test_where_only_the_reaching_phase_is_unstable_late_the_controller_predicts_on_the_link(h):
    """The paper's law on two modes, one step late on the design model's prediction: stable
    inside the boundary layer but not in the reaching phase at 1.18-1.24 ms (the analysis'
    loops, independently of the decision); the controller then predicts on the link, and
    the late loop is stable in both phases."""
    on_design_model = LoopDesign(step=h, plant_modes=2, states="true", predict_steps=1)
    assert analyse(on_design_model, "jacobi", "boundary-layer").spectral_radius < 1.0
    assert analyse(on_design_model, "jacobi", "reaching").spectral_radius > 1.0
    core = _core("paper", 2)
    x, tau = (1.2, 0.003, 0.8, -0.2), 30.0
    assert core.state_after(x, [tau], h, 0.5) == pytest.approx(
        LinkStatePredictor(2, h).state_after(x, 0.5, [tau]))
    on_link = LoopDesign(step=h, plant_modes=2, states="true", predict_steps=1,
                         test_bed_prediction=2)
    for phase in ("boundary-layer", "reaching"):
        assert analyse(on_link, "jacobi", phase).spectral_radius < 1.0
    # the decision is the analysis': its loop from the FMU parameters predicts on the link
    assert LoopDesign.from_parameters(h, 2, "true", {"controller": {
        "predict_steps": 1}}).test_bed_prediction == 2


@pytest.mark.parametrize(("h", "modes"), [(2e-3, 2), (1e-3, 2), (1e-3, 0)])
def test_one_step_of_lag_is_state_after_of_one_torque(h, modes):
    """The per-step path of a Jacobi master's lag gives what the general one gives, over
    several samples (the link's predictor keeps a prior from one to the next)."""
    one, many = _core("paper", modes), _core("paper", modes)
    x = (1.2, 0.003, 0.8, -0.2)
    for k in range(5):
        t = 0.5 + k * h
        got = one.state_after_one(x, 30.0 - k, h, t)
        assert got == many.state_after(x, [30.0 - k], h, t)
        x = tuple(v + 1e-3 for v in got)
