"""System descriptions: parsing, presets, TOML round trip, whole-system checks, ordering."""

from __future__ import annotations

import copy

import pytest
from flexlink.orchestrator.errors import AlgebraicLoopError, ConfigError
from flexlink.orchestrator.system import (
    apply_parameter,
    load_system,
    parse_parameter_override,
    parse_system,
    preset,
)
from flexlink.orchestrator.validation import check_system, evaluation_order, feedthrough


def test_parse_reports_every_problem_at_once():
    with pytest.raises(ConfigError) as err:
        parse_system({
            "experiment": {"step": -1.0, "stop": float("nan"), "dt": 3},
            "instances": {"plant": {"fmu": "plant", "colour": "red"}},
            "connections": [{"from": "plant.theta", "to": "nowhere.theta"},
                            {"from": "theta", "to": "plant.tau"}],
            "extra": 1,
        })
    problems = err.value.problems
    text = "\n".join(problems)
    assert len(problems) == 7, text
    for fragment in ("unknown key 'extra'", "unknown key 'dt'", "experiment.step = -1.0",
                     "experiment.stop = nan", "unknown key 'colour'",
                     "unknown instance 'nowhere'", "'theta': must be 'instance.variable'"):
        assert fragment in text
    assert isinstance(err.value, ValueError)


def test_step_larger_than_stop_is_rejected():
    with pytest.raises(ConfigError, match="must not exceed experiment.stop"):
        parse_system({"experiment": {"step": 1.0, "stop": 0.5},
                      "instances": {"p": {"fmu": "plant"}}})


def test_preset_round_trips_through_toml(tmp_path):
    spec = preset("csmc", "true", 1, step=5e-4, stop=2.5)
    spec.instances["controller"].parameters["theta_d"] = 0.7853981633974483
    path = tmp_path / "system.toml"
    path.write_text(spec.to_toml())
    again = load_system(path)
    assert again.to_dict() == spec.to_dict()


def test_design_and_uncertainty_are_read_into_their_fields():
    data = preset("csmc", "true", 2).to_dict()
    data["design"] = "paper"
    data["uncertainty"] = {"payload_mass": [0.5, 1.5]}
    spec = parse_system(data)
    assert (spec.design, spec.uncertainty) == ("paper", {"payload_mass": [0.5, 1.5]})
    assert spec.bindings == []


def test_preset_wiring_follows_closed_loop_notes():
    spec = preset("fsmc", "observer", 2)
    pairs = {(c.source, c.target) for c in spec.connections}
    assert ("plant.theta", "observer.theta") in pairs
    assert ("controller.tau", "plant.tau") in pairs and ("controller.tau", "observer.tau") in pairs
    assert ("observer.q1_hat", "controller.q1") in pairs
    true_states = {(c.source, c.target) for c in preset("fsmc", "true", 2).connections}
    assert ("plant.q1", "controller.q1") in true_states


#: The preset of the paper's loop as it was before sensors existed (the connections in
#: closed-loop.md): ``--sensor ideal`` must give exactly this system.
_WITHOUT_SENSOR = {
    "experiment": {"step": 1e-3, "stop": 5.0},
    "instances": {"plant": {"fmu": "plant", "parameters": {"n_modes": 2}},
                  "observer": {"fmu": "observer", "parameters": {}},
                  "controller": {"fmu": "fsmc", "parameters": {}}},
    "connections": [{"from": a, "to": b} for a, b in (
        ("plant.sample_time", "observer.theta_time"),
        ("plant.theta", "observer.theta"), ("controller.tau", "observer.tau"),
        ("controller.tau", "plant.tau"),
        ("controller.tau_time", "plant.tau_time"), ("plant.torque_lead", "controller.torque_lead"),
        ("controller.tau_time", "observer.tau_time"), ("plant.torque_lead", "observer.torque_lead"),
        ("observer.theta_hat", "controller.theta"),
        ("observer.q1_hat", "controller.q1"), ("observer.theta_dot_hat", "controller.theta_dot"),
        ("observer.q1_dot_hat", "controller.q1_dot"),
        ("observer.estimate_time", "controller.state_time"))],
}


def test_the_ideal_sensor_is_the_system_without_a_sensor():
    assert preset().to_dict() == _WITHOUT_SENSOR
    assert preset(sensor="ideal").to_toml() == parse_system(_WITHOUT_SENSOR).to_toml()


@pytest.mark.parametrize("states", ["observer", "true"])
def test_the_encoder_sits_between_the_plant_and_the_observer(descriptions, states):
    spec = preset("csmc", states, 1, sensor="encoder")
    assert list(spec.instances) == ["plant", "sensor", "observer", "controller"]
    assert spec.instances["sensor"].fmu == "encoder"
    pairs = {(c.source, c.target) for c in spec.connections}
    assert {("plant.theta", "sensor.theta"), ("sensor.theta_measured", "observer.theta")} <= pairs
    assert not any(t == "observer.theta" and s != "sensor.theta_measured" for s, t in pairs)
    # a controller on true states still reads the plant; everything else as without it
    assert (("plant.theta", "controller.theta") in pairs) == (states == "true")
    # the time stamp goes through the sensor with the measurement
    assert {("plant.sample_time", "sensor.theta_time"),
            ("sensor.measured_time", "observer.theta_time")} <= pairs
    ideal = {(c.source, c.target) for c in preset("csmc", states, 1).connections}
    assert pairs - {("plant.theta", "sensor.theta"), ("sensor.theta_measured", "observer.theta"),
                    ("plant.sample_time", "sensor.theta_time"),
                    ("sensor.measured_time", "observer.theta_time")} == ideal - {
        ("plant.theta", "observer.theta"), ("plant.sample_time", "observer.theta_time")}
    check_system(spec, descriptions)
    assert evaluation_order(spec, descriptions)[:3] == ["plant", "sensor", "observer"]


