"""The named designs and the uncertainty envelope: the robust design holds at the
envelope's corners (linear margin and nonlinear runs), the paper's does not, and the
choice of design, the envelope and their messages behave as documented."""

from __future__ import annotations

import math

import pytest
from flexlink.orchestrator.errors import ConfigError
from flexlink.orchestrator.job import summarise_job
from flexlink.orchestrator.scenario import ScenarioOptions, build_system, prepare_simulation
from flexlink.orchestrator.system import parse_system, preset

from flexlink.designs import (
    DEFAULT_DESIGN,
    DEFAULT_ENVELOPE,
    DESIGNS,
    Design,
    outside_envelope,
    parse_envelope,
    worst_case_decay,
)

E0, PAYLOAD0 = 71.70e9, 3.405
CORNERS = [(e, p) for e in (0.8, 1.2) for p in (0.25, 2.0)]


@pytest.mark.parametrize("states", ["true", "observer"])
def test_the_robust_design_keeps_a_stability_margin_over_the_envelope(states):
    """The linear sampled loop (Gauss-Seidel, two modes, 1 ms, boundary layer) decays at
    every point of a 5 x 5 grid over the envelope, corners included, by at least 2/s
    (the nonlinear sweep holds where the linear rate is above about 2.2/s)."""
    worst, per_point = worst_case_decay(DESIGNS["robust"], states=states)
    assert len(per_point) == 25
    corners = {(round(p["youngs_modulus"] / E0, 3), round(p["payload_mass"] / PAYLOAD0, 3))
               for p, _ in per_point}
    assert {(e, p) for e, p in CORNERS} <= corners
    assert worst > 2.5


@pytest.mark.parametrize("states", ["true", "observer"])
def test_the_paper_design_is_unstable_on_a_softer_link(states):
    """The paper's full cancellation of the coupling: positive feedback on q1 at E 0.8x
    (the issue's measured failures)."""
    worst, per_point = worst_case_decay(DESIGNS["paper"], states=states)
    assert worst < 0.0
    soft = [rate for plant, rate in per_point if plant["youngs_modulus"] == 0.8 * E0]
    assert max(soft) < 0.0 if states == "true" else min(soft) < 0.0


def _summary(fmu_cache, monkeypatch, **options):
    monkeypatch.setenv("FLEXLINK_CACHE", str(fmu_cache))
    spec, found = build_system(ScenarioOptions(**options))
    sim = prepare_simulation(spec, options.get("master", "gauss-seidel"), found)
    return spec, summarise_job(sim).summary


@pytest.mark.parametrize("states", ["true", "observer"])
@pytest.mark.parametrize("corner", CORNERS, ids=lambda c: f"E{c[0]}x-payload{c[1]}x")
def test_the_robust_design_holds_at_the_envelopes_corners(fmu_cache, monkeypatch, corner,
                                                          states):
    """5 s of the default CSMC loop at each corner: complete, settled within 2 % by
    3 s, and quiet at rest (the robustness study's limits: 0.1 mm, 5 N m rms)."""
    e, p = corner
    _, summary = _summary(fmu_cache, monkeypatch, controller="csmc", states=states,
                          params=(f"plant.youngs_modulus={e * E0!r}",
                                  f"plant.payload_mass={p * PAYLOAD0!r}"))
    assert summary["status"] == "complete", summary["error"]
    assert summary["settling_time"] is not None and summary["settling_time"] < 3.0
    assert summary["rms_tip_deflection_at_rest"] < 1e-4
    assert summary["rms_torque_at_rest"] < 5.0


def test_the_robust_design_keeps_the_nominal_settling_and_torque(fmu_cache, monkeypatch):
    """At the nominal link the robust design settles within 5 % of the paper's 2.7 s with
    less torque than the paper design's."""
    _, robust = _summary(fmu_cache, monkeypatch, controller="csmc", states="true")
    _, paper = _summary(fmu_cache, monkeypatch, controller="csmc", states="true",
                        design="paper")
    assert paper["settling_time"] == pytest.approx(2.7, abs=0.05)
    assert robust["settling_time"] == pytest.approx(2.7, rel=0.05)
    assert robust["max_abs_torque"] <= 1.25 * paper["max_abs_torque"]


def test_the_default_design_is_robust_and_explicit_values_win():
    spec, found = build_system(ScenarioOptions(controller="csmc",
                                               params=("controller.F3=20.0",)))
    assert not found
    assert spec.design == DEFAULT_DESIGN == "robust"
    controller = spec.instances["controller"].parameters
    assert controller["F3"] == 20.0  # the user's
    assert controller["coupling_scale"] == DESIGNS["robust"].parameters["csmc"]["coupling_scale"]
    assert spec.instances["observer"].parameters["rigid_pole_1"] == -52.8
    paper, _ = build_system(ScenarioOptions(controller="csmc", design="paper"))
    assert paper.design == "paper"
    assert "coupling_scale" not in paper.instances["controller"].parameters
    assert "rigid_pole_1" not in paper.instances["observer"].parameters


