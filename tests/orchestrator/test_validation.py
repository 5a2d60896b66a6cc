"""Whole-system validation on model descriptions written from the variable tables (no FMU
is built, so the mutation run sees these): every problem listed, by exact sentence."""

from __future__ import annotations

import copy

import pytest
from flexlink.fmus.build import FMU_SPECS, model_description_xml
from flexlink.orchestrator.errors import AlgebraicLoopError, ConfigError
from flexlink.orchestrator.system import parse_system, preset
from flexlink.orchestrator.validation import check_system, evaluation_order, feedthrough
from fmpy import read_model_description


@pytest.fixture(scope="module")
def tables(tmp_path_factory):
    out = {}
    folder = tmp_path_factory.mktemp("md")
    for key, spec in FMU_SPECS.items():
        cls = spec.slave_class()
        path = folder / f"{key}.xml"
        path.write_bytes(model_description_xml(cls, spec.model_identifier, "{guid}", "0"))
        out[key] = read_model_description(str(path))
    return out


def test_every_inconsistency_is_listed_once(tables):
    spec = parse_system({
        "instances": {
            "plant": {"fmu": "plant", "parameters": {"n_modes": 1.5, "colour": 2,
                                                     "centrifugal_stiffening": 1,
                                                     "payload_mass": True}},
            "ctl": {"fmu": "csmc", "parameters": {"theta_d": 1, "eta": "big"}},
            "ghost": {"fmu": "lqr"},
        },
        "connections": [
            {"from": "plant.theta", "to": "ctl.theta"},
            {"from": "plant.q1", "to": "ctl.theta"},
            {"from": "plant.tau", "to": "ctl.q1"},
            {"from": "ctl.tau", "to": "plant.theta"},
            {"from": "plant.nothing", "to": "ctl.theta_dot"},
            {"from": "ctl.tau", "to": "ghost.u"},
        ],
    })
    with pytest.raises(ConfigError) as err:
        check_system(spec, tables)
    plant_params = ", ".join(sorted(v.name for v in tables["plant"].modelVariables
                                    if v.causality == "parameter"))
    assert err.value.problems == [
        "plant.n_modes = 1.5: plant declares it Integer, got float",
        f"plant.colour: not a parameter of plant; parameters: {plant_params}",
        "plant.centrifugal_stiffening = 1: plant declares it Boolean, got int",
        "plant.payload_mass = True: plant declares it Real, got bool",
        "ctl.eta = 'big': csmc declares it Real, got str",
        "instances.ghost.fmu = 'lqr': unknown FMU; allowed: csmc, encoder, fsmc, "
        "kalman_observer, observer, plant",
        "ctl.theta is driven twice: by plant.theta and by plant.q1",
        "connection plant.tau -> ctl.q1: the source is 'input', must be an output",
        "connection ctl.tau -> plant.theta: the target is 'output', must be an input",
        "connection plant.nothing -> ctl.theta_dot: plant has no variable 'nothing'",
        "input plant.tau is not connected",
        "input ctl.q1_dot is not connected",
    ]
    assert str(err.value).startswith(f"{len(err.value.problems)} problems:\n  - ")


def test_a_valid_system_passes_and_a_type_mismatch_is_named(tables):
    for controller in ("csmc", "fsmc"):
        for states in ("observer", "true"):
            check_system(preset(controller, states, 2), tables)  # no exception
    mds = copy.deepcopy(tables)
    for var in mds["csmc"].modelVariables:
        if var.name == "theta":
            var.type = "Integer"
    with pytest.raises(ConfigError) as err:
        check_system(preset("csmc", "true", 2), mds)
    assert err.value.problems == [
        "connection plant.theta -> controller.theta: type mismatch (Real -> Integer)"]


def test_feedthrough_read_from_the_model_structure(tables):
    assert feedthrough(tables["plant"]) == {n: () for n in (
        "theta", "q1", "q2", "theta_dot", "q1_dot", "q2_dot", "tip_deflection", "tip_x",
        "tip_y", "energy", "sample_time", "torque_lead")}
    assert feedthrough(tables["observer"])["theta_hat"] == ("theta", "theta_time")
    assert feedthrough(tables["observer"])["estimate_time"] == ()
    states = ("theta", "q1", "theta_dot", "q1_dot", "state_time")
    assert feedthrough(tables["csmc"]) == {
        "tau": states, "s": ("theta", "theta_dot", "state_time"), "phi": (), "tau_time": ()}
    md = copy.deepcopy(tables["csmc"])
    md.outputs[0].dependencies = None  # no attribute: depends on every input
    assert feedthrough(md)["tau"] == (*states, "torque_lead")