def test_a_parameter_of_an_absent_sensor_says_how_to_place_one():
    with pytest.raises(ConfigError, match=r"unknown instance 'sensor'.*--sensor encoder"):
        apply_parameter(preset(), "sensor", "noise_std", 1e-3)


@pytest.mark.parametrize(("args", "fragment"), [
    (("pid", "observer", 2), "controller = 'pid'"),
    (("csmc", "true", 2, 1e-3, 5.0, "resolver"), "sensor = 'resolver'"),
    (("csmc", "guess", 2), "states = 'guess'"),
    (("csmc", "true", 3), "plant_modes = 3"),
])
def test_unknown_preset_choices(args, fragment):
    with pytest.raises(ConfigError, match=fragment):
        preset(*args)


@pytest.mark.parametrize(("text", "expected"), [
    ("controller.theta_d=0.5", ("controller", "theta_d", 0.5)),
    ("plant.n_modes=1", ("plant", "n_modes", 1)),
    ("observer.kind=sliding-mode", ("observer", "kind", "sliding-mode")),
    ('observer.kind="luenberger"', ("observer", "kind", "luenberger")),
    ("controller.v2_enabled=true", ("controller", "v2_enabled", True)),
])
def test_parameter_overrides(text, expected):
    assert parse_parameter_override(text) == expected


@pytest.mark.parametrize("text", ["theta_d=1", "controller.theta_d", "controller.=1", ".x=1",
                                  "controller.theta_d="])
def test_malformed_parameter_override(text):
    with pytest.raises(ConfigError, match="expected INSTANCE.NAME=VALUE"):
        parse_parameter_override(text)


def test_check_system_lists_every_inconsistency(descriptions):
    spec = parse_system({
        "instances": {
            "plant": {"fmu": "plant", "parameters": {"n_modes": 1.5, "colour": 2}},
            "ctl": {"fmu": "csmc"},
            "ghost": {"fmu": "lqr"},
        },
        "connections": [
            {"from": "plant.theta", "to": "ctl.theta"},
            {"from": "plant.q1", "to": "ctl.theta"},            # driven twice
            {"from": "plant.tau", "to": "ctl.q1"},              # source is an input
            {"from": "ctl.tau", "to": "plant.theta"},           # target is an output
            {"from": "plant.nothing", "to": "ctl.theta_dot"},   # unknown variable
        ],
    })
    with pytest.raises(ConfigError) as err:
        check_system(spec, descriptions)
    text = "\n".join(err.value.problems)
    for fragment in (
        "instances.ghost.fmu = 'lqr': unknown FMU",
        "plant.n_modes = 1.5: plant declares it Integer, got float",
        "plant.colour: not a parameter of plant",
        "ctl.theta is driven twice",
        "the source is 'input', must be an output",
        "the target is 'output', must be an input",
        "plant has no variable 'nothing'",
        "input plant.tau is not connected",
        "input ctl.q1_dot is not connected",
    ):
        assert fragment in text, text


def test_type_mismatch_is_reported(descriptions):
    mds = copy.deepcopy(descriptions)
    for var in mds["csmc"].modelVariables:
        if var.name == "theta":
            var.type = "Integer"
    spec = preset("csmc", "true", 2)
    with pytest.raises(ConfigError, match=r"plant.theta -> controller.theta: type mismatch "
                                          r"\(Real -> Integer\)"):
        check_system(spec, mds)


def test_declared_feedthrough_read_from_model_descriptions(descriptions):
    assert set(feedthrough(descriptions["plant"]).values()) == {()}
    assert "theta" in feedthrough(descriptions["observer"])["theta_hat"]
    assert "tau" not in feedthrough(descriptions["observer"])["theta_hat"]
    assert set(feedthrough(descriptions["csmc"])["tau"]) == {"theta", "q1", "theta_dot", "q1_dot",
                                                            "state_time"}


@pytest.mark.parametrize("states", ["observer", "true"])
def test_gauss_seidel_order_plant_observer_controller(descriptions, states):
    spec = preset("fsmc", states, 2)
    order = evaluation_order(spec, descriptions)
    assert order.index("plant") < order.index("controller")
    if states == "observer":
        assert order == ["plant", "observer", "controller"]


def test_algebraic_loop_is_named(descriptions):
    mds = copy.deepcopy(descriptions)
    tau = next(v for v in mds["observer"].modelVariables if v.name == "tau")
    for unknown in mds["observer"].outputs:
        unknown.dependencies = list(unknown.dependencies or []) + [tau]
    spec = preset("csmc", "observer", 2)
    with pytest.raises(AlgebraicLoopError) as err:
        evaluation_order(spec, mds)
    text = str(err.value)
    assert "algebraic loop" in text and "observer" in text and "controller" in text
    assert "observer.tau" in text or "controller" in text
