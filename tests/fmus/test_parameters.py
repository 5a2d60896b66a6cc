"""Parameter ranges: min/max in the model descriptions, the validators, all problems at once.

The check is a pure function (``flexlink.fmus.skeleton.parameter_problems``) that
a master can run on an fmpy model description before instantiating anything; the
FMUs run the same check at fmi2ExitInitializationMode.
"""

from __future__ import annotations

import math

import pytest
from flexlink.fmus.build import FMU_SPECS
from flexlink.fmus.skeleton import ParameterProblem, parameter_problems
from fmpy.fmi1 import FMICallException

from .helpers import Instance


def _slave(key):
    return FMU_SPECS[key].slave_class()


def test_model_descriptions_declare_the_ranges_and_the_defaults_are_valid(descriptions):
    for key, md in descriptions.items():
        cls = _slave(key)
        table = {v.name: v for v in cls.VARIABLES}
        for v in md.modelVariables:
            row = table[v.name]
            for bound in ("min", "max"):
                declared = getattr(row, bound)
                text = getattr(v, bound)
                assert (text is None) == (declared is None), (key, v.name, bound)
                if declared is not None:
                    assert float(text) == declared
            if v.causality == "parameter" and v.min is not None:
                assert float(v.min) <= float(v.start), (key, v.name)
            if v.causality == "parameter" and v.max is not None:
                assert float(v.start) <= float(v.max), (key, v.name)
        # the generic check from the model description alone, with the validator
        assert parameter_problems(md.modelVariables, {}, cls.check_parameters) == []
        assert cls.parameter_problems() == []


def test_every_real_parameter_bounded_where_physics_bounds_it(descriptions):
    """The ranges the physics gives (spot checks of what each bound means)."""
    by_name = {k: {v.name: v for v in md.modelVariables} for k, md in descriptions.items()}
    plant, obs = by_name["plant"], by_name["observer"]
    assert (plant["n_modes"].min, plant["n_modes"].max) == ("1", "2")
    assert plant["payload_mass"].min == "0" and plant["youngs_modulus"].min == "0"
    assert plant["q1_start"].max == "2.3"  # the beam's length
    assert obs["flex_pole_re"].max == "0" and obs["rigid_pole_2"].max == "0"
    assert by_name["fsmc"]["v2_window"].min == "1" and by_name["fsmc"]["v2_window"].max == "2"
    for key in ("csmc", "fsmc"):
        assert by_name[key]["lambda"].min == "0" and by_name[key]["t_on"].min == "0"


@pytest.mark.parametrize(("key", "values", "expected"), [
    ("plant", {"payload_mass": -3.4, "youngs_modulus": 0.0, "n_modes": 3},
     {"payload_mass": "must be > 0", "youngs_modulus": "must be > 0",
      "n_modes": "must be in [1, 2]"}),
    ("plant", {"n_modes": 1, "q2_start": 0.01, "youngs_modulus": math.nan},
     {"q2_start": "must be 0 with n_modes = 1", "youngs_modulus": "not finite"}),
    ("plant", {"q1_start": 3.0, "theta_dot_start": -2e4},
     {"q1_start": "must be in [-2.3, 2.3]", "theta_dot_start": "must be in [-10000, 10000]"}),
    ("csmc", {"theta_d": 0.0, "lambda": -1.0, "F3": math.inf, "t_on": -0.1},
     {"theta_d": "normalised error", "lambda": "must be > 0", "F3": "not finite",
      "t_on": "must be >= 0"}),
    # (an order is broken by the later value: c2 after c1 = 2.0, corner c after b = 5)
    ("fsmc", {"eta_c1": 2.0, "eta_small_c": 50.0, "alpha_zero_b": 5.0, "v2_window": 3},
     {"eta_c2": "strictly increasing (c2 is not above c1 = 2.0)", "eta_small_c": "overlap",
      "alpha_zero_c": "(-2.0, 5.0, 2.0): need a <= b <= c", "v2_window": "must be in [1, 2]"}),
    ("observer", {"kind": "extended-kalman", "kbar": "guessed", "flex_pole_re": 10.0,
                  "rigid_pole_1": 0.0, "communication_step": 0.0, "q1_hat_start": 2.0},
     {"kind": "'luenberger', 'kalman' and 'sliding-mode'", "kbar": "'published' and 'placed'",
      "flex_pole_re": "negative real part", "rigid_pole_1": "negative real part",
      "communication_step": "must be > 0", "q1_hat_start": "must be in [-1, 1]"}),
    ("encoder", {"counts_per_revolution": -1, "noise_std": -0.5, "seed": -3, "bias": 4.0,
                 "delay_steps": 2},
     {"counts_per_revolution": "or 0 for no quantisation", "noise_std": "a standard deviation",
      "seed": "must be in [0, 2147483647]", "bias": "must be in [-3.14159",
      "delay_steps": "must be in [0, 1]"}),
])
def test_every_problem_is_found_from_the_model_description_alone(descriptions, key, values,
                                                                   expected):
    cls = _slave(key)
    from_md = parameter_problems(descriptions[key].modelVariables, values, cls.check_parameters)
    assert from_md == cls.parameter_problems(values)  # the table says the same
    found = {p.name: p for p in from_md}
    assert set(found) == set(expected)
    starts = {v.name: v.start for v in cls.VARIABLES}
    for name, fragment in expected.items():
        value = values.get(name, starts[name])
        assert found[name].value == value or math.isnan(value)
        assert fragment in found[name].allowed, (name, found[name])
        assert str(found[name]).startswith(f"{name} = ")