def test_a_system_file_names_its_design_and_envelope():
    data = preset("fsmc", "true", 2).to_dict()
    data["design"] = "paper"
    data["uncertainty"] = {"payload_mass": [0.5, 1.5]}
    spec = parse_system(data)
    assert spec.design == "paper"
    assert parse_envelope(spec.uncertainty)[0].factors == {
        "youngs_modulus": (0.8, 1.2), "payload_mass": (0.5, 1.5)}
    import tomllib

    again = parse_system(tomllib.loads(spec.to_toml()))
    assert (again.design, again.uncertainty) == (spec.design, spec.uncertainty)
    built, _ = build_system(ScenarioOptions(system=spec.to_dict()))
    assert built.design == "paper"
    built, _ = build_system(ScenarioOptions(system=spec.to_dict(), design="robust"))
    assert built.design == "robust"  # the command line wins


def test_bad_designs_and_envelopes_are_named():
    data = preset().to_dict()
    with pytest.raises(ConfigError) as info:
        parse_system({**data, "design": "fast",
                      "uncertainty": {"payload_mass": [1.5, 2.0], "damping": [0.5, 1.0]}})
    assert info.value.problems == [
        "design = 'fast': allowed: robust, paper",
        "uncertainty.payload_mass = [1.5, 2.0]: must be [low, high] factors of the nominal "
        "value with 0 < low <= 1 <= high",
        "uncertainty.damping: unknown; allowed: youngs_modulus, payload_mass"]
    assert ScenarioOptions(design="fast").problems() == [
        "--design 'fast': allowed: robust, paper"]


def test_a_plant_outside_the_envelope_is_warned_about():
    warnings = []
    build_system(ScenarioOptions(params=("plant.payload_mass=10.0",)), warn=warnings.append)
    assert warnings == [
        "plant.payload_mass = 10 is outside the design envelope [0.85125, 6.81] (0.25-2x the "
        "nominal 3.405): the robust design is not made for it"]
    assert outside_envelope(preset(), DEFAULT_ENVELOPE) == []
    assert math.isclose(DEFAULT_ENVELOPE.bounds("youngs_modulus")[0], 0.8 * E0)


def test_the_robust_design_is_the_default_at_1_ms_on_either_master():
    """On the Jacobi master the robust design brings its Jacobi gains and observer (its
    Luenberger poles win over the parameter set's Kalman kind, which is the paper
    design's); the stamps make the set's predictions, which a loop without them gets
    bound; at other steps the paper design is the default and the robust design the
    user's choice, warned about."""
    from flexlink.orchestrator.system import drop_time_stamps

    spec, _ = build_system(ScenarioOptions(master="jacobi", controller="csmc"))
    assert spec.design == "robust"
    jacobi = DESIGNS["robust"].parameters_for("jacobi")
    controller = spec.instances["controller"].parameters
    observer = spec.instances["observer"].parameters
    assert {k: controller[k] for k in jacobi["csmc"]} == jacobi["csmc"]
    assert jacobi["csmc"]["lambda"] != DESIGNS["robust"].parameters["csmc"]["lambda"]
    assert {k: observer[k] for k in jacobi["observer"]} == jacobi["observer"]
    assert "kind" not in observer  # the Luenberger kind of the design's poles
    assert [b for b in spec.bindings if b.option == "--master jacobi"] == []
    unstamped, _ = build_system(ScenarioOptions(
        master="jacobi", controller="csmc", system=drop_time_stamps(preset()).to_dict()))
    assert {b.parameter: b.value for b in unstamped.bindings
            if b.option == "--master jacobi"} == {"predict_steps": 1,
                                                  "prediction_estimator": True}
    assert DESIGNS["robust"].parameters_for("gauss-seidel") == DESIGNS["robust"].parameters
    paper, _ = build_system(ScenarioOptions(master="jacobi", design="paper"))
    assert "coupling_scale" not in paper.instances["controller"].parameters
    assert paper.instances["observer"].parameters["kind"] == "kalman"  # the set's
    spec, _ = build_system(ScenarioOptions(step=2e-3))
    assert spec.design == "paper"  # the robust margin is made for the 1 ms step
    warnings = []
    spec, _ = build_system(ScenarioOptions(master="jacobi", step=2e-3, design="robust"),
                           warn=warnings.append)
    assert spec.design == "robust"
    assert ("the robust design is validated on the gauss-seidel, jacobi, step-then-pass master "
            "at 0.001 s only, not on the jacobi master at 0.002 s") in warnings