@pytest.mark.parametrize("states", ["observer", "true"])
def test_gauss_seidel_order(tables, states):
    spec = preset("fsmc", states, 2)
    assert evaluation_order(spec, tables) == ["plant", "observer", "controller"]
    # the order follows the feedthrough, not the order the instances are listed in
    spec.instances = dict(reversed(list(spec.instances.items())))
    order = evaluation_order(spec, tables)
    assert order.index("plant") < order.index("controller")
    if states == "observer":
        assert order == ["plant", "observer", "controller"]
    else:
        assert order == ["plant", "controller", "observer"]


def test_an_algebraic_loop_is_named(tables):
    mds = copy.deepcopy(tables)
    tau = next(v for v in mds["observer"].modelVariables if v.name == "tau")
    for unknown in mds["observer"].outputs:
        unknown.dependencies = list(unknown.dependencies or []) + [tau]
    with pytest.raises(AlgebraicLoopError) as err:
        evaluation_order(preset("csmc", "observer", 2), mds)
    assert str(err.value) == ("algebraic loop through direct feedthrough: observer -> "
                              "controller -> observer (closed by observer.tau)")


def test_checks_go_on_past_an_unknown_fmu_and_a_valid_boolean_passes(tables):
    spec = parse_system({
        "instances": {
            "ghost": {"fmu": "lqr"},
            "plant": {"fmu": "plant", "parameters": {"centrifugal_stiffening": False,
                                                     "n_modes": 1, "payload_mass": 2,
                                                     "theta_start": "x"}},
            "ctl": {"fmu": "csmc"},
        },
        "connections": [
            {"from": "ghost.y", "to": "ctl.theta"},     # from an unknown FMU: no crash
            {"from": "plant.q1", "to": "ctl.nothing"},  # an unknown target variable
            {"from": "plant.theta_dot", "to": "ctl.theta_dot"},
            {"from": "plant.q1_dot", "to": "ctl.q1_dot"},
            {"from": "plant.q1", "to": "ctl.q1"},
            {"from": "ctl.tau", "to": "plant.tau"},
        ],
    })
    with pytest.raises(ConfigError) as err:
        check_system(spec, tables)
    assert err.value.problems == [
        "instances.ghost.fmu = 'lqr': unknown FMU; allowed: csmc, encoder, fsmc, "
        "kalman_observer, observer, plant",
        "plant.theta_start = 'x': plant declares it Real, got str",
        "connection plant.q1 -> ctl.nothing: ctl has no variable 'nothing'",
    ]


def test_order_follows_every_predecessor_and_keeps_the_listing_otherwise(tables):
    """The controller reads theta from the plant and the rest from the observer, and is
    listed before the observer: it still comes after it. Otherwise the listed order
    decides whenever several instances are ready (not the alphabetical one): zz is listed
    before aa, and ctl before aa."""
    spec = parse_system({
        "instances": {"zz": {"fmu": "plant"}, "ctl": {"fmu": "csmc"},
                      "obs": {"fmu": "observer"}, "aa": {"fmu": "plant"}},
        "connections": [
            {"from": "zz.theta", "to": "ctl.theta"},
            {"from": "obs.q1_hat", "to": "ctl.q1"},
            {"from": "obs.theta_dot_hat", "to": "ctl.theta_dot"},
            {"from": "obs.q1_dot_hat", "to": "ctl.q1_dot"},
            {"from": "zz.theta", "to": "obs.theta"},
            {"from": "ctl.tau", "to": "obs.tau"},
            {"from": "ctl.tau", "to": "zz.tau"},
            {"from": "ctl.tau", "to": "aa.tau"},
        ],
    })
    check_system(spec, tables)
    assert evaluation_order(spec, tables) == ["zz", "obs", "ctl", "aa"]