def test_wrong_types_and_unknown_names_are_problems_too():
    problems = _slave("plant").parameter_problems(
        {"payload_mass": "heavy", "n_modes": 1.5, "centrifugal_stiffening": 2, "mass": 1.0})
    assert [(p.name, p.allowed) for p in problems] == [
        ("n_modes", "must be an Integer"), ("payload_mass", "must be a Real number"),
        ("centrifugal_stiffening", "must be a Boolean"),
        ("mass", "not a parameter of this FMU")]
    assert ParameterProblem("x", 1.0, "must be > 0").__str__() == "x = 1.0: must be > 0"


@pytest.mark.parametrize(("key", "setter", "values"), [
    ("plant", "setReal", {"payload_mass": -3.4, "youngs_modulus": 0.0}),
    ("csmc", "setReal", {"theta_d": 0.0, "lambda": -1.0, "F3": math.nan}),
])
def test_fmu_lists_all_invalid_parameters_at_exit_initialization(all_fmus, key, setter,
                                                                 values):
    inst = Instance(all_fmus[key], "bad")
    inst.slave.setupExperiment(startTime=0.0)
    inst.slave.enterInitializationMode()
    inst.set(**values)
    if key == "plant":
        inst.slave.setInteger([inst.vr["n_modes"]], [3])
        values = {**values, "n_modes": 3}
    with pytest.raises(FMICallException) as err:
        inst.slave.exitInitializationMode()
    assert err.value.status == 3
    errors = [text for status, text in inst.messages if status == 3]
    assert len(errors) == 1  # one message ...
    assert f"{len(values)} invalid parameter(s)" in errors[0]
    for name, value in values.items():  # ... naming every one, its value, what is allowed
        assert f"{name} = {value!r}: " in errors[0]
    inst.slave.freeInstance()


def test_invalid_string_parameters_are_listed_by_the_fmu(all_fmus):
    inst = Instance(all_fmus["observer"], "bad")
    inst.slave.setupExperiment(startTime=0.0)
    inst.slave.enterInitializationMode()
    inst.slave.setString([inst.vr["kind"], inst.vr["kbar"]], ["extended-kalman", "guessed"])
    inst.set(internal_step=-1.0)
    with pytest.raises(FMICallException):
        inst.slave.exitInitializationMode()
    text = inst.messages[-1][1]
    assert ("kind = 'extended-kalman': allowed are 'luenberger', 'kalman' and 'sliding-mode'"
            in text)
    assert "kbar = 'guessed'" in text and "internal_step = -1.0: must be > 0" in text
    inst.slave.freeInstance()


def test_a_parameter_set_with_the_wrong_type_is_refused_naming_the_call_to_use(
        all_fmus, descriptions):
    """A master that sets every parameter with fmi2SetReal (CoFmuPy does) gets fmi2Error
    for each Integer, Boolean or String one, with a message naming the variable, its type
    and the call to use; after fmi2Reset the right call sets it and the FMU starts."""
    refused = set()
    for key, md in descriptions.items():
        typed = [v for v in md.modelVariables
                 if v.causality == "parameter" and v.type != "Real"]
        inst = Instance(all_fmus[key], "typed")
        for v in typed:
            inst.slave.setupExperiment(startTime=0.0)
            inst.slave.enterInitializationMode()
            with pytest.raises(FMICallException) as err:
                inst.slave.setReal([v.valueReference], [1.0])
            assert err.value.status == 3, (key, v.name)  # fmi2Error: the instance lives on
            article = "an" if v.type == "Integer" else "a"
            assert (f"{v.name} is {article} {v.type}: set it with fmi2Set{v.type} "
                    f"(fmi2SetReal of value reference {v.valueReference} to 1.0 refused)"
                    in inst.messages[-1][1]), inst.messages[-1]
            refused.add(v.name)
            inst.slave.reset()
        inst.slave.setupExperiment(startTime=0.0)
        inst.slave.enterInitializationMode()
        for v in typed:  # the start values, with the call each type takes
            {"Integer": inst.slave.setInteger, "Boolean": inst.slave.setBoolean,
             "String": inst.slave.setString}[v.type]([v.valueReference], [
                 {"Integer": int, "Boolean": lambda s: s == "true", "String": str}[v.type](
                     v.start)])
        inst.slave.exitInitializationMode()
        inst.slave.doStep(0.0, 1e-3)
        inst.free()
    # the ones CoFmuPy's loop sets, among all the others
    assert {"n_modes", "predict_steps", "prediction_estimator", "kind"} < refused


def test_reading_a_variable_with_the_wrong_call_names_the_call_to_use(all_fmus, descriptions):
    n_modes = {v.name: v for v in descriptions["plant"].modelVariables}["n_modes"]
    inst = Instance(all_fmus["plant"], "typed")
    inst.slave.setupExperiment(startTime=0.0)
    inst.slave.enterInitializationMode()
    with pytest.raises(FMICallException) as err:
        inst.slave.getReal([n_modes.valueReference])
    assert err.value.status == 3
    assert (f"n_modes is an Integer: read it with fmi2GetInteger (fmi2GetReal of value "
            f"reference {n_modes.valueReference} refused)") in inst.messages[-1][1]
    inst.slave.reset()
    inst.slave.setupExperiment(startTime=0.0)
    inst.slave.enterInitializationMode()
    with pytest.raises(FMICallException):
        inst.slave.getReal([len(descriptions["plant"].modelVariables)])
    assert "no variable of FlexlinkPlant has that value reference" in inst.messages[-1][1]
    inst.slave.freeInstance()