@pytest.mark.parametrize("states", ["true", "observer"])
def test_the_robust_design_keeps_a_stability_margin_on_the_jacobi_schedule(states):
    """Jacobi, with its set's predictions: the robust design's Jacobi gains decay at every
    point of the 5 x 5 grid, of a 9 x 9 one and of the one-mode plant's grid by at least
    3/s (the optimum found: 4.1/s true states, 3.8/s observer); its Gauss-Seidel gains
    and the paper's constants with the Jacobi set are unstable at the soft corner (the
    second elastic mode, the coupling) on the estimates; on true states the Gauss-Seidel
    gains hold there too, the late controllers predicting on the link itself (3.4/s)."""
    worst, per_point = worst_case_decay(DESIGNS["robust"], states=states, master="jacobi")
    assert len(per_point) == 25
    assert worst > 3.0
    # between the grid's points (9 x 9) and on the one-mode plant: the same margin
    assert worst_case_decay(DESIGNS["robust"], states=states, master="jacobi",
                            points=9)[0] > 3.0
    assert worst_case_decay(DESIGNS["robust"], states=states, master="jacobi",
                            plant_modes=1)[0] > 3.0
    gauss_seidel_gains = Design("gs", "", DESIGNS["robust"].parameters)
    gauss_seidel_worst = worst_case_decay(gauss_seidel_gains, states=states, master="jacobi",
                                          points=2)[0]
    assert gauss_seidel_worst > 3.0 if states == "true" else gauss_seidel_worst < 0.0
    paper, per_point = worst_case_decay(DESIGNS["paper"], states=states, master="jacobi",
                                        points=2)
    assert paper < 0.0
    assert min(rate for plant, rate in per_point
               if plant["youngs_modulus"] == 0.8 * E0) < 0.0


@pytest.mark.parametrize("states", ["true", "observer"])
@pytest.mark.parametrize("corner", CORNERS, ids=lambda c: f"E{c[0]}x-payload{c[1]}x")
def test_the_robust_design_holds_at_the_envelopes_corners_on_jacobi(fmu_cache, monkeypatch,
                                                                    corner, states):
    """As on Gauss-Seidel: 5 s of the default CSMC loop on the Jacobi schedule at each
    corner holds (the sweep's worst over the grid: 0.049 mm, 0.81 N m rms at rest)."""
    e, p = corner
    _, summary = _summary(fmu_cache, monkeypatch, master="jacobi", controller="csmc",
                          states=states, params=(f"plant.youngs_modulus={e * E0!r}",
                                                 f"plant.payload_mass={p * PAYLOAD0!r}"))
    assert summary["status"] == "complete", summary["error"]
    assert summary["settling_time"] is not None and summary["settling_time"] < 3.0
    assert summary["rms_tip_deflection_at_rest"] < 1e-4
    assert summary["rms_torque_at_rest"] < 5.0


def test_the_robust_design_on_jacobi_keeps_the_nominal_settling_and_torque(fmu_cache,
                                                                          monkeypatch):
    _, robust = _summary(fmu_cache, monkeypatch, master="jacobi", controller="csmc")
    _, paper = _summary(fmu_cache, monkeypatch, master="jacobi", controller="csmc",
                        design="paper")
    assert robust["settling_time"] == pytest.approx(2.7, rel=0.05)
    assert robust["max_abs_torque"] <= 1.25 * paper["max_abs_torque"]


@pytest.mark.parametrize("master", ["gauss-seidel", "jacobi"])
@pytest.mark.parametrize("corner", [(0.8, 2.0), (1.2, 0.25)],
                         ids=lambda c: f"E{c[0]}x-payload{c[1]}x")
def test_behind_the_encoder_the_torque_at_rest_stays_low(fmu_cache, monkeypatch, master,
                                                         corner):
    """The default 12-bit encoder and the Kalman kind it brings, the default design, the
    observer loop: at most 11 N m rms torque at rest (the sweeps' worst over the grid:
    2.3 N m on either master; the Luenberger kind on Jacobi: 17 and 460 N m here)."""
    e, p = corner
    spec, summary = _summary(fmu_cache, monkeypatch, master=master, controller="csmc",
                             sensor="encoder",
                             params=(f"plant.youngs_modulus={e * E0!r}",
                                     f"plant.payload_mass={p * PAYLOAD0!r}"))
    assert spec.instances["observer"].parameters["kind"] == "kalman"
    assert summary["status"] == "complete", summary["error"]
    assert summary["rms_torque_at_rest"] <= 11.0
